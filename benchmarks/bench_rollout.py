"""Rollout speed of the anchored predictors against a plain batched numpy loop.

The reference loop is what a careful user would write by hand for HYBRID with identity lifts:
per step one GEMM of the (n, n_x + n_u) regressor with the residual's coefficients, the
anchor pull and the saturations, with P(u) evaluated for the whole input sequence up front.
Both run in this process on the same arrays, one BLAS thread, best of ``--repeat`` runs.

Goal: HYBRID ``rollout`` within 1.5x of the plain loop (20 trajectories x 199 steps, n_x = 144),
memoryless and delay-embedded (``history=3``: the regressor also holds the last three states and
inputs, which the hand-written loop keeps in a shift buffer).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from anchortools import make_predictor
from anchortools.studies.synthetic import make_synthetic_dataset

GOAL = 1.5


def best_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def plain_loop(p, x0, u):
    """HYBRID by hand: clip(x_bar + clip(R([x_bar; u]))), x_bar = (1 - b) x + b P(u)."""
    xs_mean, xs_scale = p.x_scaler_.mean_, p.x_scaler_.scale_
    us = np.clip((u - p.u_scaler_.mean_) / p.u_scaler_.scale_, -p.clip_u, p.clip_u)
    n, T, n_u = us.shape
    pu = (us.reshape(-1, n_u) @ p.anchor_.coef_ + p.anchor_.intercept_).reshape(n, T, -1)
    W, c, b, clip_r, clip_x = p.residual_.coef_, p.residual_.intercept_, p.beta, p.residual_.clip, p.clip_x
    x = np.clip((x0 - xs_mean) / xs_scale, -clip_x, clip_x)
    out = np.empty((n, T + 1, x0.shape[1]))
    out[:, 0] = x
    for k in range(T):
        xbar = (1 - b) * x + b * pu[:, k]
        r = np.clip(np.hstack([xbar, us[:, k]]) @ W + c, -clip_r, clip_r)
        x = np.clip(xbar + r, -clip_x, clip_x)
        out[:, k + 1] = x
    return out * xs_scale + xs_mean


def plain_loop_embedded(p, x0, u):
    """The delay-embedded HYBRID by hand: the regressor [x_bar; u_k; x_{k-1..k-h}; u_{k-1..k-h}]
    from shift buffers, the past at rest at x0 with zero input."""
    xs_mean, xs_scale, h = p.x_scaler_.mean_, p.x_scaler_.scale_, p.history
    us = np.clip((u - p.u_scaler_.mean_) / p.u_scaler_.scale_, -p.clip_u, p.clip_u)
    n, T, n_u = us.shape
    u_rest = np.clip((0.0 - p.u_scaler_.mean_) / p.u_scaler_.scale_, -p.clip_u, p.clip_u)
    pu = (us.reshape(-1, n_u) @ p.anchor_.coef_ + p.anchor_.intercept_).reshape(n, T, -1)
    W, c, b, clip_r, clip_x = p.residual_.coef_, p.residual_.intercept_, p.beta, p.residual_.clip, p.clip_x
    x = np.clip((x0 - xs_mean) / xs_scale, -clip_x, clip_x)
    past_x, past_u = np.repeat(x[:, None], h, axis=1), np.broadcast_to(u_rest, (n, h, n_u)).copy()
    out = np.empty((n, T + 1, x0.shape[1]))
    out[:, 0] = x
    for k in range(T):
        xbar = (1 - b) * x + b * pu[:, k]
        reg = np.hstack([xbar, us[:, k], past_x.reshape(n, -1), past_u.reshape(n, -1)])
        r = np.clip(reg @ W + c, -clip_r, clip_r)
        past_x[:, 1:], past_x[:, 0] = past_x[:, :-1], x
        past_u[:, 1:], past_u[:, 0] = past_u[:, :-1], us[:, k]
        x = np.clip(xbar + r, -clip_x, clip_x)
        out[:, k + 1] = x
    return out * xs_scale + xs_mean


def _measure(label, p, reference, x0, u, repeat) -> float:
    ours, ref = p.rollout(x0, u), reference(p, x0, u)
    assert np.abs(ours[:, 1:] - ref[:, 1:]).max() < 1e-9 * np.abs(ref).max()
    t_ours = best_time(lambda: p.rollout(x0, u), repeat)
    t_ref = best_time(lambda: reference(p, x0, u), repeat)
    ratio = t_ours / t_ref
    print(f"{label} rollout {u.shape[0]} x {u.shape[1]} steps, n_x = {x0.shape[1]}, 1 BLAS thread")
    print(f"  anchortools rollout : {1e3 * t_ours:7.2f} ms")
    print(f"  plain numpy loop    : {1e3 * t_ref:7.2f} ms")
    print(f"  ratio               : {ratio:7.2f}  (goal <= {GOAL})  {'met' if ratio <= GOAL else 'NOT met'}")
    return ratio


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args(argv)
    eq, train, test = make_synthetic_dataset(n_equilibria=1000, n_train=20, n_test=20, n_steps=200)
    x0, u = test.x[:, 0], test.u[:, :-1]
    settings = {"residual__clip": 2.0, "clip_x": 8.0, "clip_u": 8.0}
    with threadpool_limits(1):
        ratios = [_measure("HYBRID", make_predictor("hybrid", **settings).fit(train, eq), plain_loop, x0, u,
                           args.repeat),
                  _measure("HYBRID history=3", make_predictor("hybrid", history=3, **settings).fit(train, eq),
                           plain_loop_embedded, x0, u, args.repeat)]
    return 0 if max(ratios) <= GOAL else 1


if __name__ == "__main__":
    raise SystemExit(main())
