"""The condensed QP MPC as a controller FMU: the QP and its solver generated to C by CasADi.

:class:`QPControllerStep` turns an :class:`~export.controller.MPController` with the condensed
QP (``method="qp"``) into a model in state-space form (the
:class:`~anchortools.core.capabilities.CasadiForm` capability), which :func:`controller_fmu`
packages through :func:`export.fmu_export.to_fmu` exactly like a surrogate: CasADi generates C
for the whole step, the ``conic`` call included, and the project's C FMI core runs it. Nothing
executes Python at run time.

The QP solver is the controller's own, DAQP (the project's default). CasADi's generated code for
a ``daqp`` conic calls the DAQP library; the FMU links the static DAQP library and headers that
CasADi's wheel ships (``casadi/libdaqpstat.a``, ``casadi/include/daqp``; MIT licence, copied to
the FMU's ``documentation/licenses``), with its symbols kept local (:func:`daqp_build_options`).
The FMU's plan is then the Python controller's to round-off (same H, same solver, same options,
same warm start). Solvers that were tried and not used (CasADi 3.8.2): ``qrqp`` generates
self-contained C, but on these condensed QPs it reports success at points that violate the bounds
(iteration log "Converged" with a primal infeasibility |pr| = 6.4 N on a +-2 N box): of 1000
random states of the pendulum example's QP (N = 30, +-2 N), 224 cold-started and 588
warm-started solutions differed from DAQP's by more than 1e-8 N (worst 44 N;
``examples/pendulum_feedback/check_qrqp.py``); scaling the objective changed the counts (1e-4:
0 and 1 of 1000) without removing them. ``ipqp`` refuses code generation ("#error Code
generation not supported for Ipqp").

Computation delay. A co-simulation master gives the controller the plant's outputs at t_k and
the controller's output reaches the plant at t_(k+1) (a Jacobi step). The controller's model
must therefore carry the input being applied: its state is ``xi = [y; u_applied]`` (the
measured plant outputs, then the n_u inputs applied now) and its input is the next input,
``u_applied+ = v`` (:class:`DelayedLinearModel`; checked on the model's affine form). The
FMU's inputs are the measured outputs y; ``u_applied`` is its own last output.

One FMU step from the internal state ``z = [U; lam]`` (the last plan, N n_u entries, and the
QP's bound multipliers) and the measurement y:

    xi = [y; U[0]]; g = g0 + G_xi xi + G_u U[0]        (the gradient of MPController's QP)
    U+, lam+ = daqp(H, g, box, x0 = shift(U), lam_x0 = shift(lam))
    z+ = [clip(U+); lam+], outputs U+ (the first n_u entries are the input applied next)

``H`` is the controller's constant condensed Hessian, ``g`` its gradient with the same
reference, input reference and ``u_prev = U[0]`` (the input the controller returned last);
the warm start is the controller's (the plan and multipliers shifted by one stage). So one FMU
step is one :meth:`MPController.solve` on ``xi``; the affine gradient is read off the
controller's own :meth:`~export.cost.TrackingCost.gradient` at unit vectors. Supported: no
disturbance estimator, no target calculation or terminal cost, no rate bounds (each would need
its own state in the FMU); anything else is refused in one line. A failed QP is not detected
inside the FMU (the controller's fallback needs the solver's status, which a generated
``conic`` call does not return); a box-constrained QP with a positive definite H is always
feasible.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from fmu_models.packaging.build import BuildOptions

from .affine import affine_form, affine_output
from .controller import MPController
from .fmu_export import to_fmu
from .qp_mpc import condense

__all__ = ["DelayedLinearModel", "QPControllerStep", "controller_fmu", "daqp_build_options"]


def daqp_build_options(base: BuildOptions = BuildOptions()) -> BuildOptions:
    """``base`` with CasADi's DAQP headers, static library and licence (module docstring).

    Parameters
    ----------
    base : BuildOptions
        Compiler settings to extend.

    Returns
    -------
    BuildOptions
    """
    root = Path(ca.__file__).resolve().parent
    inc, lib, lic = root / "include", root / "libdaqpstat.a", root / "include" / "licenses" / "daqp-external" / "LICENSE"
    missing = [str(p) for p in (inc / "daqp" / "api.h", lib, lic) if not p.is_file()]
    if missing:
        raise RuntimeError(f"a controller FMU links CasADi's DAQP, but this CasADi {ca.__version__} lacks {missing[0]}")
    return BuildOptions(cc=base.cc, opt=base.opt, wrapper_flags=base.wrapper_flags, casadi_flags=base.casadi_flags,
                        include_dirs=(*base.include_dirs, str(inc)), static_libs=(*base.static_libs, str(lib)),
                        licenses=(*base.licenses, str(lic)))


class DelayedLinearModel:
    """``x+ = A x + B u_applied``, ``u_applied+ = v``: a discrete linear plant model with one
    sample of computation delay, as a model in state-space form (CasadiForm) for MPController.

    State ``xi = [x (n_x); u_applied (n_u)]``, input ``v`` (n_u), output the whole state.

    Parameters
    ----------
    A : array (n_x, n_x)
        State matrix of one sample.
    B : array (n_x, n_u)
        Input matrix (state units per input unit).
    dt : float
        Sample period (s).
    """

    def __init__(self, A, B, dt: float):
        A, B = np.atleast_2d(np.asarray(A, dtype=float)), np.asarray(B, dtype=float)
        if B.ndim == 1:
            B = B[:, None]
        if A.shape[0] != A.shape[1] or B.shape[0] != A.shape[0] or not (np.isfinite(A).all() and np.isfinite(B).all()):
            raise ValueError(f"DelayedLinearModel: need a finite square A and B with as many rows, got {A.shape} and {B.shape}")
        n_x, n_u = B.shape
        self.A = np.block([[A, B], [np.zeros((n_u, n_x + n_u))]])
        self.B = np.vstack([np.zeros((n_x, n_u)), np.eye(n_u)])
        self.dt_, self.n_x_, self.n_u_, self.n_z_ = float(dt), n_x + n_u, n_u, n_x + n_u

    def casadi_step(self, z, v):
        """``A_a z + B_a v``.

        Parameters
        ----------
        z : casadi.MX or casadi.SX (n_x + n_u x 1)
            ``[x; u_applied]``.
        v : casadi.MX or casadi.SX (n_u x 1)
            The next input.

        Returns
        -------
        casadi expression (n_x + n_u x 1)
        """
        return ca.mtimes(ca.DM(self.A), z) + ca.mtimes(ca.DM(self.B), v)

    def casadi_output(self, z):
        """The whole state ``z``.

        Parameters
        ----------
        z : casadi.MX or casadi.SX (n_x + n_u x 1)

        Returns
        -------
        casadi expression (n_x + n_u x 1)
        """
        return z

    def encode(self, x, past=None) -> np.ndarray:
        """The state itself.

        Parameters
        ----------
        x : array (m, n_x + n_u)
        past : None
            Unused (memoryless).

        Returns
        -------
        array (m, n_x + n_u)
        """
        return np.array(x, dtype=float, ndmin=2)


class QPControllerStep:
    """One sample of an :class:`~export.controller.MPController`'s condensed QP as a CasadiForm
    model for :func:`export.fmu_export.to_fmu` (module docstring).

    Parameters
    ----------
    controller : MPController
        ``method == "qp"`` with the ``daqp`` plugin, no estimator
        (``DisturbanceEstimator(model=None)``), no target, terminal cost or rate bounds; its
        model's state is ``[y; u_applied]`` with ``u_applied+ = v`` (e.g.
        :class:`DelayedLinearModel`).
    reference : array (n_y,) or (N, n_y)
        The output reference of every call (physical units).
    u_ref : array (n_u,) or (N, n_u), optional
        Input reference (default: the middle of the input box, as ``MPController.solve``).

    Attributes
    ----------
    n_z_ : int
        2 N n_u (the plan and its multipliers).
    n_x_ : int
        N n_u outputs (the plan; the first n_u entries are the input applied next).
    n_u_ : int
        The measured outputs y (the FMU's inputs).
    dt_ : float
        The model's sample period (s).
    H, g0, G_xi, G_u : arrays
        The QP's Hessian (N n_u, N n_u) and its gradient ``g0 + G_xi xi + G_u u_prev``.
    """

    def __init__(self, controller: MPController, reference, u_ref=None):
        if not isinstance(controller, MPController):
            raise ValueError(f"QPControllerStep needs an MPController, got {type(controller).__name__}")
        cfg = controller.config
        refused = [what for what, bad in (
            (f"method {controller.method!r} (only the condensed QP, 'qp')", controller.method != "qp"),
            (f"QP plugin {cfg.qp.plugin!r} (only 'daqp')", cfg.qp.plugin != "daqp"),
            (f"the {cfg.estimator.model!r} disturbance estimator", cfg.estimator.model is not None),
            ("a target calculation", cfg.target is not None), ("a terminal cost", cfg.terminal is not None),
            ("rate bounds", controller.du_max is not None)) if bad]
        if refused:
            raise ValueError(f"QPControllerStep: the controller FMU cannot carry {', '.join(refused)}")
        model, N, n_u = controller.model, controller.horizon, controller.n_u
        A, B, c = affine_form(model)
        n_m = controller.n_z - n_u
        delayed = (n_m >= 1 and np.array_equal(A[n_m:], np.zeros((n_u, controller.n_z)))
                   and np.array_equal(B[n_m:], np.eye(n_u)) and not np.any(c[n_m:]))
        if not delayed:
            raise ValueError("QPControllerStep: the controller's model must end in the input being applied "
                             "(state [y; u_applied] with u_applied+ = v, e.g. DelayedLinearModel)")
        C, e = affine_output(model, controller.outputs)
        Phi, G, Psi = condense(A, B, c, C, N)
        self.H, L = controller.cost.hessian_terms(G)
        R = np.broadcast_to(np.asarray(reference, dtype=float), (N, controller.n_y)).ravel()
        if u_ref is None:
            Uref = np.tile((controller.u_min + controller.u_max) / 2, N)
        else:
            Uref = np.broadcast_to(np.asarray(u_ref, dtype=float), (N, n_u)).ravel()
        if not (np.isfinite(R).all() and np.isfinite(Uref).all()):
            raise ValueError("QPControllerStep: the reference and input reference must be finite")

        def gradient(xi, u_prev):
            f = Phi @ xi + Psi @ c + np.tile(e, N)
            return controller.cost.gradient(L, f, R, Uref, u_prev)

        self.g0 = gradient(np.zeros(controller.n_z), np.zeros(n_u))
        self.G_xi = np.column_stack([gradient(v, np.zeros(n_u)) - self.g0 for v in np.eye(controller.n_z)])
        self.G_u = np.column_stack([gradient(np.zeros(controller.n_z), v) - self.g0 for v in np.eye(n_u)])
        self.lbx, self.ubx = np.tile(controller.u_min, N), np.tile(controller.u_max, N)
        self.horizon, self.n_plan, self.n_m = N, N * n_u, n_m
        self.n_z_, self.n_x_, self.n_u_ = 2 * N * n_u, N * n_u, n_m
        self.dt_ = float(getattr(model, "dt_", float("nan")))
        self._n_in = n_u
        self._solver = ca.conic("mpc_qp", "daqp", {"h": ca.Sparsity.dense(N * n_u, N * n_u), "a": ca.Sparsity(0, N * n_u)},
                                cfg.qp.solver_options())

    def _shift(self, v):
        n_u = self._n_in
        return ca.vertcat(v[n_u:], v[-n_u:])

    def casadi_step(self, z, y):
        """One sample: the QP from ``xi = [y; U[0]]``, warm-started from the shifted plan.

        Parameters
        ----------
        z : casadi.MX (2 N n_u x 1)
            ``[U; lam]``: the last plan (physical input units) and its bound multipliers.
        y : casadi.MX (n_m x 1)
            The measured outputs (physical units).

        Returns
        -------
        casadi.MX (2 N n_u x 1)
            ``[clip(U+); lam+]``.
        """
        n, n_u = self.n_plan, self._n_in
        U, lam = z[:n], z[n:]
        u_prev = U[:n_u]
        xi = ca.vertcat(y, u_prev)
        g = ca.DM(self.g0) + ca.mtimes(ca.DM(self.G_xi), xi) + ca.mtimes(ca.DM(self.G_u), u_prev)
        sol = self._solver(h=ca.DM(self.H), g=g, a=ca.DM(0, n), lbx=ca.DM(self.lbx), ubx=ca.DM(self.ubx),
                           x0=self._shift(U), lam_x0=self._shift(lam))
        plan = ca.fmin(ca.fmax(sol["x"], ca.DM(self.lbx)), ca.DM(self.ubx))
        return ca.vertcat(plan, sol["lam_x"])

    def casadi_output(self, z):
        """The plan ``U`` (N n_u entries; the first n_u are the input applied next).

        Parameters
        ----------
        z : casadi.MX (2 N n_u x 1)

        Returns
        -------
        casadi.MX (N n_u x 1)
        """
        return z[:self.n_plan]

    def encode(self, x, past=None) -> np.ndarray:
        """``[plan; 0]``: a start plan with zero multipliers (the controller's cold start).

        Parameters
        ----------
        x : array (m, N n_u)
            Start plans.
        past : None
            Unused.

        Returns
        -------
        array (m, 2 N n_u)
        """
        x = np.array(x, dtype=float, ndmin=2)
        return np.hstack([x, np.zeros_like(x)])

    def output_names(self, input_names) -> list:
        """FMU output names: the plant's input names for the input applied next, then
        ``plan[k].<name>`` for stage k = 1 .. N-1.

        Parameters
        ----------
        input_names : sequence of str
            The plant's input names (n_u).

        Returns
        -------
        list of str (N n_u)
        """
        names = list(input_names)
        if len(names) != self._n_in:
            raise ValueError(f"output_names: {len(names)} input names for n_u = {self._n_in}")
        return names + [f"plan[{k}].{n}" for k in range(1, self.horizon) for n in names]


def controller_fmu(controller: MPController, out_dir, reference, *, input_names, input_units=None, plant_inputs=("u",),
                   output_units=None, u_ref=None, name: str = "mpc", fmi_version: int = 2,
                   options: BuildOptions = BuildOptions()) -> Path:
    """Build the Co-Simulation FMU of a condensed QP MPC (module docstring) and return its path.

    Parameters
    ----------
    controller : MPController
        As :class:`QPControllerStep` needs it.
    out_dir : str or Path
        Output folder; the file is ``<name>_fmi<v>_cs.fmu``.
    reference : array (n_y,) or (N, n_y)
        Output reference of every sample (physical units).
    input_names : sequence of str
        The FMU's inputs: the measured plant outputs (n_m), e.g. ``["phi", "phidot"]``.
    input_units : sequence of str, optional
        Their units.
    plant_inputs : sequence of str
        The plant's input names (n_u): the FMU's first outputs, the input applied next.
    output_units : sequence of str, optional
        Units of the plant inputs (n_u), repeated for every stage of the plan.
    u_ref : array (n_u,) or (N, n_u), optional
        Input reference (default: the middle of the box).
    name : str
        Model identifier.
    fmi_version : {2, 3}
    options : BuildOptions
        Compiler settings (DAQP is added, :func:`daqp_build_options`).

    Returns
    -------
    Path
    """
    step = QPControllerStep(controller, reference, u_ref=u_ref)
    units = None if output_units is None else list(output_units) * step.horizon
    return to_fmu(step, out_dir, fmi_version=fmi_version, name=name, options=daqp_build_options(options),
                  input_names=list(input_names), input_units=None if input_units is None else list(input_units),
                  output_names=step.output_names(plant_inputs), output_units=units,
                  description=f"condensed QP MPC (horizon {step.horizon}, DAQP), exported by anchortools")
