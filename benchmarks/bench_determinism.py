"""What the single-thread limit of fits and rollouts (``anchortools.core.threads``) costs.

Fits RESIDUAL and HYBRID on paper-sized synthetic data (D2 of 4520 equilibria, D1 of
30 x 200 x 144) and rolls both out on 19 OOD test trajectories (199 steps), once as shipped
(one BLAS thread inside ``fit``/``rollout``) and once with the limit switched off (BLAS with
its own thread count), alternating, best of ``--repeat`` runs each, in this one process. It
also reports whether the two thread settings give bit-identical rollouts without the limit
(they do not: that is why the limit exists).

Goal: fit + rollout with the limit within 1.5x of the time without it.

    python benchmarks/bench_determinism.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import contextlib
import time
from unittest import mock

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from anchortools import make_predictor
from anchortools.core import threads as _threads
from anchortools.studies.synthetic import make_synthetic_dataset

GOAL = 1.5
NAMES = ("residual", "hybrid")


@contextlib.contextmanager
def limit_off():
    """Make :data:`anchortools.core.threads.single_threaded` a no-op meanwhile."""
    cls = type(_threads.single_threaded)
    with mock.patch.object(cls, "__enter__", lambda self: self), mock.patch.object(cls, "__exit__", lambda self, *e: False):
        yield


def fit_and_rollout(eq, train, test):
    out = {}
    for name in NAMES:
        p = make_predictor(name, residual__clip=2.0, clip_x=8.0, clip_u=8.0).fit(train, eq)
        out[name] = p.rollout(test.x[:, 0], test.u[:, :-1])
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    eq, train, test = make_synthetic_dataset(n_equilibria=4520, n_train=30, n_test=19, n_steps=200)
    threads = max(pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas")
    times = {"limited": [], "free": []}
    results = {}
    for _ in range(args.repeat):  # alternate, so that both see the same machine load
        for mode, spent in times.items():
            with limit_off() if mode == "free" else contextlib.nullcontext():
                t0 = time.perf_counter()
                results[mode] = fit_and_rollout(eq, train, test)
                spent.append(time.perf_counter() - t0)
    with threadpool_limits(1), limit_off():  # the free run at one thread, for the comparison
        one = fit_and_rollout(eq, train, test)
    ratio = min(times["limited"]) / min(times["free"])
    print(f"RESIDUAL + HYBRID fit + rollout, D1 30 x 200 x 144, 19 x 199 steps; BLAS default {threads} thread(s)")
    print(f"  one BLAS thread (as shipped) : {1e3 * min(times['limited']):8.1f} ms")
    print(f"  BLAS default threads         : {1e3 * min(times['free']):8.1f} ms")
    print(f"  ratio                        : {ratio:8.2f}  (goal <= {GOAL})  {'met' if ratio <= GOAL else 'NOT met'}")
    for name in NAMES:
        same_limited = np.array_equal(results["limited"][name], one[name], equal_nan=True)
        diff = np.nanmax(np.abs(results["free"][name] - one[name]))
        print(f"  {name:8s}: shipped == 1 thread bitwise: {same_limited};  "
              f"{threads} threads vs 1 without the limit: max |diff| {diff:.2g}")
    return 0 if ratio <= GOAL else 1


if __name__ == "__main__":
    raise SystemExit(main())
