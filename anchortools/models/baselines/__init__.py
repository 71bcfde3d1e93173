"""Baseline predictors for the benchmarks: Bruder et al.'s residual Koopman family and DMDc.

Every model is an :class:`anchortools.core.estimator.Predictor`: hyper-parameters in ``__init__``
(checked in ``fit`` against ``_parameter_constraints``), ``fit(trajectories, equilibria=None)
-> self`` (equilibria are ignored by every baseline), ``step(x, u)``, ``rollout(x0, u)`` (NaN from
the first non-finite step of a trajectory on) and ``score(trajectories)``, all in physical units.

Example (Van der Pol as in Bruder, Bombara & Wood, IJRR 2025: template mu = 0.724, constant
dummy input u = 1 that the template ignores)::

    from fmu_models import VanDerPol, VanDerPolParams
    from anchortools.models.features import HermiteLift
    from anchortools.models.baselines import DirectEncodingKoopman, ResidualKoopman

    template = VanDerPol(VanDerPolParams(mu=0.7243503618806217, input_gain=0.0))
    prior = DirectEncodingKoopman(template.rhs_function(), template.param_vector(),
                                  lift=HermiteLift(3), state_box=(-2.5, 2.5), input_box=(0, 1),
                                  n_samples=10_000, random_state=0)
    kc = ResidualKoopman(prior, mode="faithful").fit(train)        # train: Trajectories, u = 1
    kc.gamma_, kc.prior_spectral_radius_, kc.summary()               # logged quantities
    x_hat = kc.rollout(x0, u)            # K_c;  kc.prior_.rollout(...) K_p;  kc.data_model_ K_d

``mode="paper_described"`` takes ``ridge`` (a value or a list searched with gamma) and
``gamma_grid``; ``fit(train, validation=val)`` (keyword only) uses a separate validation set for gamma.
"""

from anchortools.models.baselines.dmdc import DMDc
from anchortools.models.baselines.koopman import DEFAULT_GAMMA_GRID, DirectEncodingKoopman, EDMDKoopman, ResidualKoopman, edmd_operator
from anchortools.models.baselines.lifted import LiftedLinearPredictor, spectral_radius
from anchortools.models.baselines.mlp import MLPDynamics
from anchortools.models.baselines.n4sid import N4SID
from anchortools.models.baselines.sindy import SINDYc

__all__ = [
    "DEFAULT_GAMMA_GRID",
    "DMDc",
    "DirectEncodingKoopman",
    "EDMDKoopman",
    "LiftedLinearPredictor",
    "MLPDynamics",
    "N4SID",
    "ResidualKoopman",
    "SINDYc",
    "edmd_operator",
    "spectral_radius",
]
