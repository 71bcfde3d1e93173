"""Fits, rollouts and the Lyapunov certificate are bit-identical whatever the BLAS thread count
(anchortools.core.threads).

The data are big enough for OpenBLAS to split its products among threads (the ridge's normal
equations sum over 2000 samples of 147 regressors), and the rollouts long enough (200 steps)
for last-bit differences in the fit to grow. Without the single-thread limit the results below
differ between 1 and 2 threads (measured: residual coefficients 7e-14, rollouts 4e-14 to 9e-14,
ridge solution 4e-15 relative) -- below any 1e-9 tolerance, hence the bitwise comparison.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from anchortools import make_predictor
from anchortools.core.threads import single_threaded
from anchortools.models.ridge import ridge_regression
from anchortools.studies.synthetic import make_synthetic_dataset

#: Fits RESIDUAL, HYBRID and the bare ridge on a 144-state synthetic arm and saves the results
#: (argv[1]); prints the BLAS thread counts the process started with.
SCRIPT = """
import json, sys
import numpy as np
from threadpoolctl import threadpool_info
from anchortools import make_predictor
from anchortools.analysis.lyapunov import lyapunov_certificate
from anchortools.models.ridge import ridge_regression
from anchortools.studies.synthetic import make_synthetic_dataset

eq, train, test = make_synthetic_dataset(n_equilibria=300, n_train=10, n_test=6, n_steps=200)
out = {}
for name in ("residual", "hybrid"):
    p = make_predictor(name, residual__clip=2.0, clip_x=8.0, clip_u=8.0).fit(train, eq)
    out[name + "_coef"] = p.residual_.coef_
    out[name + "_rollout"] = p.rollout(test.x[:, 0], test.u[:, :-1])
    out[name + "_step"] = p.step(test.x[:, 5], test.u[:, 5])
Z = np.concatenate([train.x, train.u], axis=2).reshape(-1, 147)
out["ridge_coef"] = ridge_regression(Z, train.x.reshape(-1, 144), 1.0, fit_intercept=True)[0]
cert = lyapunov_certificate(make_predictor("hybrid", residual__alpha=100.0).fit(train, eq))
out["lyapunov_P"], out["lyapunov_figures"] = cert.P, np.array([cert.contraction_factor, cert.M_c])
np.savez(sys.argv[1], **out)
print(json.dumps([pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]))
"""


def _run(tmp_path, threads: int):
    env = {**os.environ, **{k: str(threads) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}}
    path = tmp_path / f"threads{threads}.npz"
    return path, subprocess.Popen([sys.executable, "-c", SCRIPT, str(path)], env=env, stdout=subprocess.PIPE, text=True)


def _assert_identical(a: dict, b: dict):
    """Bitwise equality of every array; the message gives each differing one's relative difference."""
    assert a.keys() == b.keys()
    differ = {
        key: float(np.nanmax(np.abs(a[key] - b[key])) / np.nanmax(np.abs(a[key])))
        for key in a
        if not np.array_equal(a[key], b[key], equal_nan=True)
    }
    assert not differ, "results differ (max relative difference): " + ", ".join(f"{k} {v:.2g}" for k, v in differ.items())


def test_fits_and_rollouts_do_not_depend_on_the_blas_thread_count(tmp_path):
    runs = [_run(tmp_path, n) for n in (1, 2)]
    results = []
    for path, proc in runs:
        stdout, _ = proc.communicate(timeout=120)
        assert proc.returncode == 0
        results.append((path, json.loads(stdout.strip().splitlines()[-1])))
    if max(results[1][1], default=1) < 2:
        pytest.skip("BLAS cannot run two threads here")
    assert max(results[0][1]) == 1
    with np.load(results[0][0]) as one, np.load(results[1][0]) as two:
        _assert_identical(dict(one), dict(two))


def test_an_outer_thread_limit_does_not_change_the_results():
    eq, train, test = make_synthetic_dataset(n_equilibria=200, n_train=10, n_test=3, n_steps=200)
    out = []
    for n in (1, 2):
        with threadpool_limits(n):
            p = make_predictor("residual", residual__clip=2.0, clip_x=8.0, clip_u=8.0).fit(train, eq)
            out.append({"coef": p.residual_.coef_, "rollout": p.rollout(test.x[:, 0], test.u[:, :-1])})
    _assert_identical(*out)


def test_single_threaded_nests_and_restores_the_limits():
    def blas_threads():
        return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]

    before = blas_threads()
    with single_threaded:
        with single_threaded:
            assert set(blas_threads()) == {1}
        assert set(blas_threads()) == {1}
    assert blas_threads() == before
    X = np.random.default_rng(0).standard_normal((50, 4))
    W, _ = single_threaded(ridge_regression)(X, X, 0.0)  # also a decorator
    np.testing.assert_allclose(W, np.eye(4), atol=1e-12)
