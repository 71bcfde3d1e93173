"""Affine form of a model in state-space form: ``z+ = A z + B u + c``, ``y = C_y z + e_y``.

Any model with the :class:`~anchortools.core.capabilities.CasadiForm` capability qualifies when
its CasADi step is affine in ``(z, u)`` and its output affine in ``z``: the anchored predictors
with linear lifts (EQUILIBRIUM PRIOR, RESIDUAL, HYBRID), a physics prior whose one-step function
is linear, N4SID, DMDc. Affinity is checked on the expressions themselves, not on the class: the
Jacobians of the step and output (MX, or SX where the graph calls other Functions) must depend on
no symbol (:func:`why_not_affine`). The
matrices are then those Jacobians, and ``c``, ``e_y`` the maps at zero -- exact for affine maps.

Saturations (the anchored predictors' ``clip_x``, ``clip_u`` and residual ``clip``, found as
attributes) are not affine; the affine form is that of the model with them removed, exact where
none is active, which MPC on it (:mod:`export.qp_mpc`) assumes.
"""

from __future__ import annotations

import copy

import casadi as ca
import numpy as np

from anchortools.core.capabilities import CasadiForm

__all__ = ["affine_form", "affine_output", "is_affine", "why_not_affine", "saturation_free", "constant_jacobian"]


def saturation_free(model):
    """A copy of ``model`` without saturations (``clip_x``, ``clip_u``, ``residual_.clip`` set to
    None where the model has them); the model itself when it has none.

    Parameters
    ----------
    model : CasadiForm
        Fitted.

    Returns
    -------
    CasadiForm
    """
    residual = getattr(model, "residual_", None)
    clipped = [name for name in ("clip_x", "clip_u") if getattr(model, name, None) is not None]
    if not clipped and getattr(residual, "clip", None) is None:
        return model
    m = copy.deepcopy(model)
    for name in clipped:
        setattr(m, name, None)
    if getattr(m, "residual_", None) is not None and getattr(m.residual_, "clip", None) is not None:
        m.residual_.clip = None
    return m


def _calls_functions(inputs, outputs) -> bool:
    """Whether the MX graph of ``outputs`` calls other Functions (whose Jacobians MX cannot
    see to be constant)."""
    f = ca.Function("f", inputs, outputs)
    return any(f.instruction_id(k) == ca.OP_CALL for k in range(f.n_instructions()))


def _symbols(model):
    """(z, u, z_next, y): MX, whose Jacobians of matrix products are cheap (0.07 s against 4.8 s
    in SX for a 126-state N4SID), unless the graph calls other Functions (a physics prior): then
    SX, whose graph is expanded to elementary operations, so that the check is exact."""
    n_z, n_u = int(model.n_z_), int(model.n_u_)
    z, u = ca.MX.sym("z", n_z), ca.MX.sym("u", n_u)
    mx = z, u, model.casadi_step(z, u), model.casadi_output(z)
    if not _calls_functions([z, u], list(mx[2:])):
        return mx
    try:
        z, u = ca.SX.sym("z", n_z), ca.SX.sym("u", n_u)
        return z, u, model.casadi_step(z, u), model.casadi_output(z)
    except (RuntimeError, NotImplementedError, TypeError):
        return mx


def constant_jacobian(expr, wrt, symbols) -> bool:
    """True when ``jacobian(expr, wrt)`` depends on none of ``symbols`` (then ``expr`` is affine
    in ``wrt`` with a constant Jacobian).

    Parameters
    ----------
    expr, wrt, symbols : casadi.SX or casadi.MX
        Column expressions.

    Returns
    -------
    bool
    """
    return not ca.depends_on(ca.jacobian(expr, wrt), symbols)


def why_not_affine(model) -> str | None:
    """Why ``model`` has no affine form, or None if it has one.

    Parameters
    ----------
    model : CasadiForm
        Fitted.

    Returns
    -------
    str or None
        A human-readable reason, None when the (saturation-free) step is affine in (z, u) and
        the output affine in z.
    """
    if not isinstance(model, CasadiForm):
        return f"a {type(model).__name__} has no CasadiForm capability (casadi_step, casadi_output, encode, n_z_)"
    z, u, z_next, y = _symbols(saturation_free(model))
    zu = ca.vertcat(z, u)
    if not constant_jacobian(z_next, zu, zu):
        return "its CasADi step is not affine in (z, u) (a neural or physics anchor, a nonlinear lift or function)"
    if not constant_jacobian(y, z, z):
        return "its CasADi output is not affine in z"
    return None


def is_affine(model) -> bool:
    """True when :func:`affine_form` applies to ``model`` (see :func:`why_not_affine`).

    Parameters
    ----------
    model : CasadiForm
        Fitted.

    Returns
    -------
    bool
    """
    return why_not_affine(model) is None


def _jacobians(model):
    reason = why_not_affine(model)
    if reason is not None:
        raise ValueError(f"affine_form: the model is not affine: {reason}; use the SQP-RTI controller instead")
    z, u, z_next, y = _symbols(saturation_free(model))
    J = ca.Function("J", [z, u], [ca.jacobian(z_next, z), ca.jacobian(z_next, u), z_next, ca.jacobian(y, z), y])
    out = J(np.zeros(int(model.n_z_)), np.zeros(int(model.n_u_)))
    return [np.asarray(v, dtype=float) for v in out]


def affine_form(model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's step as ``z_next = A z + B u + c`` (physical input units).

    Exact -- equal to the model's step to round-off -- wherever no saturation is active; for a
    memoryless predictor z is the physical state x.

    Parameters
    ----------
    model : CasadiForm
        Fitted, affine (:func:`is_affine`).

    Returns
    -------
    A : array (n_z, n_z)
        State matrix.
    B : array (n_z, n_u)
        Input matrix (internal-state units per physical input unit).
    c : array (n_z,)
        Offset.

    Raises
    ------
    ValueError
        For a model that is not affine (neural or nonlinear physics anchors, nonlinear lifts).
    """
    A, B, c, _, _ = _jacobians(model)
    return A, B, c.ravel()


def affine_output(model, outputs=None) -> tuple[np.ndarray, np.ndarray]:
    """The model's output as ``y = C_y z + e_y`` (``y = casadi_output(z)[outputs]``); the step
    need not be affine.

    Parameters
    ----------
    model : CasadiForm
        Fitted, with an output affine in z.
    outputs : sequence of int, optional
        Rows of the physical state kept (default all).

    Returns
    -------
    C_y : array (n_y, n_z)
    e_y : array (n_y,)
        Physical state units.

    Raises
    ------
    ValueError
        When the output is not affine in z.
    """
    n_z = int(model.n_z_)
    z, _, _, y = _symbols(model)
    if not constant_jacobian(y, z, z):
        raise ValueError("affine_output: the model's CasADi output is not affine in z")
    C, e = (np.asarray(v, dtype=float) for v in ca.Function("Ce", [z], [ca.jacobian(y, z), y])(np.zeros(n_z)))
    rows = slice(None) if outputs is None else np.asarray(outputs, dtype=int)
    return C[rows], e.ravel()[rows]
