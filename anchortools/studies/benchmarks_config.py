"""Configuration of the Sec. IV-B benchmarks: the paper's numbers, the method keys, the
protocol dataclasses and the ``quick`` / ``paper`` presets (see :mod:`anchortools.studies.benchmarks`).

Units: times in s, forces in N, angles in rad; Monte Carlo boxes in the plant's raw units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "PAPER_TABLE2",
    "PAPER_VDP_MAX_KC_RATE",
    "METHODS",
    "HYBRIDS",
    "BASELINES",
    "HybridGrid",
    "PendulumProtocol",
    "VanDerPolProtocol",
    "BenchmarkConfig",
    "PRESETS",
]


#: The paper's Table II (pendulum-cart, |F| <= 1, n = 10 per horizon).
PAPER_TABLE2 = {
    "4s": {
        "hybrid": {"completion_rate": 1.0, "catastrophic_rate": 0.0, "median_rmse": 3.835, "win_rate": 0.6,
                   "stable_rmse": 5.095},
        "kc": {"completion_rate": 0.7, "catastrophic_rate": 0.3, "median_rmse": 4.144, "win_rate": 0.4,
               "stable_rmse": 3.398},
        "stable_n": 7,
    },
    "30s": {
        "hybrid": {"completion_rate": 1.0, "catastrophic_rate": 0.0, "median_rmse": 46.171, "win_rate": 0.5,
                   "stable_rmse": 62.793},
        "kc": {"completion_rate": 0.6, "catastrophic_rate": 0.4, "median_rmse": 70.455, "win_rate": 0.5,
               "stable_rmse": 59.756},
        "stable_n": 6,
    },
}


#: Fig. 6 (k): K_c's catastrophic-rollout rate reaches 4.44 % at some m; HYBRID stays at 0 %.
PAPER_VDP_MAX_KC_RATE = 0.0444


#: Method keys, in report order, with their display names.
METHODS = {
    "hybrid": "HYBRID (physics_hybrid)",
    "hybrid_unclipped": "HYBRID without saturation (ablation)",
    "kc_paper_described": "K_c paper_described",
    "kc_faithful": "K_c faithful",
    "kp": "K_p alone",
    "kd": "K_d alone",
    "physics_prior": "template model alone",
}


#: HYBRID variants (each is paired with every baseline) and the baselines.
HYBRIDS = ("hybrid", "hybrid_unclipped")


BASELINES = tuple(k for k in METHODS if k not in HYBRIDS)


@dataclass(frozen=True)
class HybridGrid:
    """Grid of HYBRID's hyper-parameters, searched by one-step validation RMSE.

    Parameters
    ----------
    lambda_r : tuple of float
        Ridge weights of the residual.
    lift_z : tuple of str
        Feature lifts of the residual regressor ``[x_bar; u]`` (normalised coordinates).
    fixed : tuple of (str, object) pairs
        :func:`~anchortools.make_predictor` parameters held fixed (default: the residual clipped
        at 2, normalised states and inputs at 8); the ablation ``hybrid_unclipped`` drops them.
    """

    lambda_r: tuple = (1e-4, 1e-2, 1.0, 100.0)
    lift_z: tuple = ("identity", "quadratic", "hermite")
    #: Held fixed: the saturation of the core study (normalised residual output at +-2, states
    #: and inputs at +-8). The ablation variant ``hybrid_unclipped`` drops it.
    fixed: tuple = (("residual__clip", 2.0), ("clip_x", 8.0), ("clip_u", 8.0))

    def as_grid(self) -> dict:
        """The grid in :func:`~anchortools.make_predictor`'s parameter names."""
        return {"residual__alpha": list(self.lambda_r), "residual__lift": list(self.lift_z)}


@dataclass(frozen=True)
class PendulumProtocol:
    """Pendulum-cart protocol (state [phi (rad), phidot (rad/s)], force u (N)).

    Parameters
    ----------
    dt : float
        Sample period (s).
    n_substeps : int
        RK4 sub-steps per sample of the true and template simulators.
    force_bounds : tuple of float
        |F| bounds (N) of the forcing cases; each case trains and tests under its own bound.
    horizons_s : tuple of float
        Test horizons (s).
    n_train, train_duration_s : int, float
        Training trajectories and their length (s).
    n_validation : int
        Training trajectories held out (from the end) for one-step validation.
    n_test : int
        Fresh test trajectories per horizon.
    waypoint_spacing_s : float
        Spacing (s) of the piecewise-linear force waypoints, drawn U[-F, F].
    phi0_box : tuple of float
        phi0 ~ U[phi0_box] (rad); phidot0 = 0.
    noise_std : float
        Measurement noise added to training states after x0.
    hermite_degree, kp_state_box, kp_input_box, kp_samples
        Direct-encoding K_p: Hermite degree, Monte Carlo box and sample count.
    kc_ridges : tuple of float
        Ridge values searched (with gamma) by K_c paper_described.
    """

    dt: float = 0.02
    n_substeps: int = 10
    force_bounds: tuple = (1.0, 10.0)
    horizons_s: tuple = (4.0, 30.0)
    n_train: int = 10
    train_duration_s: float = 30.0
    n_validation: int = 1
    n_test: int = 10
    waypoint_spacing_s: float = 2.0
    phi0_box: tuple = (-np.pi / 2, 0.0)
    noise_std: float = 0.025
    hermite_degree: int = 6
    kp_state_box: tuple = (-10.0, 10.0)
    kp_input_box: tuple = (-10.0, 10.0)
    kp_samples: int = 1_000_000
    kc_ridges: tuple = (1e-8, 1e-6, 1e-4, 1e-2)


