"""Pendulum hanging from a cart driven by a horizontal force, reduced to the state [phi, phidot].

Model (point mass ``m`` on a massless rod of length ``l``, cart mass ``M``, frictionless cart,
viscous pivot damping torque ``-c phidot``, horizontal force ``u`` on the cart; ``phi = 0`` is
hanging straight down). The Lagrangian of the full system with cart position ``s`` gives

    (M + m) s'' + m l cos(phi) phi'' - m l sin(phi) phi'^2 = u
    m l cos(phi) s'' + m l^2 phi''  + m g l sin(phi)       = -c phi'

and eliminating ``s''`` (the cart position and velocity do not enter the pendulum dynamics)

    phi'' = [ -(g/l) sin(phi) - c phi' / (m l^2) - cos(phi) (u + m l phi'^2 sin(phi)) / (l (M + m)) ]
            / (1 - m cos^2(phi) / (M + m))

which is the form used by Bruder, Bombara & Wood (IJRR 2025) for their pendulum-on-a-cart
benchmark. :data:`TRUE_PARAMS` and :data:`TEMPLATE_PARAMS` are that paper's true plant and its
wrong-parameter template model.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .base import EquilibriumResult
from .fmu_interface import Variable
from .ode import ODEPlant

__all__ = ["PendulumCart", "PendulumCartParams", "TRUE_PARAMS", "TEMPLATE_PARAMS"]


@dataclass(frozen=True)
class PendulumCartParams:
    """Physical parameters of the pendulum on a cart (SI units).

    Parameters
    ----------
    m : float
        Pendulum bob mass (kg), > 0.
    M : float
        Cart mass (kg), > 0.
    c : float
        Viscous pivot damping coefficient (N m s / rad), >= 0.
    l : float
        Rod length, pivot to bob (m), > 0.
    g : float
        Gravitational acceleration (m / s^2).
    """

    m: float = 1.0
    M: float = 1.0
    c: float = 0.2
    l: float = 1.0
    g: float = 9.81

    def __post_init__(self):
        for name in ("m", "M", "l"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"PendulumCartParams.{name} must be > 0, got {getattr(self, name)!r}")
        if not float(self.c) >= 0:
            raise ValueError(f"PendulumCartParams.c must be >= 0, got {self.c!r}")


#: The "true" plant of the benchmark: m = M = 1 kg, c = 0.2, l = 1 m, g = 9.81 m/s^2.
TRUE_PARAMS = PendulumCartParams(m=1.0, M=1.0, c=0.2, l=1.0, g=9.81)
#: The wrong-parameter template model: m = 0.9 kg, M = 1.1 kg, c = 1.0 (l and g as the true plant).
TEMPLATE_PARAMS = PendulumCartParams(m=0.9, M=1.1, c=1.0, l=1.0, g=9.81)


class PendulumCart(ODEPlant):
    """Pendulum-on-a-cart plant, state ``x = [phi (rad), phidot (rad/s)]``, input ``u = [F (N)]``.

    Parameters
    ----------
    params : PendulumCartParams, default TRUE_PARAMS
    dt : float, default 0.02
        Sample period (s).
    n_substeps : int, default 10
        RK4 sub-steps per sample period.

    Notes
    -----
    ``PendulumCart.true()`` and ``PendulumCart.template()`` build the two benchmark variants.
    Parameter vector order: ``(m, M, c, l, g)``.
    """

    name = "pendulum_cart"
    n_x = 2
    n_u = 1
    state_names = ("phi", "phidot")
    params_type = PendulumCartParams
    default_x0 = (0.0, 0.0)
    state_descriptions = ("pendulum angle from hanging down (rad)", "pendulum angular rate (rad/s)")
    state_units = ("rad", "rad/s")
    #: The force is declared within [-10, 10] N, a protocol bound: the model's ideal force on a
    #: frictionless cart has no physical limit, and 10 N is the larger of the two forcing cases of
    #: the project's benchmark protocol (Bruder et al.'s |F| <= 1 N and <= 10 N,
    #: :class:`~anchortools.studies.benchmarks_config.PendulumProtocol`), the range over which the
    #: benchmark drives it. Every constant force in it has one stable equilibrium on the hanging
    #: branch, ``phi = atan(-F / ((M + m) g))`` (|phi| <= 27 deg at 10 N for the true plant), so
    #: ``anchortools learn`` needs no ``--bounds``. The FMU refuses forces outside (the native
    #: plant does not check them).
    input_variables = (Variable("u", 0.0, "horizontal force on the cart (N), within the benchmark's +-10 N",
                                min=-10.0, max=10.0, unit="N"),)
    #: Default stop time of the FMU (its default experiment and reference result): 80 s, long
    #: enough to settle. The lightly damped swing (decay rate c / (2 m l^2 (1 - m / (M + m))) =
    #: 0.2 /s, time constant 5 s, at 0.7 Hz for the true plant) meets ``anchortools learn``'s
    #: settling criterion (rate <= 0.1 % of the output's size per second for 5 % of the limit)
    #: 50 s after a 10 N step from rest (measured), so learn, whose settling limit is this stop
    #: time, needs no --settle-time.
    reference_stop_time = 80.0
    parameter_variables = (
        Variable("m", description="pendulum bob mass (kg)", min=0.0, min_open=True),
        Variable("M", description="cart mass (kg)", min=0.0, min_open=True),
        Variable("c", description="viscous pivot damping (N m s/rad)", min=0.0),
        Variable("l", description="rod length, pivot to bob (m)", min=0.0, min_open=True),
        Variable("g", description="gravitational acceleration (m/s^2)"),
    )

    @classmethod
    def true(cls, dt: float = 0.02, n_substeps: int = 10) -> "PendulumCart":
        """The benchmark's true plant (:data:`TRUE_PARAMS`).

        Parameters
        ----------
        dt : float, default=0.02
            Sample period (s).
        n_substeps : int, default=10
            RK4 sub-steps per sample.

        Returns
        -------
        PendulumCart
        """
        return cls(TRUE_PARAMS, dt=dt, n_substeps=n_substeps)

    @classmethod
    def template(cls, dt: float = 0.02, n_substeps: int = 10) -> "PendulumCart":
        """The wrong-parameter template model (:data:`TEMPLATE_PARAMS`).

        Parameters
        ----------
        dt : float, default=0.02
            Sample period (s).
        n_substeps : int, default=10
            RK4 sub-steps per sample.

        Returns
        -------
        PendulumCart
        """
        return cls(TEMPLATE_PARAMS, dt=dt, n_substeps=n_substeps)

    @staticmethod
    def rhs_expr(x, u, p):
        """Pendulum angle dynamics of the cart-pendulum, ``[phidot, phiddot]``.

        Parameters
        ----------
        x : casadi.SX (2 x 1)
            State [phi (rad), phidot (rad/s)].
        u : casadi.SX (1 x 1)
            Horizontal force on the cart (N).
        p : casadi.SX (5 x 1)
            Parameters ``(m, M, c, l, g)``.

        Returns
        -------
        casadi.SX (2 x 1)
            ``[phidot (rad/s), phiddot (rad/s^2)]``.
        """
        phi, phidot = x[0], x[1]
        m, M, c, l, g = p[0], p[1], p[2], p[3], p[4]
        F = u[0]
        s, co = ca.sin(phi), ca.cos(phi)
        num = -(g / l) * s - c * phidot / (m * l**2) - co * (F + m * l * phidot**2 * s) / (l * (M + m))
        den = 1 - m * co**2 / (M + m)
        return ca.vertcat(phidot, num / den)

    def fmu_outputs(self, x, p):
        """The bob position relative to the pivot, ``(l sin(phi), -l cos(phi))`` (m).

        Parameters
        ----------
        x : casadi.SX (2 x 1)
            State symbols [phi (rad), phidot (rad/s)].
        p : casadi.SX (5 x 1)
            Parameter symbols ``(m, M, c, l, g)``.

        Returns
        -------
        y : casadi.SX (2 x 1)
            ``[l sin(phi), -l cos(phi)]`` (m).
        variables : tuple of Variable
            ``tip.p[1]`` (horizontal) and ``tip.p[2]`` (vertical, up positive).
        """
        l = p[self.param_names.index("l")]
        y = ca.vertcat(l * ca.sin(x[0]), -l * ca.cos(x[0]))
        return y, (Variable("tip.p[1]", 0.0, "bob position relative to the pivot, horizontal (m)", unit="m"),
                   Variable("tip.p[2]", 0.0, "bob position relative to the pivot, vertical, up positive (m)", unit="m"))

    def equilibrium(self, u, seed=None) -> EquilibriumResult:
        """Steady state of [phi, phidot] under a constant force ``u`` (N).

        The cart then accelerates uniformly and the pendulum trails at the angle with
        ``phi'' = 0``: ``(M + m) g sin(phi) = -u cos(phi)``, i.e. ``phi = atan(-u / ((M + m) g))``
        (the hanging branch, |phi| < pi/2; stable for c > 0). ``seed`` is unused (closed form).

        Parameters
        ----------
        u : array (1,)
            Constant force (N).
        seed : None
            Unused.

        Returns
        -------
        EquilibriumResult with x = [phi, 0]; info holds the cart acceleration (m/s^2).
        """
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape != (1,) or not np.isfinite(u).all():
            raise ValueError(f"{self.name}.equilibrium: u must be one finite force, got {u!r}")
        q = self.params
        phi = float(np.arctan(-u[0] / ((q.M + q.m) * q.g)))
        x = np.array([phi, 0.0])
        residual = float(np.abs(self.rhs(x, u)).max())
        return EquilibriumResult(x=x, converged=True, residual=residual,
                                 info={"cart_acceleration": float(u[0] / (q.M + q.m))})

    def energy(self, x):
        """Mechanical energy (J) of the reduced system when the total horizontal momentum is zero.

        With ``u = 0`` the cart momentum ``p_s = (M+m) s' + m l cos(phi) phi'`` is conserved and the
        total energy is ``p_s^2 / (2 (M+m)) + E(phi, phi')`` with

            E = 1/2 m l^2 phi'^2 (1 - m cos^2(phi) / (M+m)) - m g l cos(phi),

        so ``E`` is conserved by the reduced ODE when ``u = 0`` and ``c = 0``.

        Parameters
        ----------
        x : array (..., 2)

        Returns
        -------
        array (...,)
        """
        x = np.asarray(x, dtype=float)
        q = self.params
        phi, phidot = x[..., 0], x[..., 1]
        kin = 0.5 * q.m * q.l**2 * phidot**2 * (1 - q.m * np.cos(phi) ** 2 / (q.M + q.m))
        return kin - q.m * q.g * q.l * np.cos(phi)
