"""What an FMU of a plant contains: :class:`FMUSpec`, assembled from the plant's own description.

:func:`fmu_spec` takes a plant's :class:`~fmu_models.fmu_interface.FMUInterface` (its variables
and its init/out/rhs Functions, declared by the plant module) and adds the plant's name, sample
period and step Function. The four Functions have the fixed signatures the C core
(``c/fmu_core.h``) calls:

``init(x_start[n_x], u[n_u], p[n_p]) -> (S0[n_s], x0[n_x], residual)``
    The simulator state at the start time (ODE plants: ``S0 = x0 = x_start``; the continuum
    arm: its rest state under the start input, :mod:`fmu_models.rod.rest_state`).
``step(S[n_s], u, p) -> (S1, x1[n_x], residual)``
    The plant's own ``step_function()`` (one sample period ``dt``), unchanged, unless its
    FMU interface names another (the continuum arm: ``rod_step_robust``, the step with the
    rescue of ``ContinuumArm.step`` built in).
``out(x, p) -> y[n_y]``
    Extra outputs computed from the state (tip positions).
``rhs(x, u, p) -> xdot``
    The ODE right-hand side (Model Exchange only; None for the arm).

Value references are defined here only, by :meth:`FMUSpec.value_reference_blocks`:
0 time | x | u | p | y | der(x) (Model Exchange), the order in which the C core lays out its
variables from the sizes ``N_X, N_U, N_P, N_Y`` of ``plant_config.h``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ..base import Plant
from ..fmu_interface import Variable

__all__ = ["Variable", "FMUSpec", "fmu_spec"]


@dataclass(frozen=True)
class FMUSpec:
    """Everything :mod:`fmu_models.packaging.build` needs to package one plant.

    Parameters
    ----------
    plant_name, model_identifier, description : str
        Catalogue name of the plant, FMI model identifier (names the binary and the C
        symbols' prefix; :func:`fmu_spec` uses the plant name) and the model description's
        ``description`` text.
    dt : float
        Sample period (s) when it is not a parameter; ``dt_param`` is the index of the
        parameter holding it, or -1.
    dt_param : int
        Index into ``params`` of the parameter holding the sample period (s), or -1.
    tol : float
        Acceptance bound on the step and init residuals.
    states, inputs, params, outputs : tuple of Variable
        x (n_x, the plant's output state), u (n_u), p (n_p, the plant's parameter vector in
        order), y (n_y, extra outputs).
    x_start_settable : bool
        The start values of x are FMU start values (ODE plants) rather than calculated.
    n_sim : int
        Length of the simulator state S.
    init, step, out, rhs : casadi.Function (rhs None without Model Exchange)
        The Functions the C core calls, signatures as in the module docstring:
        ``init(x_start[n_x], u[n_u], p[n_p]) -> (S0[n_sim], x0[n_x], residual)``,
        ``step(S[n_sim], u, p) -> (S1, x1[n_x], residual)`` (one sample period),
        ``out(x, p) -> y[n_y]`` and ``rhs(x, u, p) -> xdot[n_x]``.
    reference_stop_time : float
        Stop time (s) of the reference result packed into each FMU.
    """

    plant_name: str
    model_identifier: str
    description: str
    dt: float
    dt_param: int
    tol: float
    states: tuple
    inputs: tuple
    params: tuple
    outputs: tuple
    x_start_settable: bool
    n_sim: int
    init: ca.Function
    step: ca.Function
    out: ca.Function
    rhs: ca.Function | None
    reference_stop_time: float

    @property
    def supports_me(self) -> bool:
        return self.rhs is not None

    @property
    def n_x(self) -> int:
        return len(self.states)

    @property
    def n_u(self) -> int:
        return len(self.inputs)

    @property
    def n_p(self) -> int:
        return len(self.params)

    @property
    def n_y(self) -> int:
        return len(self.outputs)

    def value_reference_blocks(self, kind: str = "cs") -> dict[str, range]:
        """Value references of each block: ``time`` (0), ``x``, ``u``, ``p``, ``y`` and, for Model
        Exchange (``kind="me"``), ``der`` (the derivatives of x), consecutive in that order.

        Parameters
        ----------
        kind : {"cs", "me"}
            Co-Simulation (default) or Model Exchange; only ``"me"`` adds the ``der`` block.

        Returns
        -------
        dict of str -> range
            Block name -> its value references, e.g. ``x = range(1, 1 + n_x)``; empty ranges
            for empty blocks.
        """
        sizes = {"time": 1, "x": self.n_x, "u": self.n_u, "p": self.n_p, "y": self.n_y}
        if kind == "me":
            sizes["der"] = self.n_x
        out, start = {}, 0
        for block, n in sizes.items():
            out[block] = range(start, start + n)
            start += n
        return out

    def value_references(self, kind: str = "cs") -> dict[str, int]:
        """Variable name -> value reference (``der(<x name>)`` for the Model Exchange derivatives).

        Parameters
        ----------
        kind : {"cs", "me"}
            Co-Simulation (default) or Model Exchange (adds the ``der(...)`` names).

        Returns
        -------
        dict of str -> int
            Every FMU variable's name (``"time"`` first) -> its value reference, from
            :meth:`value_reference_blocks`.
        """
        blocks = self.value_reference_blocks(kind)
        names = {"time": ["time"], "x": [v.name for v in self.states], "u": [v.name for v in self.inputs],
                 "p": [v.name for v in self.params], "y": [v.name for v in self.outputs],
                 "der": [f"der({v.name})" for v in self.states]}
        return {n: vr for block, vrs in blocks.items() for n, vr in zip(names[block], vrs)}


def fmu_spec(plant: Plant) -> FMUSpec:
    """The :class:`FMUSpec` of a plant instance (its current parameters become the start values
    of the parameter variables); the plant must implement ``fmu_interface()``.

    Parameters
    ----------
    plant : Plant
        The plant instance; gives its ``name`` (plant and model identifier), ``dt`` (s),
        ``step_function()`` and ``fmu_interface()``.

    Returns
    -------
    FMUSpec

    Raises
    ------
    ValueError
        If the plant's ``fmu_interface()`` raises ``NotImplementedError``.
    """
    try:
        face = plant.fmu_interface()
    except NotImplementedError as exc:
        raise ValueError(f"no FMU description for plant {getattr(plant, 'name', plant)!r}: {exc}") from None
    return FMUSpec(
        plant_name=plant.name,
        model_identifier=plant.name,
        description=face.description,
        dt=float(plant.dt),
        dt_param=face.dt_param,
        tol=face.tol,
        states=face.states,
        inputs=face.inputs,
        params=face.params,
        outputs=face.outputs,
        x_start_settable=face.x_start_settable,
        n_sim=face.n_sim,
        init=face.init,
        step=face.step if face.step is not None else plant.step_function(),
        out=face.out,
        rhs=face.rhs,
        reference_stop_time=face.reference_stop_time,
    )