@dataclass(frozen=True)
class VanDerPolProtocol:
    """Van der Pol protocol (state [x1, x2], constant dummy input u = 1 that the plant ignores).

    Parameters
    ----------
    dt : float
        Sample period (s).
    n_substeps : int
        RK4 sub-steps per sample of the true and template simulators.
    n_systems : int
        Systems, one mu ~ U[mu_range] each.
    mu_range : tuple of float
        (low, high) of the uniform distribution of the true mu.
    mu_guess : float
        The template's mu (the paper's rounded 0.72).
    n_train_traj, train_duration_s, train_box
        Training trajectories per system, their length (s) and the x0 box.
    noise_std : float
        Measurement noise added to training states after x0.
    validation_fraction : float
        Share of the shuffled pooled pairs held out for validation.
    m_values : tuple of int
        Fit-pair counts swept (nested subsets of the shuffled fit pool).
    n_test : int
        Test trajectories per system and test set.
    id_duration_s, id_box, ood_duration_s, ood_box
        In-distribution and out-of-distribution tests: length (s) and x0 box.
    dummy_input : float
        The constant input u fed to every model (the plant ignores it).
    hermite_degree, kp_state_box, kp_input_box, kp_samples
        Direct-encoding K_p settings ([17]'s VdP values by default).
    kc_ridges : tuple of float
        Ridge values searched (with gamma) by K_c paper_described.
    """

    dt: float = 0.02
    n_substeps: int = 10
    n_systems: int = 9
    mu_range: tuple = (0.0, 1.0)
    mu_guess: float = 0.72
    n_train_traj: int = 9
    train_duration_s: float = 9.0
    train_box: tuple = (-2.0, 2.0)
    noise_std: float = 0.025
    validation_fraction: float = 0.1
    m_values: tuple = (300, 400, 500, 600, 700, 800, 900, 1000, 1100)
    n_test: int = 10
    id_duration_s: float = 6.0
    id_box: tuple = (-2.0, 2.0)
    ood_duration_s: float = 12.0
    ood_box: tuple = (-3.0, 3.0)
    dummy_input: float = 1.0
    hermite_degree: int = 3
    kp_state_box: tuple = (-2.5, 2.5)
    kp_input_box: tuple = (0.0, 1.0)
    kp_samples: int = 10_000
    kc_ridges: tuple = (1e-8, 1e-6, 1e-4, 1e-2)


@dataclass(frozen=True)
class BenchmarkConfig:
    """Everything a run depends on besides the seed.

    Parameters
    ----------
    pendulum : PendulumProtocol
        Pendulum-cart protocol.
    van_der_pol : VanDerPolProtocol
        Van der Pol protocol.
    hybrid_grid : HybridGrid
        HYBRID's hyper-parameter grid.
    catastrophic_threshold : float
        A trial is catastrophic when its shared-prefix RMSE exceeds this or it did not complete.
    divergence_bound : float
        A rollout has failed from the first step whose state norm reaches this (or is non-finite).
    reductions : tuple of str
        Human-readable list of the departures from the full protocol (quick preset).
    """

    pendulum: PendulumProtocol = field(default_factory=PendulumProtocol)
    van_der_pol: VanDerPolProtocol = field(default_factory=VanDerPolProtocol)
    hybrid_grid: HybridGrid = field(default_factory=HybridGrid)
    catastrophic_threshold: float = 100.0
    divergence_bound: float = 1e6
    reductions: tuple = ()


PRESETS = {
    "paper": BenchmarkConfig(),
    "quick": BenchmarkConfig(
        pendulum=PendulumProtocol(kp_samples=100_000),
        van_der_pol=VanDerPolProtocol(n_systems=3, m_values=(300, 700, 1100), n_test=5),
        reductions=(
            "pendulum-cart K_p from 1e5 Monte Carlo samples instead of 1e6",
            "Van der Pol: 3 systems instead of 9, m in {300, 700, 1100} instead of 300..1100 step 100, "
            "5 test trajectories per system and test set instead of 10",
        ),
    ),
}
