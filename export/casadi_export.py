"""Fitted predictors as CasADi Functions (for MPC, code generation, or any CasADi user).

``to_casadi(predictor)`` returns ``F(x, u) -> x_next`` in physical units, built from the
predictor's own CasADi expression (:meth:`anchortools.AnchoredPredictor.casadi`), so ``F``
equals ``predictor.step`` to round-off. ``rollout_function(predictor, N)`` unrolls it over N
steps with ``mapaccum``.

Saturations become ``fmin``/``fmax``: exact, but only piecewise differentiable, which
gradient-based solvers usually tolerate; drop them (``clip_*=None`` when fitting) for
smooth MPC models.
"""

from __future__ import annotations

from numbers import Integral

import casadi as ca
from sklearn.utils.validation import check_is_fitted

from anchortools import AnchoredPredictor

__all__ = ["to_casadi", "rollout_function"]


def to_casadi(predictor: AnchoredPredictor, name: str = "predictor", kind: str = "MX") -> ca.Function:
    """The one-step map of a fitted predictor as ``F(x, u) -> x_next`` (physical units).

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted (e.g. by :func:`anchortools.make_predictor` then ``fit``).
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
    if not isinstance(predictor, AnchoredPredictor):
        raise ValueError(f"to_casadi exports an AnchoredPredictor, got {type(predictor).__name__}")
    check_is_fitted(predictor, "x_scaler_")
    if kind not in ("MX", "SX"):
        raise ValueError(f"kind must be 'MX' or 'SX', got {kind!r}")
    sym = ca.MX if kind == "MX" else ca.SX
    x, u = sym.sym("x", predictor.n_x_), sym.sym("u", predictor.n_u_)
    return ca.Function(name, [x, u], [predictor.casadi(x, u)], ["x", "u"], ["x_next"])


def rollout_function(predictor: AnchoredPredictor, n_steps: int, name: str = "rollout", kind: str = "MX") -> ca.Function:
    """``R(x0, U) -> X``: N steps of :func:`to_casadi` (``mapaccum``).

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted.
    n_steps : int
        Horizon N >= 1.
    name : str
        Name of the Function.
    kind : {"MX", "SX"}
        As in :func:`to_casadi`.

    Returns
    -------
    casadi.Function
        ``x0`` (n_x, 1) and ``U`` (n_u, N) -> ``X`` (n_x, N) holding x_1 .. x_N.
    """
    if isinstance(n_steps, bool) or not isinstance(n_steps, Integral) or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    F = to_casadi(predictor, f"{name}_step", kind)
    return F.mapaccum(name, int(n_steps), ["x"], ["x_next"])
