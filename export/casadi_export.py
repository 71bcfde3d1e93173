"""Fitted predictors as CasADi Functions (for MPC, code generation, or any CasADi user).

``to_casadi(predictor)`` returns ``F(x, u) -> x_next`` in physical units: the normalisation,
input/state/residual saturation, the anchor (ridge or MLP equilibrium prior, or a physics
prior) and the lifted residual are all rebuilt as CasADi expressions from the fitted
arrays, so ``F`` equals ``predictor.step`` to round-off. ``rollout_function(predictor, N)``
unrolls it over N steps with ``mapaccum``.

Saturations become ``fmin``/``fmax``: exact, but only piecewise differentiable, which
gradient-based solvers usually tolerate; drop them (``clip_*=None`` when fitting) for
smooth MPC models.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from sklearn.utils.validation import check_is_fitted

from anchortools.features import ConcatLift, IdentityLift, Lift, _ProductBasis

__all__ = ["to_casadi", "rollout_function", "lift_expression"]


def _clip(expr, bound):
    return expr if bound is None else ca.fmin(ca.fmax(expr, -float(bound)), float(bound))


def _polyval(coefs, z):
    """Horner evaluation of a numpy polynomial (ascending coefficients) on a CasADi expression."""
    out = ca.DM(float(coefs[-1])) if len(coefs) else ca.DM(0.0)
    for c in coefs[-2::-1]:
        out = out * z + float(c)
    return out


def lift_expression(lift: Lift, z):
    """The fitted lift applied to a CasADi column vector ``z`` (d_in x 1) -> (d_out x 1)."""
    check_is_fitted(lift, "n_features_in_")
    if isinstance(lift, ConcatLift):
        return ca.vertcat(*[lift_expression(child, z) for child in lift.lifts_])
    zs = ca.vertcat(*[z[int(c)] for c in lift.columns_])
    if isinstance(lift, IdentityLift):
        return zs
    if isinstance(lift, _ProductBasis):
        p = int(lift.degree)
        table = [[_polyval(poly.coef, zs[c]) for poly in lift._polys] for c in range(zs.shape[0])]
        feats = []
        for cols, pows in zip(lift.factor_columns_, lift.factor_powers_):
            f = ca.DM(lift._scale)
            for t in range(p):
                if pows[t]:
                    f = f * table[cols[t]][pows[t]]
            feats.append(f)
        return ca.vertcat(*feats)
    raise TypeError(f"no CasADi form for lift {type(lift).__name__}")


def _affine(W, b, v):
    return ca.mtimes(ca.DM(W).T, v) + ca.DM(b)


def _neural(prior, u):
    a = u
    for i, (W, b) in enumerate(zip(prior.coefs_, prior.intercepts_)):
        a = _affine(W, b, a)
        if i < len(prior.coefs_) - 1:
            a = ca.fmax(a, 0)
    out = []
    k = 0
    for j, varying in enumerate(prior.varying_):
        if varying:
            out.append(a[k])
            k += 1
        else:
            out.append(ca.DM(float(prior.constant_[j])))
    return ca.vertcat(*out)


def to_casadi(predictor, name: str = "predictor", kind: str = "MX") -> ca.Function:
    """The one-step map of a fitted predictor as ``F(x, u) -> x_next`` (physical units).

    Parameters
    ----------
    predictor : a fitted predictor of :func:`anchortools.make_predictor`
    name : str
        Name of the Function.
    kind : {"MX", "SX"}
        Symbol type; MX keeps dense matrix products (faster for 144 states), SX gives an
        expression graph (fast AD, code generation of scalar code).

    Returns
    -------
    casadi.Function
        Inputs ``x`` (n_x, 1), ``u`` (n_u, 1); output ``x_next`` (n_x, 1).
    """
    check_is_fitted(predictor, "x_scaler_")
    if kind not in ("MX", "SX"):
        raise ValueError(f"kind must be 'MX' or 'SX', got {kind!r}")
    sym = ca.MX if kind == "MX" else ca.SX
    n_x, n_u = predictor.n_x_, predictor.n_u_
    x, u = sym.sym("x", n_x), sym.sym("u", n_u)
    xs_scale, us_scale = predictor.x_scaler_, predictor.u_scaler_

    xs = _clip((x - ca.DM(xs_scale.mean_)) / ca.DM(xs_scale.scale_), predictor.clip_x)
    us = _clip((u - ca.DM(us_scale.mean_)) / ca.DM(us_scale.scale_), predictor.clip_u)
    prior = predictor.prior_
    if predictor._prior is None:
        xbar = xs
    elif predictor._prior == "physics":
        x_phys = xs * ca.DM(xs_scale.scale_) + ca.DM(xs_scale.mean_)
        u_phys = us * ca.DM(us_scale.scale_) + ca.DM(us_scale.mean_)
        xbar = (prior.function(x_phys, u_phys) - ca.DM(xs_scale.mean_)) / ca.DM(xs_scale.scale_)
    else:
        pu = _affine(prior.coef_, prior.intercept_, lift_expression(prior.lift_, us)) if predictor._prior == "ridge" \
            else _neural(prior, us)
        beta = predictor._beta
        xbar = (1.0 - beta) * xs + beta * pu
    if predictor.residual_ is not None:
        res = predictor.residual_
        r = _affine(res.coef_, res.intercept_, lift_expression(res.lift_, ca.vertcat(xbar, us)))
        xbar = xbar + _clip(r, res.clip)
    x_next = _clip(xbar, predictor.clip_x) * ca.DM(xs_scale.scale_) + ca.DM(xs_scale.mean_)
    return ca.Function(name, [x, u], [x_next], ["x", "u"], ["x_next"])


def rollout_function(predictor, n_steps: int, name: str = "rollout", kind: str = "MX") -> ca.Function:
    """``R(x0, U) -> X``: N steps of :func:`to_casadi` (``mapaccum``); ``U`` is (n_u, N) and
    ``X`` (n_x, N) holds x_1 .. x_N."""
    if int(n_steps) < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps!r}")
    F = to_casadi(predictor, f"{name}_step", kind)
    return F.mapaccum(name, int(n_steps), ["x"], ["x_next"])
