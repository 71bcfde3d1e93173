"""Export of fitted predictors as CasADi Functions, and MPC built on them.

* :func:`to_casadi` -- ``F(x, u) -> x_next`` equal to ``predictor.step``;
* :func:`rollout_function` -- its N-step ``mapaccum`` unroll;
* :class:`TrackingMPC` -- output-tracking MPC on that model.
"""

from .casadi_export import rollout_function, to_casadi
from .mpc import MPCConfig, TrackingMPC

__all__ = ["MPCConfig", "TrackingMPC", "rollout_function", "to_casadi"]
