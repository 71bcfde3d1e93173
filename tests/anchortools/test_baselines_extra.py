"""Extra baselines of issue 4: N4SID, linear SINDYc and the MLP direct-dynamics model.

* N4SID and SINDYc recover a linear plant x+ = A x + B u exactly (rollout error < 1e-8 on fresh
  inputs and initial states; the data are noise-free, so only round-off remains). SINDYc is
  exact with pysindy's unregularised refit (``unbias=True``) or without ridge; its default keeps
  the ridge solution (stable on the arm) and is checked against a stated, looser tolerance;
* the MLP (direct and increment forms) learns a small smooth (linear, stable) plant to a stated
  tolerance;
* divergence is marked with NaN, not raised; bad hyper-parameters and inputs, unfitted use and a
  missing optional library give clear errors.
"""

from __future__ import annotations

import re
import sys

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from anchortools import Trajectories
from conftest import LinearPlant
from anchortools.models.baselines import MLPDynamics, N4SID, SINDYc

DT = 0.02
PLANT = LinearPlant(np.array([[0.95, 0.1], [-0.2, 0.9]]), np.array([[0.0], [0.5]]))
A, B = PLANT.A, PLANT.B


def linear_data(A, B, n_traj=4, T=101, seed=0, x_offset=0.0):
    return LinearPlant(A, B).trajectories(n_traj, T, seed, dt=DT, x_offset=x_offset)


def random_stable(n_x, n_u, seed, radius=0.95):
    plant = LinearPlant.random(n_x, n_u, seed, radius)
    return plant.A, plant.B


@pytest.fixture(scope="module")
def train():
    return linear_data(A, B, n_traj=5, T=80)


@pytest.fixture(scope="module")
def test_set():
    return linear_data(A, B, n_traj=3, T=201, seed=7)


def rollout_error(model, data):
    pred = model.rollout(data.x[:, 0], data.u[:, :-1])
    assert pred.shape == data.x.shape
    np.testing.assert_array_equal(pred[:, 0], data.x[:, 0])
    return float(np.max(np.abs(pred - data.x)))


# ---------------------------------------------------------------------------- exact recovery
@pytest.mark.parametrize("make", [lambda: N4SID(), lambda: N4SID(block_rows=None), lambda: N4SID(block_rows=5),
                                  lambda: SINDYc(unbias=True), lambda: SINDYc(threshold=0.0, ridge=0.0)],
                         ids=["n4sid", "n4sid-auto", "n4sid-i5", "sindyc-unbiased", "sindyc-lstsq"])
def test_linear_plant_recovered_exactly(make, train, test_set):
    if "SINDY" in type(make()).__name__:
        pytest.importorskip("pysindy")
    model = make().fit(trajectories=train)
    assert rollout_error(model, test_set) < 1e-8
    # one step, single sample and batch
    x, u = test_set.x[0, 3], test_set.u[0, 3]
    np.testing.assert_allclose(model.step(x, u), A @ x + B @ u, atol=1e-10)
    np.testing.assert_allclose(model.step(test_set.x[:, 3], test_set.u[:, 3]),
                               test_set.x[:, 4], atol=1e-10)
    assert model.spectral_radius_ == pytest.approx(np.max(np.abs(np.linalg.eigvals(A))), abs=1e-8)


def test_sindyc_default_is_thresholded_ridge(train, test_set):
    """The default keeps the ridge solution (alpha = 0.05) on the support: biased, so the stated
    tolerance is 1e-2 on a 200-step rollout of states of size ~1.5 (measured 2.2e-3) and 1e-3 on
    one step (1.5e-4); the true zero (B[0] = 0) is still found exactly."""
    pytest.importorskip("pysindy")
    model = SINDYc().fit(trajectories=train)
    assert model.B_[0, 0] == 0.0 and model.n_nonzero_ == 7  # [c, A, B] of a 2-state plant: 8 - 1
    assert 1e-8 < rollout_error(model, test_set) < 1e-2
    assert np.abs(model.step(test_set.x[:, 3], test_set.u[:, 3]) - test_set.x[:, 4]).max() < 1e-3
    coarse = SINDYc(threshold=0.2, unbias=True).fit(trajectories=train)
    kept = coarse.coefficients_[coarse.coefficients_ != 0]
    assert np.all(np.abs(kept) >= 0.2) and coarse.n_nonzero_ < 7


