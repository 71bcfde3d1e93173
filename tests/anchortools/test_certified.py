"""The certified anchored predictor of issue 16 (anchortools.studies.continuum_certified):
the verdict against other models, and the protocol on exactly recoverable linear plants."""

from __future__ import annotations

import numpy as np
import pytest

from anchortools import Equilibria, Trajectories
from anchortools.data.dataset_files import Dataset
from anchortools.studies.continuum_certified import CertifiedGrid, beats, run_certified
from anchortools.studies.continuum_certified_report import _nonlinearity_note
from anchortools.analysis.study import StudyConfig
from fmu_models.layout import StateLayout
from test_latent import _data as _chain_data  # the positions-only spring chain

GRID = CertifiedGrid(presets=("hybrid",), multistep=((0, None), (2, 10)), alphas=(1e-6, 10.0), histories=(0,))


def _linear(A, B, seed=0, n=10, T=60):
    rng = np.random.default_rng(seed)
    n_x, n_u = B.shape

    def runs(m):
        u = rng.uniform(-1, 1, size=(m, T, n_u))
        x = np.zeros((m, T, n_x))
        x[:, 0] = rng.normal(size=(m, n_x))
        for k in range(T - 1):
            x[:, k + 1] = x[:, k] @ A.T + u[:, k] @ B.T
        return Trajectories(x, u, dt=0.1)

    u_eq = rng.uniform(-1, 1, size=(200, n_u))
    eq = Equilibria(u_eq, u_eq @ np.linalg.solve(np.eye(n_x) - A, B).T) if np.abs(np.linalg.eigvals(A)).max() < 1 \
        else Equilibria(u_eq, rng.normal(size=(200, n_x)))
    return Dataset(eq, runs(n), runs(4), StateLayout.flat(n_x))


def test_beats_compares_every_figure_and_counts_failures():
    row = {"backbone_rmse_cm": 1.0, "tip_rmse_cm": 2.0, "completion_rate": 1.0}
    others = {"a": {"backbone_rmse_cm": 1.5, "tip_rmse_cm": 2.5}, "b": {"backbone_rmse_cm": 0.9, "tip_rmse_cm": 3.0},
              "diverged": {"backbone_rmse_cm": None, "tip_rmse_cm": float("inf")}}
    assert beats(row, others) == {"all": False, "not_beaten": ["b"], "completion": 1.0}  # b has a lower backbone
    assert beats(row, {k: v for k, v in others.items() if k != "b"})["all"]  # a failed model counts as beaten
    incomplete = {**row, "completion_rate": 0.95}
    assert beats(incomplete, {"a": others["a"]}) == {"all": False, "not_beaten": ["a"], "completion": 0.95}


def test_a_linear_plant_is_recovered_by_a_certified_choice():
    A = np.array([[0.95, 0.2], [0.0, 0.9]])
    ds = _linear(A, np.array([[0.0], [1.0]]))
    res, pred = run_certified(ds, StudyConfig(), GRID, mlp={"anchor__hidden_layer_sizes": (8,), "anchor__max_iter": 50})
    assert len(res["candidates"]) == 4 and all(c["certified"] for c in res["candidates"])
    chosen = res["chosen"]
    assert chosen["params"]["residual__alpha"] == 1e-6  # the exact fit validates best
    assert res["test"]["state_rmse_raw"] < 1e-4  # the plant, recovered
    assert res["certificate"]["lyapunov_holds"] and res["certificate"]["M_c_exact"]
    # its spectral radius is the plant's: the certificate certifies the plant's own contraction
    assert res["certificate"]["spectral_radius"] == pytest.approx(0.95, abs=1e-3)
    assert pred.shape == ds.test.x.shape
    step = "4 one-step training (no multi-step)" if chosen["params"].get("multistep_iterations") else \
        "4 multi-step training (4 x 50)"
    assert set(res["ablation"]) == {"1 equilibrium rows (D2 weight 1)", "2 reduced coordinates (rank 40)",
                                    "3 stability enforced (condition 11)", step, "anchor: neural_hybrid"}


