"""A physics prior as an anchor: the one-step map of a (template) model.

Instead of contracting toward an equilibrium, the anchored state can be the template model's
prediction ``x_bar = F(x, u)`` (e.g. one RK4 sample period of a wrong-parameter pendulum, the
HYBRID of the paper's benchmarks, Sec. IV-B). The residual then learns ``x_{k+1} - F(x_k, u_k)``
through the same code path as the equilibrium anchor.

``F`` is a CasADi Function ``(x, u) -> x_next`` in physical units. It is stored expanded to an
``SXFunction`` -- a pure expression graph with no external code -- so a saved predictor carries
its prior without pickle and without loading any shared library.
"""

from __future__ import annotations

import numpy as np

__all__ = ["OneStepPrior", "prior_from_plant"]


def _casadi():
    import casadi

    return casadi


class OneStepPrior:
    """Vectorised evaluation of a CasADi one-step map ``F(x, u) -> x_next``.

    Parameters
    ----------
    function : casadi.Function
        Two inputs of sizes (n_x, 1) and (n_u, 1), one output of size (n_x, 1). It must be
        expandable to SX (no callbacks, no external code).
    """

    def __init__(self, function):
        ca = _casadi()
        if not isinstance(function, ca.Function):
            raise ValueError(f"a physics prior must be a casadi.Function (x, u) -> x_next, got {type(function).__name__}")
        if function.n_in() != 2 or function.n_out() != 1:
            raise ValueError(
                f"physics prior {function.name()!r} must have 2 inputs (x, u) and 1 output, "
                f"has {function.n_in()} and {function.n_out()}"
            )
        n_x, n_u = function.size1_in(0), function.size1_in(1)
        if function.size_in(0) != (n_x, 1) or function.size_in(1) != (n_u, 1) or function.size_out(0) != (n_x, 1):
            raise ValueError(
                f"physics prior {function.name()!r}: expected column inputs x (n_x, 1), u (n_u, 1) and output "
                f"(n_x, 1), got {function.size_in(0)}, {function.size_in(1)} -> {function.size_out(0)}"
            )
        try:
            self.function = function if function.class_name() == "SXFunction" else function.expand()
        except RuntimeError as exc:
            raise ValueError(f"physics prior {function.name()!r} cannot be expanded to SX: {exc}") from exc
        self.n_x, self.n_u = n_x, n_u
        self._maps: dict[int, object] = {}

    def predict(self, x, u) -> np.ndarray:
        """F for every row: x (m, n_x), u (m, n_u) -> (m, n_x)."""
        m = x.shape[0]
        if m not in self._maps:
            self._maps[m] = self.function.map(m)
        return np.asarray(self._maps[m](x.T, u.T)).T.reshape(m, self.n_x)

    # persistence (see anchortools.persistence)
    def _arrays(self) -> dict:
        return {"function": self.serialize()}

    def serialize(self) -> np.ndarray:
        return np.frombuffer(self.function.serialize().encode(), dtype=np.uint8)

    @classmethod
    def deserialize(cls, data: np.ndarray) -> "OneStepPrior":
        ca = _casadi()
        try:
            function = ca.Function.deserialize(np.asarray(data, dtype=np.uint8).tobytes().decode())
        except (RuntimeError, UnicodeDecodeError) as exc:
            raise ValueError(f"stored physics prior is not a valid CasADi Function ({exc})") from exc
        if function.class_name() != "SXFunction":
            raise ValueError(f"stored physics prior is a {function.class_name()}, only SXFunction is accepted")
        return cls(function)


def prior_from_plant(plant, params=None):
    """The one-step map ``(x, u) -> x_next`` of an ODE plant of :mod:`fmu_models` (whose
    ``sim_state`` is its state), as a CasADi Function with the parameters baked in."""
    ca = _casadi()
    step = plant.step_function()
    p = plant.param_vector() if params is None else np.asarray(params, dtype=float)
    x = ca.SX.sym("x", plant.n_x)
    u = ca.SX.sym("u", plant.n_u)
    x_next = step(x, u, p)[0]
    return ca.Function(f"{plant.name}_prior", [x, u], [x_next], ["x", "u"], ["x_next"])
