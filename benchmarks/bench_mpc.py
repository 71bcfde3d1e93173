"""Per-step wall time of the MPC controllers on a 144-state arm-like model (dt = 0.03 s).

Data: :func:`anchortools.synthetic.make_synthetic_dataset` (144 states = 6 points x 24, 3 inputs).
Task: track the tip position (3 outputs) with a reference preview of N = 20 steps: the HYBRID
model's tip response to a training-distribution input sequence (feasible), input box = the
training input range, rate bound = the largest input step in the training data; in closed loop
on the model itself (the predictor's ``step``), warm-started call after call.
Each figure is the wall time of ``MPController.solve`` (everything: disturbance update,
linearisation or gradient, QP, clipping), median and p99 over the calls.

Goals: HYBRID condensed QP median < 1 ms and p99 < 5 ms (>= 200 calls);
NEURAL HYBRID SQP-RTI median < 30 ms; ipopt (the same cost) is printed for reference (for
NEURAL HYBRID only with ``--neural-ipopt K``: about 140 s per call, at its iteration limit).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from anchortools import make_predictor
from anchortools.synthetic import make_synthetic_dataset
from export import ControllerConfig, MPController

QP_MEDIAN_GOAL, QP_P99_GOAL, RTI_MEDIAN_GOAL = 1e-3, 5e-3, 30e-3


def closed_loop(predictor, outputs, u_min, u_max, cfg, x0, reference, n_calls):
    """Run ``n_calls`` steps; per-call wall times (s), tracking RMS (m) and the status counts."""
    t0 = time.perf_counter()
    ctl = MPController(predictor, outputs, u_min, u_max, cfg)
    build = time.perf_counter() - t0
    N = cfg.horizon
    x, times, errors, failed = x0.copy(), [], [], 0
    for k in range(n_calls):
        ref = reference[np.minimum(np.arange(k + 1, k + 1 + N), len(reference) - 1)]
        t = time.perf_counter()
        res = ctl.solve(x, ref)
        times.append(time.perf_counter() - t)
        failed += not res.status.solved
        x = predictor.step(x[None], res.u[None])[0]
        errors.append(x[outputs] - ref[0])
    return np.asarray(times), float(np.sqrt(np.mean(np.square(errors)))), failed, build, ctl.method


def report(label, times, rms, failed, build, method, goals=()):
    med, p99 = np.median(times), np.percentile(times, 99)
    line = (f"{label:<34} {method:<8} calls {len(times):4d}  median {1e3 * med:8.3f} ms  p99 {1e3 * p99:8.3f} ms  "
            f"max {1e3 * times.max():8.2f} ms  tip RMS {1e3 * rms:6.2f} mm  failed {failed}  build {build:5.2f} s")
    print(line)
    ok = True
    for name, value, goal in goals:
        met = value < goal
        ok &= met
        print(f"    goal {name} < {1e3 * goal:g} ms: {1e3 * value:.3f} ms  {'met' if met else 'NOT met'}")
    return ok


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=300, help="closed-loop calls of the QP controller")
    parser.add_argument("--rti-calls", type=int, default=100, help="calls of the SQP-RTI controller")
    parser.add_argument("--ipopt-calls", type=int, default=20, help="calls of the ipopt reference")
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--neural-ipopt", type=int, default=0,
                        help="calls of ipopt on NEURAL HYBRID (0: skip; each takes minutes)")
    parser.add_argument("--skip-neural", action="store_true", help="skip NEURAL HYBRID (its fit takes a while)")
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    eq, train, test = make_synthetic_dataset(n_equilibria=1000, n_train=20, n_test=4, n_steps=200)
    outputs = train.layout.field_index("p", -1)
    u_all = train.u.reshape(-1, train.n_u)
    u_min, u_max = u_all.min(axis=0), u_all.max(axis=0)
    du = np.abs(np.diff(train.u, axis=1)).reshape(-1, train.n_u).max(axis=0)
    cfg = ControllerConfig(horizon=args.horizon, du_max=du)  # rate bound: the training data's largest step
    n_calls = args.calls
    print(f"data: n_x = {train.n_x}, n_u = {train.n_u}, dt = {train.dt} s, outputs = tip p {outputs.tolist()}, "
          f"N = {args.horizon}  ({time.perf_counter() - t0:.1f} s)")

    ok = True
    t0 = time.perf_counter()
    hybrid = make_predictor("hybrid").fit(train, eq)
    print(f"HYBRID fitted in {time.perf_counter() - t0:.1f} s")
    # reference: the tip of the model's own response to a held-out training-distribution input
    # (feasible within the box and the rate bound), held at its end
    u_ref_traj = np.concatenate([train.u[-1, :-1], np.repeat(train.u[-1, -2:-1], n_calls + args.horizon, 0)])
    x0 = train.x[-1, 0]
    reference = hybrid.rollout(x0[None], u_ref_traj[None])[0][:, outputs]  # (T, 3), m
    res = closed_loop(hybrid, outputs, u_min, u_max, cfg, x0, reference, n_calls)
    times = res[0]
    ok &= report("HYBRID, condensed QP (daqp)", *res,
                 goals=[("median", np.median(times), QP_MEDIAN_GOAL), ("p99", np.percentile(times, 99), QP_P99_GOAL)])
    from dataclasses import replace

    from export import QPSolverConfig

    report("HYBRID, condensed QP (qpoases)", *closed_loop(hybrid, outputs, u_min, u_max,
                                                          replace(cfg, qp=QPSolverConfig("qpoases")), x0, reference, n_calls))
    report("HYBRID, SQP-RTI (daqp)", *closed_loop(hybrid, outputs, u_min, u_max, replace(cfg, method="sqp_rti"), x0,
                                                  reference, args.rti_calls))
    report("HYBRID, ipopt (reference)", *closed_loop(hybrid, outputs, u_min, u_max, replace(cfg, method="ipopt"), x0,
                                                     reference, args.ipopt_calls))

    if not args.skip_neural:
        t0 = time.perf_counter()
        neural = make_predictor("neural_hybrid", anchor__hidden_layer_sizes=(128, 256, 256)).fit(train, eq)
        print(f"NEURAL HYBRID fitted in {time.perf_counter() - t0:.1f} s")
        res = closed_loop(neural, outputs, u_min, u_max, cfg, x0, reference, args.rti_calls)
        ok &= report("NEURAL HYBRID, SQP-RTI (daqp)", *res, goals=[("median", np.median(res[0]), RTI_MEDIAN_GOAL)])
        if args.neural_ipopt:  # minutes per call on a 2-core machine
            report("NEURAL HYBRID, ipopt (reference)", *closed_loop(neural, outputs, u_min, u_max,
                                                                    replace(cfg, method="ipopt"), x0, reference,
                                                                    args.neural_ipopt))
    print("all goals met" if ok else "some goals NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
