"""Benchmark of the continuum-arm simulator (one process, one core).

Prints the median wall time of a static solve (seeded from the exact no-gravity solution,
random inputs over the box), of one dynamic sample step (dt = 0.03 s, the data sets'
training and OOD waveforms of :mod:`anchortools.data.inputs`, or plain ramped sines without it),
and the real-time factor RTF = dt / (time per sample); goal RTF >= 10.

    /work/venv/bin/python benchmarks/bench_rod.py [--trajectories 5] [--statics 200]
        [--steps 200] [--n-nodes 21] [--no-compile] [--seed 0] [--bang-bang 100]

Then, for bang-bang inputs (random +-U_MAX per tendon and sample, and full-range alternating
steps), the per-sample cost of ``ContinuumArm.step`` including the rescue: median, p99, the
share of samples that needed the rescue (adaptive continuation) and the real-time factor.

Pin to one core with ``taskset -c 0`` for a clean figure.
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

from fmu_models import ContinuumArm, ContinuumArmParams


def waveform(rng, T, dt, amp=(0.005, 0.025), freq=(0.2, 1.5)):
    """Ramped, saturated sum-of-sines commands (T, 3) in the spirit of the paper's Eq. 16."""
    t = np.arange(T) * dt
    ramp = np.minimum(1.0, t / 0.5)
    a = rng.uniform(*amp, 3)
    f = rng.uniform(*freq, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    u = ramp[:, None] * a * np.sin(2 * np.pi * f * t[:, None] + ph)
    return np.clip(u, -0.025, 0.025)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--statics", type=int, default=200)
    ap.add_argument("--n-nodes", type=int, default=21)
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bang-bang", type=int, default=100, help="samples of the bang-bang benchmark (0: skip)")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    arm = ContinuumArm(ContinuumArmParams(n_nodes=args.n_nodes), compile=not args.no_compile)
    t_init = time.perf_counter() - t0
    rng = np.random.default_rng(args.seed)
    print(f"continuum arm: n_nodes={arm.params.n_nodes} scheme={arm.params.scheme} compiled={arm.is_compiled} "
          f"(set-up incl. codegen/cache load {t_init:.2f} s)")

    # statics
    U = rng.uniform(-0.025, 0.025, (args.statics, 3))
    times, its, ok = [], [], 0
    for u in U:
        t = time.perf_counter()
        eq = arm.equilibrium(u)
        times.append(time.perf_counter() - t)
        its.append(eq.info["iterations"])
        ok += eq.converged
    print(f"static solve: median {1e3 * np.median(times):.3f} ms (mean {1e3 * np.mean(times):.3f} ms, "
          f"max {1e3 * np.max(times):.1f} ms), median solver levels {np.median(its):.0f}, "
          f"converged {ok}/{len(U)}")

    # dynamics: the data sets' waveform distributions when the core library provides them
    try:
        from anchortools.data.inputs import OOD, TRAIN

        dists = [("train", lambda: TRAIN.sample_inputs(rng, args.steps, arm.dt)[0]),
                 ("ood", lambda: OOD.sample_inputs(rng, args.steps, arm.dt)[0])]
    except ImportError:
        dists = [("sines", lambda: waveform(rng, args.steps, arm.dt))]
    step = arm._funcs["step_full"]  # what simulate() runs, with the state kept as casadi.DM
    p = ca.DM(arm.param_vector())
    all_times = []
    for label, draw in dists:
        step_times, iters, jacs, failed, retried, wall = [], [], [], 0, 0, 0.0
        for _ in range(args.trajectories):
            u_seq = draw()
            S = ca.DM(arm.equilibrium(u_seq[0], keep_state=True).info["sim_state"])
            for k in range(args.steps - 1):
                t = time.perf_counter()
                out = step.call([S, ca.DM(u_seq[k]), p])
                x = out[1].full()
                step_times.append(time.perf_counter() - t)
                S = out[0]
                iters.append(int(out[5]))
                jacs.append(int(out[6]))
                if not (float(out[2]) <= arm.params.tol and np.isfinite(x).all()):
                    failed += 1
                    break
            t = time.perf_counter()
            res = arm.simulate(u_seq)
            wall += time.perf_counter() - t
            retried += int(res.info["retried"].sum())
        med = float(np.median(step_times))
        all_times += step_times
        print(f"dynamic sample step, {label} inputs ({args.trajectories} x {args.steps} samples, dt = {arm.dt} s): "
              f"median {1e3 * med:.3f} ms, mean {1e3 * np.mean(step_times):.3f} ms; mean solver levels {np.mean(iters):.2f}, "
              f"fresh Jacobians {np.mean(jacs):.2f}; step failures {failed}; simulate() {1e3 * wall / (args.trajectories * args.steps):.3f} ms/sample "
              f"with {retried} retried steps")
    med = float(np.median(all_times))
    print(f"real-time factor: {arm.dt / med:.1f} (median step), {arm.dt / np.mean(all_times):.1f} (mean step); goal >= 10")

    # bang-bang inputs (the closed-loop MPC worst case): the one-sample API arm.step, rescue included
    if args.bang_bang > 0:
        for label, U in (("random bang-bang", rng.choice([-0.025, 0.025], size=(args.bang_bang, 3))),
                         ("alternating full-range", np.array([[0.025, -0.025, 0.025] if k % 2 == 0 else
                                                              [-0.025, 0.025, -0.025] for k in range(args.bang_bang)]))):
            arm.reset(U[0])
            times, rescued, failures = [], 0, 0
            for u in U:
                rescued += not arm._step(arm._S, u)[0]  # untimed probe: does the fast path fail?
                t = time.perf_counter()
                try:
                    arm.step(u)
                except RuntimeError:
                    failures += 1
                    break
                times.append(time.perf_counter() - t)
            times = np.array(times)
            print(f"dynamic sample step, {label} inputs ({len(U)} samples, arm.step incl. rescue): median "
                  f"{1e3 * np.median(times):.3f} ms, p99 {1e3 * np.percentile(times, 99):.1f} ms, max {1e3 * times.max():.1f} ms; "
                  f"rescued {rescued}/{len(times)} ({100 * rescued / max(len(times), 1):.0f} %), failures {failures}; "
                  f"real-time factor {arm.dt / np.median(times):.1f} (median step), {arm.dt / times.mean():.2f} (mean step); goal >= 10")


if __name__ == "__main__":
    main()
