"""Fit and rollout times of the five predictors on paper-sized data.

Data: the synthetic arm (``anchortools.studies.synthetic``) at the paper's sizes -- D2 of 4520
equilibria (3 inputs, 144 states), D1 of 30 x 200 x 144 training and 19 x 200 test
trajectories. Prints, per predictor, the fit time and the time of rolling out all 19 test
trajectories (199 steps, vectorised), best of ``--repeat`` runs.

Goals (issue 2): the three linear predictors fit in < 5 s together; 19 x 200 rollouts of each
linear predictor in < 50 ms.

    python benchmarks/bench_core.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import time

from anchortools import make_predictor
from anchortools.core.rollouts import rollout_trajectories
from anchortools.studies.synthetic import make_synthetic_dataset

LINEAR = ("equilibrium_prior", "residual", "hybrid")


def best_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)

    eq, train, test = make_synthetic_dataset(n_equilibria=4520, n_train=30, n_test=19, n_steps=200)
    print(f"data: D2 {eq.u.shape}->{eq.x.shape}, train {train.x.shape}, test {test.x.shape}")
    print(f"{'predictor':<18}{'fit (s)':>10}{'rollout 19x200 (ms)':>22}")
    fit_linear = 0.0
    ok = True
    for name in ("equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid"):
        repeat = args.repeat if name in LINEAR else 1
        predictor = make_predictor(name)

        def fit():
            predictor.fit(train, eq)

        t_fit = best_time(fit, repeat)
        t_roll = best_time(lambda: rollout_trajectories(predictor, test), args.repeat)
        print(f"{name:<18}{t_fit:>10.3f}{1e3 * t_roll:>22.1f}")
        if name in LINEAR:
            fit_linear += t_fit
            ok &= t_roll < 0.05
    ok &= fit_linear < 5.0
    print(f"linear predictors fit together: {fit_linear:.3f} s (goal < 5 s)")
    print(f"goals met: {ok}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