def test_n4sid_larger_plant_offsets_and_several_sets():
    """6 states, 2 inputs, states far from zero (the z-scored model is affine), two trajectory
    sets of different lengths; the latent model is similar to (A, B)."""
    A6, B6 = random_stable(6, 2, seed=3)
    sets = [linear_data(A6, B6, n_traj=4, T=60, seed=1, x_offset=5.0),
            linear_data(A6, B6, n_traj=2, T=90, seed=2, x_offset=-3.0)]
    model = N4SID(block_rows=3).fit(trajectories=sets)
    assert model.order_ == 6 and model.A_.shape == (6, 6)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(model.A_)), np.sort_complex(np.linalg.eigvals(A6)),
                               atol=1e-8)
    assert rollout_error(model, linear_data(A6, B6, n_traj=3, T=150, seed=9)) < 1e-8
    assert model.singular_values_[6] < 1e-8 * model.singular_values_[0]  # order 6 is visible


def test_n4sid_agrees_with_nfoursid_on_one_record():
    """Cross-check against the nfoursid library on a single long record, where it is exact too."""
    pytest.importorskip("nfoursid")
    pd = pytest.importorskip("pandas")
    from nfoursid.nfoursid import NFourSID

    data = linear_data(A, B, n_traj=1, T=400, seed=4)
    frame = pd.DataFrame(np.hstack([data.x[0], data.u[0]]), columns=["y0", "y1", "u0"])
    ref = NFourSID(frame, output_columns=["y0", "y1"], input_columns=["u0"], num_block_rows=10)
    ref.subspace_identification()
    ss, _ = ref.system_identification(rank=2)
    ours = N4SID(block_rows=10).fit(trajectories=data)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(ss.a)), np.sort_complex(np.linalg.eigvals(ours.A_)),
                               atol=1e-10)


def test_n4sid_reduced_order_and_constant_dimension():
    """A plant whose third state is constant: it is held at its value; order may be below n_y."""
    d = linear_data(A, B, n_traj=5, T=80)
    x = np.concatenate([d.x, np.full(d.x.shape[:2] + (1,), 2.5)], axis=2)
    data = Trajectories(x, d.u, DT)
    model = N4SID().fit(trajectories=data)
    assert model.varying_.tolist() == [True, True, False] and model.order_ == 2
    pred = model.rollout(x[:, 0], d.u[:, :-1])
    assert np.max(np.abs(pred - x)) < 1e-8
    small = N4SID(order=1).fit(trajectories=data)
    assert small.A_.shape == (1, 1) and np.isfinite(small.rollout(x[:, 0], d.u[:, :-1])).all()


@pytest.mark.parametrize("cls", [N4SID, SINDYc, MLPDynamics])
def test_rollout_iterates_step(cls):
    """The rollout (N4SID: carrying the latent state) equals iterating the one-step map."""
    if cls is SINDYc:
        pytest.importorskip("pysindy")
    A6, B6 = random_stable(4, 2, seed=5, radius=0.9)
    data = linear_data(A6, B6, n_traj=4, T=60, seed=6, x_offset=1.0)
    kwargs = {"hidden_layer_sizes": (16,), "max_iter": 20, "batch_size": 32} if cls is MLPDynamics else {}
    model = cls(**kwargs).fit(trajectories=data)
    pred = model.rollout(data.x[:, 0], data.u[:, :20])
    x = data.x[:, 0]
    for k in range(20):
        x = model.step(x, data.u[:, k])
        np.testing.assert_allclose(pred[:, k + 1], x, rtol=1e-9, atol=1e-9)


def test_n4sid_automatic_block_rows():
    """Largest i <= 10 with >= 5 Hankel windows per regressor i (2 n_u + n_y)."""
    assert N4SID(block_rows=None).fit(trajectories=linear_data(A, B, n_traj=5, T=80)).block_rows_ == 10
    # 2 x 30 samples, 4 i regressors: i = 2 gives 2 * 27 = 54 windows >= 5 * 8; i = 3 gives 50 < 60
    assert N4SID(block_rows=None).fit(trajectories=linear_data(A, B, n_traj=2, T=30)).block_rows_ == 2
    with pytest.raises(ValueError, match="too little data: even block_rows=1"):
        N4SID(block_rows=None).fit(trajectories=linear_data(A, B, n_traj=1, T=8))


