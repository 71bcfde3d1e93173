"""Parameters of the tendon-driven Cosserat-rod continuum arm.

:class:`ContinuumArmParams` is a frozen, picklable dataclass. Its *physical* entries form the
flat parameter vector passed to the CasADi Functions (``param_names`` / :meth:`vector`, so
they can later become tunable FMU variables); its *structural* entries (input mode, grid,
scheme, sub-steps, solver settings) change the generated code and are not in the vector.

Defaults are the recommended set of the project's rod notes (§6): a nitinol backbone scaled
to L = 0.4 m with spacer-disk mass folded into the density, three tendons at 15 mm and 120 deg,
Kelvin-Voigt bending damping with a 10 ms time constant, gravity along -x of the base frame.
One deliberate change: the default grid is RK4 with 21 nodes (ds = 2 cm) instead of 41. RK4
is fourth order in arc length: at 21 nodes the constant-curvature tip error is 9e-8 L, random
equilibria over the input box differ from an 81-node reference by at most 1.0e-7 m (41 nodes:
5.9e-9 m) and a 6 s OOD-like rollout by at most 2.8e-6 m (41 nodes: 1.7e-7 m), far below the
centimetre errors the predictors are judged on, while each step costs half. Use
``n_nodes=41`` for the notes' resolution.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

__all__ = ["ContinuumArmParams", "PARAM_NAMES", "U_MAX", "LOAD_PARAMS", "LOAD_RAMP_STAGES"]

#: Bound of the tendon-displacement input (m): u in [-U_MAX, U_MAX], positive pulls.
U_MAX = 0.025

#: Names of the entries of the flat parameter vector, in order (see ContinuumArmParams).
PARAM_NAMES: tuple[str, ...] = (
    "length",
    "radius",
    "youngs_modulus",
    "shear_modulus",
    "density",
    "tendon_offset",
    "tendon_angle_1",
    "tendon_angle_2",
    "tendon_angle_3",
    "tendon_base_length",
    "tendon_compliance",
    "B_se_1",
    "B_se_2",
    "B_se_3",
    "B_bt_1",
    "B_bt_2",
    "B_bt_3",
    "drag_1",
    "drag_2",
    "drag_3",
    "gravity_x",
    "gravity_y",
    "gravity_z",
    "tip_force_x",
    "tip_force_y",
    "tip_force_z",
    "tip_moment_x",
    "tip_moment_y",
    "tip_moment_z",
    "dt",
    "alpha",
)

#: Indices in the parameter vector of the external loads (gravity, tip force, tip moment): the
#: quantities an equilibrium solve ramps from zero when the direct solve fails.
LOAD_PARAMS: tuple[int, ...] = tuple(
    i for i, n in enumerate(PARAM_NAMES) if n.startswith(("gravity", "tip_force", "tip_moment"))
)
#: Numbers of equal load-ramp stages tried, in order, after a failed direct equilibrium solve.
LOAD_RAMP_STAGES: tuple[int, ...] = (4, 16)

_INPUT_MODES = ("displacement", "tension")
_SCHEMES = ("rk4", "euler")


def _vec3(name: str, value) -> tuple[float, float, float]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"ContinuumArmParams.{name} must be 3 numbers, got {value!r}") from exc
    if arr.shape != (3,):
        raise ValueError(f"ContinuumArmParams.{name} must have 3 entries, got {arr.size}")
    if not np.isfinite(arr).all():
        raise ValueError(f"ContinuumArmParams.{name} must be finite, got {tuple(arr)}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class ContinuumArmParams:
    """Physical and numerical parameters of :class:`~fmu_models.ContinuumArm` (SI units).

    The parameters come in four groups, in this order: geometry and material (``length`` to
    ``density``); tendons, three straight tendons parallel to the backbone and terminated at
    the tip plate (``tendon_offset`` to ``tendon_compliance``); damping and loads (``B_se`` to
    ``tip_moment``); actuation and numerics, structural: they change the generated code
    (``input_mode`` to ``max_iter``).

    Parameters
    ----------
    length : float, default 0.40
        Backbone length L (m).
    radius : float, default 0.70e-3
        Radius of the solid circular backbone (m). A = pi r^2, I = pi r^4 / 4, J = 2 I.
    youngs_modulus : float, default 54e9
        E (Pa), nitinol.
    poisson_ratio : float, default 0.3
        Used for G = E / (2 (1 + nu)) unless ``shear_modulus`` is given.
    shear_modulus : float or None, default None
        G (Pa); overrides ``poisson_ratio``.
    density : float, default 14000
        Effective density (kg/m^3): about twice nitinol, the spacer disks folded in.
    tendon_offset : float, default 0.015
        Distance rho_t of every tendon from the backbone axis (m).
    tendon_angles : 3 floats, default (0, 2 pi/3, 4 pi/3)
        Angular position of each tendon in the cross-section (rad, from the body x axis).
    tendon_base_length : float, default 0
        Tendon length l_q between the base plate and the actuator (m), which also stretches.
    tendon_compliance : float, default 1e-3
        c (1/N): a tendon of rest length l* stretches by l* c tau (series spring 1/(c l*)).
    B_se : 3 floats, default (0, 0, 0)
        Shear/extension Kelvin-Voigt damping diag (N s); 0 as Till recommends.
    B_bt : 3 floats or None, default None
        Bending/torsion damping diag (N m^2 s); None means ``damping_time * K_bt`` with
        K_bt = diag(EI, EI, GJ).
    damping_time : float, default 0.01
        Kelvin-Voigt time constant (s) used when ``B_bt`` is None (zeta_1 about 7.6 %).
    drag : 3 floats, default (1e-4, 1e-4, 1e-4)
        Square-law air drag C (kg/m^2), body frame: f_drag = -R C (q .* |q|).
    gravity : 3 floats, default (-9.81, 0, 0)
        Gravitational acceleration in the base frame (m/s^2); -x is perpendicular to the
        unbent arm (Till's convention).
    tip_force, tip_moment : 3 floats each, default zeros
        External point force (N) and moment (N m) on the tip plate, world frame.
    input_mode : {"displacement", "tension"}, default "displacement"
        ``displacement``: u is the tendon pull-in (m), in [-0.025, 0.025], positive pulls;
        ``tension``: u is the tendon tension (N), >= 0.
    n_nodes : int, default 21
        Arc-length grid points, base to tip; n_nodes - 1 must be a multiple of 5 so the six
        output points s = 0, L/5, ..., L are grid points.
    scheme : {"rk4", "euler"}, default "rk4"
        Integrator in arc length (same for statics and dynamics). RK4 uses BDF-alpha history
        values at interval midpoints interpolated linearly (Till).
    dt : float, default 0.03
        Sample period (s). Tunable: it is in the parameter vector.
    n_substeps : int, default 1
        Implicit BDF-alpha steps of dt / n_substeps per sample.
    alpha : float, default -0.3
        BDF-alpha parameter in [-0.5, 0]; 0 is BDF2, -0.5 trapezoidal.
    slack_smoothing : float, default 1e-4
        Smoothing of the tension/slack split (see :mod:`fmu_models.rod.model`).
    tol : float, default 1e-8
        Acceptance bound on the inf-norm of the scaled shooting residual (force N, moment/L N,
        tendon length mm).
    max_iter : int, default 40
        Newton iterations per solve.
    """

    length: float = 0.40
    radius: float = 0.70e-3
    youngs_modulus: float = 54e9
    poisson_ratio: float = 0.3
    shear_modulus: float | None = None
    density: float = 14000.0
    tendon_offset: float = 0.015
    tendon_angles: tuple[float, float, float] = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)
    tendon_base_length: float = 0.0
    tendon_compliance: float = 1e-3
    B_se: tuple[float, float, float] = (0.0, 0.0, 0.0)
    B_bt: tuple[float, float, float] | None = None
    damping_time: float = 0.01
    drag: tuple[float, float, float] = (1e-4, 1e-4, 1e-4)
    gravity: tuple[float, float, float] = (-9.81, 0.0, 0.0)
    tip_force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tip_moment: tuple[float, float, float] = (0.0, 0.0, 0.0)
    input_mode: str = "displacement"
    n_nodes: int = 21
    scheme: str = "rk4"
    dt: float = 0.03
    n_substeps: int = 1
    alpha: float = -0.3
    slack_smoothing: float = 1e-4
    tol: float = 1e-8
    max_iter: int = 40

    def __post_init__(self):
        positive = ("length", "radius", "youngs_modulus", "density", "tendon_offset", "dt", "slack_smoothing", "tol")
        for name in positive:
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"ContinuumArmParams.{name} must be a finite number > 0, got {v!r}")
        nonneg = ("tendon_base_length", "tendon_compliance", "damping_time")
        for name in nonneg:
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"ContinuumArmParams.{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.poisson_ratio, (int, float)) and -1.0 < self.poisson_ratio < 0.5):
            raise ValueError(f"ContinuumArmParams.poisson_ratio must be in (-1, 0.5), got {self.poisson_ratio!r}")
        if self.shear_modulus is not None and not (
            isinstance(self.shear_modulus, (int, float)) and math.isfinite(self.shear_modulus) and self.shear_modulus > 0
        ):
            raise ValueError(f"ContinuumArmParams.shear_modulus must be None or a finite number > 0, got {self.shear_modulus!r}")
        for name in ("tendon_angles", "B_se", "drag", "gravity", "tip_force", "tip_moment"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name)))
        if self.B_bt is not None:
            object.__setattr__(self, "B_bt", _vec3("B_bt", self.B_bt))
        for name in ("B_se", "drag") + (("B_bt",) if self.B_bt is not None else ()):
            if min(getattr(self, name)) < 0:
                raise ValueError(f"ContinuumArmParams.{name} must be >= 0, got {getattr(self, name)}")
        if self.tendon_offset >= 0.5 * self.length:
            raise ValueError(f"ContinuumArmParams.tendon_offset={self.tendon_offset} is not small against length={self.length}")
        if self.input_mode not in _INPUT_MODES:
            raise ValueError(f"ContinuumArmParams.input_mode must be one of {_INPUT_MODES}, got {self.input_mode!r}")
        if self.scheme not in _SCHEMES:
            raise ValueError(f"ContinuumArmParams.scheme must be one of {_SCHEMES}, got {self.scheme!r}")
        if not isinstance(self.n_nodes, int) or self.n_nodes < 6 or (self.n_nodes - 1) % 5:
            raise ValueError(f"ContinuumArmParams.n_nodes must be an int 5k+1 >= 6 (outputs at s = 0, L/5, ..., L), got {self.n_nodes!r}")
        if not isinstance(self.n_substeps, int) or self.n_substeps < 1:
            raise ValueError(f"ContinuumArmParams.n_substeps must be an int >= 1, got {self.n_substeps!r}")
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ValueError(f"ContinuumArmParams.max_iter must be an int >= 1, got {self.max_iter!r}")
        if not (isinstance(self.alpha, (int, float)) and -0.5 <= self.alpha <= 0.0):
            raise ValueError(f"ContinuumArmParams.alpha must be in [-0.5, 0], got {self.alpha!r}")

    # ------------------------------------------------------------------ derived quantities
    @property
    def G(self) -> float:
        """Shear modulus (Pa)."""
        if self.shear_modulus is not None:
            return float(self.shear_modulus)
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def area(self) -> float:
        return math.pi * self.radius**2

    @property
    def second_moment(self) -> float:
        """I = pi r^4 / 4 (m^4)."""
        return math.pi * self.radius**4 / 4.0

    @property
    def EI(self) -> float:
        return self.youngs_modulus * self.second_moment

    @property
    def EA(self) -> float:
        return self.youngs_modulus * self.area

    @property
    def GJ(self) -> float:
        return self.G * 2.0 * self.second_moment

    @property
    def B_bt_resolved(self) -> tuple[float, float, float]:
        if self.B_bt is not None:
            return self.B_bt
        t = self.damping_time
        return (t * self.EI, t * self.EI, t * self.GJ)

    def tendon_positions(self) -> np.ndarray:
        """Body-frame tendon offsets r_i, shape (3, 3) (row i = tendon i, m)."""
        a = np.asarray(self.tendon_angles)
        return self.tendon_offset * np.stack([np.cos(a), np.sin(a), np.zeros(3)], axis=1)

    # ------------------------------------------------------------------ flat vector
    def vector(self) -> np.ndarray:
        """The flat parameter vector, entries named by :data:`PARAM_NAMES` (31,)."""
        v = [
            self.length,
            self.radius,
            self.youngs_modulus,
            self.G,
            self.density,
            self.tendon_offset,
            *self.tendon_angles,
            self.tendon_base_length,
            self.tendon_compliance,
            *self.B_se,
            *self.B_bt_resolved,
            *self.drag,
            *self.gravity,
            *self.tip_force,
            *self.tip_moment,
            self.dt,
            self.alpha,
        ]
        out = np.asarray(v, dtype=float)
        assert out.shape == (len(PARAM_NAMES),)
        return out

    def structural_key(self) -> dict:
        """The entries that change the generated code (part of the compile-cache key)."""
        return {
            "input_mode": self.input_mode,
            "n_nodes": self.n_nodes,
            "scheme": self.scheme,
            "n_substeps": self.n_substeps,
            "slack_smoothing": self.slack_smoothing,
            "tol": self.tol,
            "max_iter": self.max_iter,
        }

    def to_dict(self) -> dict:
        """JSON-ready dict of all fields (for metadata)."""
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ContinuumArmParams":
        """Rebuild from a dict of fields (lists become tuples); ValueError for unknown keys.

        Parameters
        ----------
        d : dict
            Field name -> value; missing fields take their defaults.

        Returns
        -------
        ContinuumArmParams
        """
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"ContinuumArmParams: unknown fields {sorted(unknown)}")
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
        return cls(**kw)
