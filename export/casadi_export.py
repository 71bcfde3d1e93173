"""Fitted models as CasADi Functions (for MPC, code generation, or any CasADi user).

Any fitted model in state-space form (:class:`anchortools.core.capabilities.CasadiForm`: the
anchored predictors, N4SID, DMDc, EDMDc, the Koopman baselines, SINDYc and the MLP direct model) is
exported from its own CasADi expressions, so the Functions equal the numpy model to round-off:

* ``to_casadi(model)``: the step ``F(z, u) -> z_next`` of the internal state;
* ``output_function(model)``: ``H(z) -> y``, the predicted (physical) state of an internal state;
* ``rollout_function(model, N)``: ``R(z0, U) -> Y``, the outputs of N steps (``mapaccum``).

The internal state ``z`` starts from measurements with ``model.encode(x)``; iterating ``F`` from
``encode(x0)`` and mapping with ``H`` reproduces ``model.rollout(x0, u)``. For a **memoryless**
model (``z`` is the state itself: ``n_z_ == n_x_`` and ``H`` the identity) the names are those
of the state, ``F(x, u) -> x_next``, ``H(x) -> y`` and ``R(x0, U) -> X``, and ``encode`` is the
identity; for a latent (N4SID) or delay-embedded model they are ``z``, ``z_next``, ``y``.

Saturations become ``fmin``/``fmax``: exact, but only piecewise differentiable, which
gradient-based solvers usually tolerate; drop them (``clip_*=None`` when fitting) for
smooth MPC models.
"""

from __future__ import annotations

from numbers import Integral

import casadi as ca
from sklearn.utils.validation import check_is_fitted

from anchortools.core.capabilities import CasadiForm

__all__ = ["to_casadi", "output_function", "rollout_function"]


def _symbols(model, kind: str):
    """(z, u, memoryless) symbols of a fitted CasadiForm model; ValueError otherwise."""
    if not isinstance(model, CasadiForm):
        if callable(getattr(model, "fit", None)):
            check_is_fitted(model)  # an unfitted model has no state-space form yet: NotFittedError
        raise ValueError(f"to_casadi exports a fitted model in state-space form (CasadiForm), got {type(model).__name__}")
    if kind not in ("MX", "SX"):
        raise ValueError(f"kind must be 'MX' or 'SX', got {kind!r}")
    sym = ca.MX if kind == "MX" else ca.SX
    z, u = sym.sym("z", model.n_z_), sym.sym("u", model.n_u_)
    memoryless = model.n_z_ == model.n_x_ and ca.is_equal(model.casadi_output(z), z)
    return z, u, memoryless


def to_casadi(model, name: str = "predictor", kind: str = "MX") -> ca.Function:
    """The one-step map of a fitted model's internal state, ``F(z, u) -> z_next``.

    Parameters
    ----------
    model : estimator with the CasadiForm capability
        Fitted (e.g. an AnchoredPredictor, N4SID, DMDc, EDMDKoopman or MLPDynamics).
    name : str
        Name of the Function.
    kind : {"MX", "SX"}
        Symbol type; MX keeps dense matrix products (faster for 144 states), SX gives an
        expression graph (fast AD, code generation of scalar code).

    Returns
    -------
    casadi.Function
        Inputs ``z`` (n_z, 1) and ``u`` (n_u, 1, physical units); output ``z_next`` (n_z, 1).
        Memoryless models (z = x): ``x``, ``u`` -> ``x_next``, equal to ``model.step``.
    """
    z, u, memoryless = _symbols(model, kind)
    names = (["x", "u"], ["x_next"]) if memoryless else (["z", "u"], ["z_next"])
    return ca.Function(name, [z, u], [model.casadi_step(z, u)], *names)


def output_function(model, name: str = "output", kind: str = "MX") -> ca.Function:
    """The output map of a fitted model's internal state, ``H(z) -> y``.

    Parameters
    ----------
    model : estimator with the CasadiForm capability
        Fitted.
    name : str
        Name of the Function.
    kind : {"MX", "SX"}
        As in :func:`to_casadi`.

    Returns
    -------
    casadi.Function
        Input ``z`` (n_z, 1) (``x`` for a memoryless model); output ``y`` (n_x, 1), the
        predicted state in physical units.
    """
    z, _, memoryless = _symbols(model, kind)
    return ca.Function(name, [z], [model.casadi_output(z)], ["x" if memoryless else "z"], ["y"])


def rollout_function(model, n_steps: int, name: str = "rollout", kind: str = "MX") -> ca.Function:
    """``R(z0, U) -> Y``: the outputs of N steps of :func:`to_casadi` (``mapaccum``).

    Parameters
    ----------
    model : estimator with the CasadiForm capability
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
        ``z0`` (n_z, 1), e.g. ``model.encode(x0)[0]``, and ``U`` (n_u, N) -> ``Y`` (n_x, N)
        holding y_1 .. y_N, equal to ``model.rollout(x0, U.T[None])[0, 1:].T``. Memoryless
        models: ``R(x0, U) -> X`` with the names ``x``, ``u``, ``x_next`` of :func:`to_casadi`.
    """
    if isinstance(n_steps, bool) or not isinstance(n_steps, Integral) or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    F = to_casadi(model, f"{name}_step", kind)
    if F.name_in(0) == "x":  # memoryless: the states are the outputs
        return F.mapaccum(name, int(n_steps), ["x"], ["x_next"])
    sym = ca.MX if kind == "MX" else ca.SX
    z0, U = sym.sym("z0", model.n_z_), sym.sym("U", model.n_u_, int(n_steps))
    Z = F.mapaccum(f"{name}_states", int(n_steps))(z0, U)
    Y = output_function(model, f"{name}_output", kind).map(int(n_steps))(Z)
    return ca.Function(name, [z0, U], [Y], ["z0", "U"], ["Y"])