# ---------------------------------------------------------------------------- MLP
@pytest.mark.parametrize("residual", [False, True], ids=["direct", "increment"])
def test_mlp_learns_a_small_smooth_plant(residual):
    """Stable linear 2-state plant, 8 x 200 transitions, a (64, 64) network: 50-step rollouts
    on fresh inputs within 5 % of the state range (RMSE) and one-step errors within 2 %."""
    train = linear_data(A, B, n_traj=8, T=200, seed=11)
    fresh = linear_data(A, B, n_traj=3, T=51, seed=12)
    kwargs = {"hidden_layer_sizes": (64, 64), "max_iter": 300, "random_state": 0, "residual": residual}
    model = MLPDynamics(**kwargs).fit(trajectories=train)
    scale = np.ptp(train.x.reshape(-1, 2), axis=0)
    pred = model.rollout(fresh.x[:, 0], fresh.u[:, :-1])
    rmse = np.sqrt(np.mean((pred - fresh.x) ** 2, axis=(0, 1)))
    assert np.all(rmse < 0.05 * scale), rmse / scale
    one = model.step(fresh.x[:, :-1].reshape(-1, 2), fresh.u[:, :-1].reshape(-1, 1))
    assert np.all(np.sqrt(np.mean((one - fresh.x[:, 1:].reshape(-1, 2)) ** 2, axis=0)) < 0.02 * scale)
    assert model.n_iter_ >= 1 and model.validation_score_ > 0.99
    # plain numpy forward pass of the stored weights, seeded training
    again = MLPDynamics(**kwargs).fit(trajectories=train)
    np.testing.assert_array_equal(again.rollout(fresh.x[:, 0], fresh.u[:, :-1]), pred)


def test_mlp_forms_and_architecture():
    train = linear_data(A, B, n_traj=3, T=60, seed=13)
    model = MLPDynamics(hidden_layer_sizes=(16,), max_iter=5, batch_size=32).fit(trajectories=train)
    assert model.target_scaler_ is None  # direct form by default
    inc = MLPDynamics(hidden_layer_sizes=(16,), residual=True, max_iter=5, batch_size=32).fit(trajectories=train)
    assert inc.target_scaler_ is not None
    assert [w.shape for w in model.network_.coefs_] == [(3, 16), (16, 2)]
    assert MLPDynamics().hidden_layer_sizes == (512, 512)


def test_mlp_with_identity_activation_is_affine_and_fits_a_linear_plant():
    """``activation="identity"`` (the nonlinearity ablation): the one-step map is exactly affine
    in (x, u) (midpoints map to midpoints to round-off), where the ReLU network's is not, and on
    the linear plant, an affine system, it predicts one step within 2 % of the state range."""
    train = linear_data(A, B, n_traj=8, T=200, seed=11)
    fresh = linear_data(A, B, n_traj=3, T=51, seed=12)
    x, u = fresh.x[:, :-1].reshape(-1, 2), fresh.u[:, :-1].reshape(-1, 1)
    half = len(x) // 2
    gaps = {}
    for activation in ("identity", "relu"):
        model = MLPDynamics(hidden_layer_sizes=(32, 32), max_iter=200, activation=activation).fit(trajectories=train)
        mid = model.step((x[:half] + x[half:2 * half]) / 2, (u[:half] + u[half:2 * half]) / 2)
        gaps[activation] = np.abs(mid - (model.step(x[:half], u[:half]) + model.step(x[half:2 * half], u[half:2 * half])) / 2).max()
        if activation == "identity":
            scale = np.ptp(train.x.reshape(-1, 2), axis=0)
            one = model.step(x, u)
            assert np.all(np.sqrt(np.mean((one - fresh.x[:, 1:].reshape(-1, 2)) ** 2, axis=0)) < 0.02 * scale)
    assert gaps["identity"] < 1e-12 * np.abs(x).max() and gaps["relu"] > 1e-6, gaps


