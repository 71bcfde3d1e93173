"""Export of fitted predictors as CasADi Functions, and MPC built on them.

* :func:`to_casadi` -- ``F(z, u) -> z_next`` of any model in state-space form (``F(x, u) ->
  x_next``, equal to ``predictor.step``, for a memoryless one);
* :func:`output_function` -- ``H(z) -> y``, the predicted state of an internal state;
* :func:`rollout_function` -- the N-step ``mapaccum`` unroll of both;
* :func:`affine_form` -- ``(A, B, c)`` of an affine (linear-lift) predictor (:mod:`export.affine`);
* :class:`MPController` -- real-time output-tracking MPC of any model with the ``CasadiForm``
  capability: condensed QP for affine models, SQP real-time iteration otherwise, ipopt as the
  reference (:mod:`export.controller`, the solvers in :mod:`export.backends`, the target
  calculation in :mod:`export.target`);
* :func:`run_closed_loop` -- a controller against a plant (native or FMU), with reachable
  references and the static-inverse baseline (:mod:`export.closed_loop`).
"""

from .affine import affine_form, affine_output, is_affine, why_not_affine
from .casadi_export import output_function, rollout_function, to_casadi
from .closed_loop import (ClosedLoopResult, InputSchedule, StaticInverseFeedforward, WithInputReference, circle_reference,
                          point_reference, run_closed_loop)
from .controller import ControllerConfig, DisturbanceEstimator, MPController, MPCResult, MPCStatus
from .cost import TrackingCost, TrackingWeights
from .qp_mpc import BoxQP, QPSolverConfig, condense
from .target import SteadyStateTarget

__all__ = [
    "BoxQP",
    "ClosedLoopResult",
    "InputSchedule",
    "WithInputReference",
    "StaticInverseFeedforward",
    "circle_reference",
    "point_reference",
    "run_closed_loop",
    "ControllerConfig",
    "DisturbanceEstimator",
    "MPCResult",
    "MPCStatus",
    "MPController",
    "QPSolverConfig",
    "TrackingCost",
    "SteadyStateTarget",
    "TrackingWeights",
    "affine_form",
    "affine_output",
    "condense",
    "is_affine",
    "output_function",
    "rollout_function",
    "to_casadi",
    "why_not_affine",
]
