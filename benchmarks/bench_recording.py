"""Time :func:`anchortools.io.recording.record_rollouts` at the size of the paper's test set.

19 test trajectories x (5 predictors + ground truth) x 200 steps x 6 backbone points, written as
19 ``.rrd`` files into a temporary folder (or ``--out``). The target (issue 6) is under 2 s on
2 cores. The states come from the built-in synthetic arm (same 144-state layout as the
continuum arm); the "predictions" are the truth plus a drift, since only the writing is timed.

Run:  python benchmarks/bench_recording.py [--frames] [--repeat 3] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("CI", "1")  # Rerun analytics off (see anchortools.io.recording.ANALYTICS_OFF_ENV)

from anchortools.io.recording import record_rollouts  # noqa: E402
from anchortools.studies.synthetic import make_synthetic_dataset  # noqa: E402

PREDICTORS = ("equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid")
TARGET_S = 2.0


def make_results(n_traj: int = 19, n_steps: int = 200, seed: int = 0):
    """(test trajectories, predictions name -> (n_traj, T, n_x)) of the synthetic arm."""
    _, _, test = make_synthetic_dataset(n_equilibria=50, n_train=2, n_test=n_traj, n_steps=n_steps, seed=seed)
    rng = np.random.default_rng(seed)
    ramp = np.linspace(0.0, 1.0, test.n_steps)[None, :, None]
    preds = {name: test.x + 0.01 * ramp * rng.normal(size=(1, 1, test.n_x)) for name in PREDICTORS}
    return test, preds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", action="store_true", help="also log body frames (about 3x the bytes)")
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions (default 3); every one must meet the target")
    ap.add_argument("--out", default=None, help="folder to write into (default: a temporary one, removed)")
    args = ap.parse_args(argv)

    test, preds = make_results()
    t0 = time.perf_counter()
    import rerun  # noqa: F401  (imported lazily by anchortools.io.recording; timed apart, once per process)
    import rerun.blueprint  # noqa: F401

    t_import = time.perf_counter() - t0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{test.n_traj} trajectories x ({len(preds)} predictors + truth) x {test.n_steps} steps x "
          f"{test.layout.n_points} points, frames={'on' if args.frames else 'off'}, cpus={os.cpu_count()}, load average {load:.1f}; "
          f"import rerun {t_import:.2f} s (not counted)")
    times, size, n_files = [], 0, 0
    for r in range(args.repeat):
        with tempfile.TemporaryDirectory(prefix="bench_recording_") as tmp:
            out = Path(args.out) if args.out else Path(tmp)
            t0 = time.perf_counter()
            paths = record_rollouts(out, test, preds, frames=args.frames,
                                    predictor_params={n: {"bench": True} for n in preds})
            times.append(time.perf_counter() - t0)
            size, n_files = sum(p.stat().st_size for p in paths), len(paths)
        print(f"  run {r + 1}: {times[-1]:.3f} s")
    worst = max(times)
    print(f"wrote {n_files} files, {size / 1e6:.2f} MB total ({size / n_files / 1e3:.0f} kB per file); "
          f"best {min(times):.3f} s, median {float(np.median(times)):.3f} s, worst {worst:.3f} s; "
          f"target < {TARGET_S:.1f} s for every run: {'met' if worst < TARGET_S else 'MISSED'}")
    return 0 if worst < TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
