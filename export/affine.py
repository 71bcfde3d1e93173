"""Affine form ``x_next = A x + B u + c`` of a linear-in-features predictor (physical units).

EQUILIBRIUM PRIOR, RESIDUAL and HYBRID predictors whose lifts are linear (identity, column
selections, concatenations of linear lifts) are affine maps of the physical state and input
*where no saturation is active*: z-scoring, the anchor ``(1 - beta) x + beta P(u)`` and the
residual ``R([x_bar; u])`` are all affine, and the clips (``clip_x``, ``clip_u``, the residual's
``clip``) are the only non-affine parts. :func:`affine_form` returns that affine map; MPC on it
(:mod:`export.qp_mpc`) is exact as long as the predicted trajectory stays inside the clip box.
"""

from __future__ import annotations

import copy

import casadi as ca
import numpy as np
from sklearn.utils.validation import check_is_fitted

from anchortools import AnchoredPredictor
from anchortools.models.anchors import EquilibriumPrior

from .casadi_export import to_casadi

__all__ = ["affine_form", "is_affine", "why_not_affine"]


def why_not_affine(predictor) -> str | None:
    """Why ``predictor`` has no affine form, or None if it has one.

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted.

    Returns
    -------
    str or None
        A human-readable reason (neural or physics anchor, nonlinear lift), None when affine.
    """
    if not isinstance(predictor, AnchoredPredictor):
        return f"not an AnchoredPredictor ({type(predictor).__name__})"
    check_is_fitted(predictor, "x_scaler_")
    anchor, residual = predictor.anchor_, predictor.residual_
    if anchor is not None:
        if not isinstance(anchor, EquilibriumPrior):
            return f"its anchor is a {type(anchor).__name__} (only an EquilibriumPrior with a linear lift is affine)"
        if anchor.lift_.linear_map_ is None:
            return f"its anchor's lift {type(anchor.lift_).__name__} is nonlinear"
    if residual is not None and residual.lift_.linear_map_ is None:
        return f"its residual's lift {type(residual.lift_).__name__} is nonlinear"
    return None


def is_affine(predictor) -> bool:
    """True when :func:`affine_form` applies to ``predictor`` (see :func:`why_not_affine`).

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted.

    Returns
    -------
    bool
    """
    return why_not_affine(predictor) is None


def _unclipped(predictor: AnchoredPredictor) -> AnchoredPredictor:
    """A copy of ``predictor`` with every saturation removed (the fitted maps unchanged)."""
    p = copy.deepcopy(predictor)
    p.clip_x = None
    p.clip_u = None
    if p.residual_ is not None:
        p.residual_.clip = None
    return p


def affine_form(predictor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The predictor's one-step map as ``x_next = A x + B u + c`` (physical units).

    Exact -- equal to ``predictor.step`` to round-off -- wherever no saturation is active
    (normalised states inside ``clip_x``, normalised inputs inside ``clip_u``, residual
    outputs inside the residual's ``clip``); outside, ``predictor.step`` saturates and this
    map does not. Obtained as the exact Jacobian of the exported, saturation-free Function
    (:func:`export.to_casadi`), which is affine, so the Jacobian is constant.

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted EQUILIBRIUM PRIOR, RESIDUAL or HYBRID predictor with linear lifts.

    Returns
    -------
    A : array (n_x, n_x)
        State matrix (dimensionless: physical state units to physical state units).
    B : array (n_x, n_u)
        Input matrix (physical state units per physical input unit).
    c : array (n_x,)
        Offset, physical state units.

    Raises
    ------
    ValueError
        For a non-affine predictor: neural (NeuralPrior) or physics (OneStepPrior) anchors,
        nonlinear (e.g. quadratic, Hermite) lifts.
    """
    reason = why_not_affine(predictor)
    if reason is not None:
        raise ValueError(f"affine_form: the predictor is not affine: {reason}; use the SQP-RTI controller instead")
    F = to_casadi(_unclipped(predictor), "affine", kind="SX")
    x, u = ca.SX.sym("x", predictor.n_x_), ca.SX.sym("u", predictor.n_u_)
    out = F(x, u)
    J = ca.Function("J", [x, u], [ca.jacobian(out, x), ca.jacobian(out, u), out])
    zx, zu = np.zeros(predictor.n_x_), np.zeros(predictor.n_u_)
    A, B, c = (np.asarray(v, dtype=float) for v in J(zx, zu))
    return A, B, c.ravel()