def test_an_unstable_plant_gives_no_certified_choice():
    ds = _linear(np.array([[1.05, 0.0], [0.1, 0.5]]), np.array([[1.0], [0.0]]), T=20)
    res, pred = run_certified(ds, StudyConfig(), CertifiedGrid(presets=("hybrid",), multistep=((0, None),),
                                                                 alphas=(1e-6,)), mlp={})
    assert res["chosen"] is None and pred is None
    assert not res["candidates"][0]["certified"]


def _lag_to_a_quadratic_map(seed=0, n=10, T=60, a=0.7, dt=0.1):
    """x+ = a x + (1 - a) g(u), g(u) = (u + 0.8 u^2, -u^2): a first-order lag (time constant
    -dt / ln a) toward equilibria quadratic in the input; HYBRID with beta = 1 - a and a
    quadratic anchor is exact (its residual zero)."""
    g = lambda u: np.concatenate([u + 0.8 * u ** 2, -(u ** 2)], axis=-1)  # noqa: E731
    rng = np.random.default_rng(seed)

    def runs(m):
        u = rng.uniform(-1, 1, size=(m, T, 1))
        x = np.zeros((m, T, 2))
        for k in range(T - 1):
            x[:, k + 1] = a * x[:, k] + (1 - a) * g(u[:, k])
        return Trajectories(x, u, dt=dt)

    u_eq = rng.uniform(-1, 1, size=(200, 1))
    return Dataset(Equilibria(u_eq, g(u_eq)), runs(n), runs(4), StateLayout.flat(2))


def test_the_anchor_lift_and_the_pull_are_axes_of_the_grid():
    """Beta, the anchoring time constant and the anchor's lift are candidates like the others: on
    a lag toward a quadratic equilibrium map, validation rollouts choose the candidate that is
    exact -- the plant's time constant with the quadratic (Hermite) anchor -- and it is certified
    (the lift is of the input only, so the map stays affine in the state)."""
    hermite = {"name": "hermite", "degree": 2}
    tau = -0.1 / np.log(0.7)
    grid = CertifiedGrid(presets=("hybrid",), multistep=((0, None),), alphas=(1e-8,), histories=(0,),
                         betas=(0.5, 0.9), time_constants=(tau,), anchor_lifts=("identity", hermite))
    pulls = [(c[1].get("beta"), c[1].get("anchor_time_constant"), c[1].get("anchor__lift")) for c in grid.candidates()]
    assert pulls == [(0.5, None, None), (0.5, None, hermite), (0.9, None, None), (0.9, None, hermite),
                     (0.5, tau, None), (0.5, tau, hermite)]
    no_pull = CertifiedGrid(presets=("residual", "physics_hybrid"), multistep=((0, None),), alphas=(1.0,),
                            histories=(0,), betas=(0.5, 0.9), time_constants=(tau,), anchor_lifts=("identity", hermite))
    assert len(no_pull.candidates()) == 2  # without an equilibrium anchor the pull and the lift are no axes
    with pytest.raises(ValueError, match="a dict with an int 'order'"):
        CertifiedGrid(latent=({"block_rows": 4},))
    with pytest.raises(ValueError, match=r"CertifiedGrid.presets: unknown \['hybird'\]"):
        CertifiedGrid(presets=("hybird",))
    res, pred = run_certified(_lag_to_a_quadratic_map(), StudyConfig(), grid, mlp={})
    assert all(c["certified"] for c in res["candidates"])
    chosen = res["chosen"]["params"]
    assert chosen.get("anchor__lift") == hermite and chosen.get("anchor_time_constant") == tau
    assert res["test"]["state_rmse_raw"] < 1e-6  # the plant, recovered
    others = [c["validation_rollout_rmse"] for c in res["candidates"] if c["params"] != chosen]
    assert res["chosen"]["validation_rollout_rmse"] < min(others) / 100