# ---------------------------------------------------------------------------- divergence
def test_divergence_is_marked_not_raised():
    pytest.importorskip("pysindy")
    A_unstable = np.array([[1.3, 0.0], [0.1, 1.2]])
    data = linear_data(A_unstable, B, n_traj=3, T=40)
    u = np.zeros((2, 4000, 1))
    x0 = np.array([[1.0, 1.0], [0.0, 0.0]])
    for model in (N4SID(), SINDYc(unbias=True)):
        model.fit(trajectories=data)
        pred = model.rollout(x0, u)
        assert pred.shape == (2, 4001, 2)
        bad = ~np.isfinite(pred[0]).all(axis=1)
        assert bad.any() and bad[bad.argmax():].all()           # NaN from the first failure on
        assert np.isnan(pred[0, -1]).all()
    # A network whose output layer is scaled up blows up within a few steps; only the
    # trajectory that leaves the finite range is marked.
    mlp = MLPDynamics(hidden_layer_sizes=(8,), max_iter=3, batch_size=32).fit(trajectories=data)
    mlp.network_.coefs_[-1] *= 1e150
    pred = mlp.rollout(np.array([[1.0, 1.0], [0.0, 0.0]]), np.zeros((2, 20, 1)))
    bad = ~np.isfinite(pred[0]).all(axis=1)
    assert bad.any() and bad[bad.argmax():].all() and np.isnan(pred[0, -1]).all()


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("model, message", [
    (N4SID(order=0), "'order' parameter of N4SID must be None or an integer in [1, inf)"),
    (N4SID(order=3), "order=3 exceeds the 2 varying state dimensions"),
    (N4SID(block_rows=0), "'block_rows' parameter of N4SID"),
    (N4SID(block_rows=2.5), "'block_rows' parameter of N4SID must be None or an integer"),
    (N4SID(block_rows=40), "block_rows=40 needs trajectories of >= 81 samples"),
    (SINDYc(threshold=-1e-3), "'threshold' parameter of SINDYc must be a number in [0, inf)"),
    (SINDYc(ridge=-1.0), "'ridge' parameter of SINDYc"),
    (SINDYc(threshold=float("nan")), "'threshold' parameter of SINDYc"),
    (SINDYc(max_iter=0), "'max_iter' parameter of SINDYc must be an integer"),
    (SINDYc(unbias=1), "'unbias' parameter of SINDYc must be True or False"),
    (MLPDynamics(alpha=-1.0), "'alpha' parameter of MLPDynamics"),
    (MLPDynamics(validation_fraction=1.5), "'validation_fraction' parameter of MLPDynamics"),
    (MLPDynamics(hidden_layer_sizes=(0,)), "'hidden_layer_sizes' parameter of MLPDynamics"),
    (MLPDynamics(hidden_layer_sizes=()), "'hidden_layer_sizes' parameter of MLPDynamics"),
    (MLPDynamics(residual="yes"), "'residual' parameter of MLPDynamics must be True or False"),
])
def test_bad_hyper_parameters(model, message, train):
    if isinstance(model, SINDYc):
        pytest.importorskip("pysindy")
    with pytest.raises(ValueError, match=re.escape(message)):
        model.fit(trajectories=train)


def test_n4sid_too_little_data():
    short = linear_data(A, B, n_traj=1, T=6)
    with pytest.raises(ValueError, match="needs >= .* Hankel windows"):
        N4SID(block_rows=2).fit(trajectories=short)


@pytest.mark.parametrize("cls", [N4SID, SINDYc, MLPDynamics])
def test_bad_data_and_unfitted_use(cls, train):
    if cls is SINDYc:
        pytest.importorskip("pysindy")
    kwargs = {"hidden_layer_sizes": (4,), "max_iter": 2, "batch_size": 32} if cls is MLPDynamics else {}
    with pytest.raises(NotFittedError):
        cls(**kwargs).step(train.x[0, 0], train.u[0, 0])
    with pytest.raises(NotFittedError):
        cls(**kwargs).rollout(train.x[:, 0], train.u)
    with pytest.raises(ValueError, match="fit needs trajectories"):
        cls(**kwargs).fit(None)
    with pytest.raises(ValueError, match="fit needs trajectories"):
        cls(**kwargs).fit(trajectories=train.x)
    model = cls(**kwargs).fit(trajectories=train)
    x0, u = train.x[:, 0], train.u[:, :10]
    with pytest.raises(ValueError, match=r"rollout: x: expected trailing shape \(2,\)"):
        model.rollout(np.zeros((5, 3)), u)
    with pytest.raises(ValueError, match="rollout: x has 5 rows but u has 4"):
        model.rollout(x0, u[:4])
    with pytest.raises(ValueError, match=r"rollout: u: expected 3 dimensions"):
        model.rollout(x0, u[:, 0])
    with pytest.raises(ValueError, match="contains NaN or infinity"):
        model.rollout(np.where(np.eye(5, 2, dtype=bool), np.nan, x0), u)
    with pytest.raises(ValueError, match="step: u: contains NaN"):
        model.step(x0, np.full((5, 1), np.nan))
    assert model.step(x0[0], u[0, 0]).shape == (2,)


def test_missing_pysindy_is_reported(monkeypatch, train):
    monkeypatch.setitem(sys.modules, "pysindy", None)  # makes "import pysindy" raise ImportError
    hint = r'SINDYc needs the optional library .*pip install "anchortools\[baselines\]"'
    with pytest.raises(ImportError, match=hint):
        SINDYc().fit(trajectories=train)
