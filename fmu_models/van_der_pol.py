"""Van der Pol oscillator with an additive input on the velocity equation.

    x1' = x2
    x2' = mu (1 - x1^2) x2 - x1 + b u

With the default zero input (or ``b = 0``) this is the classic oscillator used by Bruder,
Bombara & Wood (IJRR 2025), whose Koopman models carry a constant dummy input ``u = 1`` that does
not enter the dynamics; build that case with ``VanDerPolParams(mu, input_gain=0.0)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .base import EquilibriumResult
from .fmu_interface import Variable
from .ode import ODEPlant

__all__ = ["VanDerPol", "VanDerPolParams", "MU_TEMPLATE"]

#: Template damping of the benchmark's approximate model (the value [17]'s code uses; the HYBRID
#: paper rounds it to 0.72).
MU_TEMPLATE = 0.7243503618806217


@dataclass(frozen=True)
class VanDerPolParams:
    """Parameters of the Van der Pol oscillator (dimensionless time units, here seconds).

    Parameters
    ----------
    mu : float
        Nonlinear damping, >= 0.
    input_gain : float
        Gain ``b`` of the input on x2' (1 / s^2 per input unit). 0 makes the input a dummy.
    """

    mu: float = 1.0
    input_gain: float = 1.0

    def __post_init__(self):
        if not float(self.mu) >= 0:
            raise ValueError(f"VanDerPolParams.mu must be >= 0, got {self.mu!r}")
        if not abs(float(self.input_gain)) < float("inf"):
            raise ValueError(f"VanDerPolParams.input_gain must be finite, got {self.input_gain!r}")


class VanDerPol(ODEPlant):
    """Van der Pol plant, state ``x = [x1, x2]``, input ``u = [u]`` (default zero).

    Parameters
    ----------
    params : VanDerPolParams, default VanDerPolParams()
    dt : float, default 0.02
        Sample period (s).
    n_substeps : int, default 10
        RK4 sub-steps per sample period.

    Notes
    -----
    Parameter vector order: ``(mu, input_gain)``.
    """

    name = "van_der_pol"
    n_x = 2
    n_u = 1
    state_names = ("x1", "x2")
    params_type = VanDerPolParams
    default_x0 = (1.0, 0.0)
    state_descriptions = ("position x1 (-)", "velocity x2 (-)")
    #: Dimensionless oscillator: no units, and no bound on the additive input. The fixed point
    #: under a constant input, ``x = [b u, 0]``, is unstable for ``|b u| < 1`` (the origin of the
    #: unforced benchmark is surrounded by the limit cycle) and stable only for ``|b u| > 1`` (a
    #: Hopf bifurcation at ``|b u| = 1``): two rays, no interval around the start input 0, and
    #: no actuator or protocol range to take a bound from (the benchmark runs it unforced).
    #: ``anchortools learn`` therefore needs ``--bounds`` here (e.g. ``u=1.2:3`` for the stable
    #: branch; over a box around 0 the settling runs in ``|b u| < 1`` do not settle).
    input_variables = (Variable("u", 0.0, "input u on x2' (-)"),)
    parameter_variables = (
        Variable("mu", description="nonlinear damping (-)", min=0.0),
        Variable("input_gain", description="gain b of the input on x2' (1/s^2 per input unit)"),
    )

    @staticmethod
    def rhs_expr(x, u, p):
        """``[x2, mu (1 - x1^2) x2 - x1 + b u]``.

        Parameters
        ----------
        x : casadi.SX (2 x 1)
            State [x1, x2].
        u : casadi.SX (1 x 1)
            Input.
        p : casadi.SX (2 x 1)
            Parameters ``(mu, input_gain)``.

        Returns
        -------
        casadi.SX (2 x 1)
        """
        mu, b = p[0], p[1]
        return ca.vertcat(x[1], mu * (1 - x[0] ** 2) * x[1] - x[0] + b * u[0])

    def equilibrium(self, u, seed=None) -> EquilibriumResult:
        """Fixed point under a constant input: ``x = [b u, 0]``. Its linearisation has
        determinant 1 and trace ``mu (1 - (b u)^2)``: asymptotically stable for mu > 0 and
        ``|b u| > 1``, unstable for mu > 0 and ``|b u| < 1`` (the unforced origin, inside the
        limit cycle), a centre for mu = 0. ``seed`` is unused (closed form).

        Parameters
        ----------
        u : array (1,)
            Constant input.
        seed : None
            Unused.

        Returns
        -------
        EquilibriumResult
            ``x = [b u, 0]``; ``info["stable"]``: ``mu (1 - (b u)^2) < 0``.
        """
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape != (1,) or not np.isfinite(u).all():
            raise ValueError(f"{self.name}.equilibrium: u must be one finite number, got {u!r}")
        x = np.array([self.params.input_gain * u[0], 0.0])
        residual = float(np.abs(self.rhs(x, u)).max())
        return EquilibriumResult(x=x, converged=True, residual=residual,
                                 info={"stable": bool(self.params.mu * (1.0 - x[0] ** 2) < 0)})

    def simulate(self, u_seq=None, x0=None, n_steps: int | None = None):
        """As :meth:`ODEPlant.simulate`; ``u_seq=None`` means zero input for ``n_steps`` samples.

        Parameters
        ----------
        u_seq : array (T, 1), optional
            Inputs; ``u_seq[k]`` acts from t_k to t_{k+1}.
        x0 : array (2,), optional
            Initial state (default :attr:`default_x0`).
        n_steps : int, optional
            Number of samples T when ``u_seq`` is None.

        Returns
        -------
        SimulationResult
        """
        if u_seq is None:
            if n_steps is None:
                raise ValueError("van_der_pol.simulate: give u_seq or n_steps")
            u_seq = np.zeros((int(n_steps), self.n_u))
        return super().simulate(u_seq, x0)