def test_the_certified_stage_takes_latent_state_candidates():
    """The positions-only spring chain of test_latent (an exactly recoverable latent residual):
    beside the memoryless anchored candidates, the latent-state ones are certified on the joint
    state, the exact one (order 4) is chosen, the ablation changes its order and anchor, and the
    gain-of-memory rows give the latent row beside h = 0 (where the memoryless HYBRID's refit on
    all the training data is not certified: no model in that row)."""
    equilibria, train, test = _chain_data()
    ds = Dataset(equilibria, train, test, StateLayout.flat(2))
    grid = CertifiedGrid(presets=("hybrid",), multistep=((0, None),), alphas=(1e-6,), histories=(0,),
                         latent_presets=("latent_hybrid",),
                         latent=({"order": 2, "block_rows": 3}, {"order": 4, "block_rows": 3}))
    res, pred = run_certified(ds, StudyConfig(), grid, mlp={})
    names = [c["preset"] for c in res["candidates"]]
    assert names == ["hybrid", "latent_hybrid", "latent_hybrid"] and all(c["certified"] for c in res["candidates"])
    assert res["chosen"]["preset"] == "latent_hybrid" and res["chosen"]["params"]["order"] == 4
    # the input-output map, recovered up to the anchor's ridge (lambda_P 1e-3; 1e-12 gives round-off, test_latent)
    assert res["test"]["state_rmse_raw"] < 1e-5 * np.abs(test.x).max()
    assert res["certificate"]["lyapunov_holds"] and res["prop1"] is None
    assert set(res["ablation"]) == {"latent order 2", "latent order 8", "anchor: latent_neural_hybrid"}
    assert res["ablation"]["latent order 2"]["certified"]  # too small an order: certified, not exact
    assert res["ablation"]["latent order 2"]["validation_rollout_rmse"] > 100 * res["chosen"]["validation_rollout_rmse"]
    assert res["ablation"]["latent order 8"]["validation_rollout_rmse"] is not None  # fits twice the block rows
    assert list(res["memory"]) == ["0", "latent"] and res["memory"]["0"]["chosen"] is None
    hybrid = res["candidates"][0]["validation_rollout_rmse"]  # memoryless: its refit is not even certified here
    assert res["memory"]["latent"]["validation_rollout_rmse"] < hybrid / 1e4


def test_the_report_says_where_the_mlp_leads_whether_its_nonlinearity_is_why():
    """The certified section's note, on a regime of two seeds where the MLP is not beaten: on the
    first the identity-activation MLP is worse than the certified predictor (its lead is its
    nonlinearity), on the second better (not the nonlinearity alone); a seed the certified
    predictor wins gets no line."""
    def seed(mine, mlp, affine, not_beaten):
        return {"certified": {"test": {"backbone_rmse_cm": mine}, "beats": {"not_beaten": not_beaten}},
                "baselines": {"mlp": {"status": "ok", "backbone_rmse_cm": mlp},
                              "mlpaffine": {"status": "ok", "backbone_rmse_cm": affine}}}

    regime = {"seeds": {"0": seed(3.0, 2.3, 8.0, ["mlp"]), "1": seed(3.0, 2.3, 2.9, ["mlp"]), "2": seed(1.0, 2.0, 5.0, [])}}
    note = _nonlinearity_note(regime)
    assert "seed 0: MLP 2.30 cm backbone against the certified 3.00 cm" in note
    assert "8.00 cm: its lead is its nonlinearity in the state" in note
    assert "2.90 cm: its lead does not come from its nonlinearity alone" in note
    assert "seed 2" not in note
    regime["seeds"]["1"]["baselines"]["mlpaffine"]["backbone_rmse_cm"] = None  # its rollouts failed
    assert "failed cm: its lead is its nonlinearity in the state" in _nonlinearity_note(regime)
    del regime["seeds"]["0"]["baselines"]["mlpaffine"], regime["seeds"]["1"]["baselines"]["mlpaffine"]
    assert _nonlinearity_note(regime) == ""  # no ablation ran: nothing is claimed
