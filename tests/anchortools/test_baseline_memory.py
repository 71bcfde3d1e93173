"""The baselines with memory (``history=h``): known answers on an exactly recoverable plant.

The plant is the positions-only spring chain of ``test_memory.py`` (``_spring_chain.py``): with
one past sample the next positions are an exact linear function of the regressor, so DMDc, EDMDc
with a linear lift and SINDYc without threshold or ridge recover the input-output map to
round-off with ``history=1``, and none of them can with ``history=0``. The MLP direct model cannot
be exact, but memory must make its rollouts clearly better on the same data. Every model shares
the state convention ``z_k = [y_k; y_{k-1}; ...; y_{k-h}; u_{k-1}; ...; u_{k-h}]`` of the anchored
family, its exported step, its persistence and the MPC.
"""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone

from _spring_chain import DT, chain, trajectories
from anchortools import Trajectories, load_predictor, save_predictor
from anchortools.core._validation import InvalidParameterError
from anchortools.core.capabilities import CasadiForm, SavesArrays
from anchortools.fmu.export_choice import baseline_checks
from anchortools.fmu.learn import learn_fmu
from anchortools.io.persistence import describe_predictor
from anchortools.models.baselines import DMDc, EDMDKoopman, MLPDynamics, N4SID, SINDYc
from anchortools.models.features import HermiteLift, IdentityLift
from anchortools.studies.continuum import ContinuumConfig, _make_baseline, baseline_overrides
from export import ControllerConfig, DisturbanceEstimator, MPController, output_function, rollout_function, to_casadi

#: The exactly recoverable models (SINDYc without sparsity or ridge: plain least squares).
EXACT = {
    "dmdc": lambda h: DMDc(history=h),
    "edmdc": lambda h: EDMDKoopman(lift=IdentityLift(), history=h),
    "sindyc": lambda h: SINDYc(threshold=0.0, ridge=0.0, history=h),
}


@pytest.fixture(scope="module")
def data():
    return trajectories(seed=0)


def _relative_rollout_error(model, test):
    pred = model.rollout(test.x[:, 0], test.u[:, :-1])
    return float(np.abs(pred - test.x).max() / np.abs(test.x).max())


def _with_constant_dim(t: Trajectories) -> Trajectories:
    """The trajectories with a third output held at 0.3 (left out of the normalised models)."""
    return Trajectories(np.concatenate([t.x, np.full(t.x.shape[:2] + (1,), 0.3)], axis=2), t.u, t.dt)


# ---------------------------------------------------------------------------- known answers
@pytest.mark.parametrize("name", EXACT)
def test_one_past_sample_recovers_the_input_output_map_and_none_cannot(name, data):
    if name == "sindyc":
        pytest.importorskip("pysindy")
    train, test = data
    assert _relative_rollout_error(EXACT[name](1).fit(train), test) < 1e-8
    assert _relative_rollout_error(EXACT[name](0).fit(train), test) > 1e-2


def test_dmdc_companion_matrix_has_the_plant_modes(data):
    """The stability figure is on the companion-form state: the plant's four modes plus a zero
    from the input delay slot; EDMDc with the identity lift has the same operator."""
    train, _ = data
    model = DMDc(history=1).fit(train)
    n_z = model.n_z_
    assert (n_z, model.A_.shape, model.B_.shape, model.koopman_.shape) == (5, (2, 5), (2, 1), (6, 6))
    plant = np.sort(np.abs(np.linalg.eigvals(chain()[0])))
    modes = np.sort(np.abs(np.linalg.eigvals(model.koopman_[:n_z, :n_z])))
    np.testing.assert_allclose(modes[-4:], plant, atol=1e-9)
    assert modes[0] < 1e-9
    assert model.spectral_radius_ == pytest.approx(plant.max(), abs=1e-9)
    np.testing.assert_array_equal(model.koopman_[n_z:], np.hstack([np.zeros((1, n_z)), np.eye(1)]))
    edmd = EDMDKoopman(lift=IdentityLift(), history=1).fit(train)
    np.testing.assert_allclose(edmd.koopman_, model.koopman_, rtol=0, atol=1e-9)


def test_sindyc_companion_spectral_radius(data):
    pytest.importorskip("pysindy")
    train, _ = data
    model = SINDYc(threshold=0.0, ridge=0.0, history=1).fit(train)
    assert model.A_.shape == (2, 5) and model.coefficients_.shape == (2, 1 + 5 + 1)
    assert model.spectral_radius_ == pytest.approx(np.abs(np.linalg.eigvals(chain()[0])).max(), abs=1e-8)


def test_memory_makes_the_mlp_rollout_clearly_better():
    """Same data (24 training trajectories), same seeded network (increment form, 32 x 32):
    with h = 2 the 199-step rollout RMSE is at least 3x lower than with h = 0 (measured 0.085
    vs 0.334 m at random_state 0, ratios 3.9-6.2 over random_state 0-3; the memoryless MLP is no
    better than predicting zero, RMS 0.278 m). One step ahead memory gains far more (about 10x)."""
    train, test = trajectories(seed=0, n_train=24)

    def errors(h):
        model = MLPDynamics(hidden_layer_sizes=(32, 32), residual=True, history=h, random_state=0).fit(train)
        pred = model.rollout(test.x[:, 0], test.u[:, :-1])
        one = model.one_step_predictions(test)
        return np.sqrt(np.mean((pred - test.x) ** 2)), np.sqrt(np.mean((one - test.x[:, 1:]) ** 2))

    (roll0, one0), (roll2, one2) = errors(0), errors(2)
    assert roll2 < roll0 / 3
    assert one2 < one0 / 5
    assert roll0 > 0.9 * np.sqrt(np.mean(test.x ** 2))  # memoryless: about as good as predicting zero


# ---------------------------------------------------------------------------- the state convention
def test_encode_and_a_measured_past(data):
    train, test = data
    model = DMDc(history=2).fit(train)
    past = (test.x[:1, 3:5], test.u[:1, 3:5])
    np.testing.assert_array_equal(model.encode(test.x[:1, 5], past),
                                  np.hstack([test.x[:1, 5], test.x[:1, 4], test.x[:1, 3], test.u[:1, 4], test.u[:1, 3]]))
    x0 = test.x[:2, 0]
    np.testing.assert_array_equal(model.encode(x0), np.hstack([x0, x0, x0, np.zeros((2, 2))]))  # at rest, zero input
    k = 60
    exact = DMDc(history=1).fit(train)
    pred = exact.rollout(test.x[:, k], test.u[:, k:-1], past=(test.x[:, k - 1:k], test.u[:, k - 1:k]))
    assert np.abs(pred - test.x[:, k:]).max() / np.abs(test.x).max() < 1e-8
    assert np.abs(exact.rollout(test.x[:, k], test.u[:, k:-1]) - test.x[:, k:]).max() / np.abs(test.x).max() > 1e-2
    one = exact.one_step_predictions(test)  # from the measured past
    assert np.abs(one - test.x[:, 1:]).max() / np.abs(test.x).max() < 1e-8
    with pytest.raises(ValueError, match=r"past must be x_past \(5, 1, 2\) and u_past \(5, 1, 1\) \(history=1\)"):
        exact.rollout(test.x[:, k], test.u[:, k:-1], past=(test.x[:, k - 2:k], test.u[:, k - 2:k]))
    with pytest.raises(ValueError, match="past= is for models with memory"):
        DMDc().fit(train).rollout(test.x[:, k], test.u[:, k:-1], past=(test.x[:, k - 1:k], test.u[:, k - 1:k]))


def test_history_is_a_checked_parameter(data):
    train, _ = data
    for value in (-1, 1.5, True):
        for cls in (DMDc, EDMDKoopman, MLPDynamics, SINDYc):
            with pytest.raises(InvalidParameterError, match=rf"^The 'history' parameter of {cls.__name__} must be an "
                                                            r"integer in \[0, inf\)"):
                cls(history=value).fit(train)
    model = MLPDynamics(history=2)
    assert model.get_params()["history"] == 2 and clone(model).history == 2
    assert model.set_params(history=3).history == 3
    with pytest.raises(TypeError):
        N4SID(history=1)  # a latent-state model: its state carries the past


# ---------------------------------------------------------------------------- export, persistence, MPC
#: (id, factory, with a constant output dimension).
MODELS = [
    ("dmdc-h2", lambda: DMDc(history=2), False),
    ("dmdc-rank-h1", lambda: DMDc(rank=5, history=1), False),
    ("edmdc-h2", lambda: EDMDKoopman(lift=IdentityLift(), ridge=1e-9, history=2), True),
    ("edmd-hermite2-h1", lambda: EDMDKoopman(lift=HermiteLift(2), ridge=1e-8, history=1), False),
    ("mlp-h2-constant-dim", lambda: MLPDynamics(hidden_layer_sizes=(16,), max_iter=5, batch_size=64, history=2), True),
    ("mlp-residual-h3", lambda: MLPDynamics(hidden_layer_sizes=(16, 8), residual=True, max_iter=5, history=3), False),
    ("sindyc-h2-constant-dim", lambda: SINDYc(history=2), True),
]
_FITTED: dict = {}


@pytest.fixture(params=[m[0] for m in MODELS])
def case(request, data):
    name = request.param
    if name.startswith("sindyc"):
        pytest.importorskip("pysindy")
    if name not in _FITTED:
        factory, constant = {m[0]: m[1:] for m in MODELS}[name]
        train, test = (_with_constant_dim(t) for t in data) if constant else data
        _FITTED[name] = (factory().fit(train), test)
    return _FITTED[name]


def test_casadi_step_is_the_numpy_step(case):
    """F(z, u) from a measured past: its newest state equals one rollout step to 1e-12 of the
    state scale and its past is the exact shift; iterated 40 steps from encode(x0) (and through
    rollout_function) it equals the rollout to 1e-10."""
    model, test = case
    h = model.history
    assert isinstance(model, CasadiForm) and model.n_z_ == model.n_x_ * (h + 1) + model.n_u_ * h
    F, H = to_casadi(model), output_function(model)
    assert (F.name_in(), F.name_out()) == (["z", "u"], ["z_next"])
    k = 10
    past = (test.x[:, k - h:k], test.u[:, k - h:k])
    z = model.encode(test.x[:, k], past)
    nxt = np.stack([np.asarray(F(zj, uj)).ravel() for zj, uj in zip(z, test.u[:, k])])
    ref = model.rollout(test.x[:, k], test.u[:, k:k + 1], past=past)[:, 1]
    scale = np.abs(test.x).max()
    assert np.abs(nxt[:, :model.n_x_] - ref).max() <= 1e-12 * scale
    np.testing.assert_array_equal(nxt[:, model.n_x_:], model.encode(test.x[:, k + 1], (test.x[:, k + 1 - h:k + 1],
                                                                                       test.u[:, k + 1 - h:k + 1]))[:, model.n_x_:])
    x0, U = test.x[:, 0], test.u[:, :40]
    roll = model.rollout(x0, U)
    zk, ys = model.encode(x0), []
    for j in range(U.shape[1]):
        zk = np.stack([np.asarray(F(zi, ui)).ravel() for zi, ui in zip(zk, U[:, j])])
        ys.append(np.stack([np.asarray(H(zi)).ravel() for zi in zk]))
    assert np.isfinite(roll).all()
    assert np.abs(np.stack(ys, axis=1) - roll[:, 1:]).max() <= 1e-10 * max(np.abs(roll).max(), scale)
    R = rollout_function(model, U.shape[1])
    assert np.abs(np.asarray(R(model.encode(x0[:1])[0], U[0].T)).T - roll[0, 1:]).max() <= 1e-10 * np.abs(roll).max()


def test_save_load_round_trip_is_exact(case, tmp_path):
    model, test = case
    if not isinstance(model, SavesArrays):
        pytest.skip(f"{type(model).__name__} has no saved form")
    arrays = model.get_arrays()
    shapes = type(model).array_shapes(describe_predictor(model)["params"], model.n_x_, model.n_u_)
    assert set(arrays) == set(shapes)
    for name, want in shapes.items():
        assert len(arrays[name].shape) == len(want) - 1 and all(w is None or w == d for w, d in zip(want, arrays[name].shape))
    save_predictor(model, tmp_path / "m.npz")
    loaded = load_predictor(tmp_path / "m.npz")
    assert loaded.history == model.history and describe_predictor(loaded) == describe_predictor(model)
    x0, U = test.x[:, 0], test.u[:, :-1]
    np.testing.assert_array_equal(loaded.rollout(x0, U), model.rollout(x0, U))
    past = (test.x[:, 5 - model.history:5], test.u[:, 5 - model.history:5])
    np.testing.assert_array_equal(loaded.rollout(test.x[:, 5], U[:, 5:], past=past), model.rollout(test.x[:, 5], U[:, 5:], past=past))
    np.testing.assert_array_equal(loaded.one_step_predictions(test), model.one_step_predictions(test))
    for name, a in arrays.items():
        np.testing.assert_array_equal(loaded.get_arrays()[name], a, err_msg=name)
    if hasattr(model, "spectral_radius_"):
        assert loaded.spectral_radius_ == model.spectral_radius_


def test_a_saved_operator_must_shift_the_past(data):
    model = DMDc(history=1).fit(data[0])
    arrays = model.get_arrays()
    K = arrays["operator/koopman"].copy()
    K[2, 0] = 0.5  # the delay row of y_{k-1} no longer copies y_k
    with pytest.raises(ValueError, match=r"delay rows 2\.\.5 must shift the past \(history=1\)"):
        DMDc(history=1).set_arrays({**arrays, "operator/koopman": K}, 2, 1)


def test_a_saved_history_is_bounded_before_any_array_is_built():
    """The shapes of a saved model come from its header: a huge history is refused in one line
    (an identity lift of 10^12 columns would otherwise allocate while computing them)."""
    for cls, params in ((DMDc, {}), (EDMDKoopman, {"lift": {"name": "identity"}}), (MLPDynamics, {"hidden_layer_sizes": [4]})):
        with pytest.raises(ValueError, match=r"^history=1000000000000 makes an embedded state of 4000000000002 entries "
                                             r"\(at most 1000000\)$"):
            cls.array_shapes({**params, "history": 10 ** 12}, 2, 2)
        with pytest.raises(ValueError, match="history must be an integer >= 0"):
            cls.array_shapes({**params, "history": -1}, 2, 2)


class _ChainPlant:
    """The chain in closed loop: its measured state is the positions (run_closed_loop's plant)."""

    dt = DT

    def __init__(self):
        self.A, self.B, self.C = chain()

    def reset(self, u0=None):
        self.x = np.zeros(4)
        return self.C @ self.x

    def step(self, u):
        self.x = self.A @ self.x + self.B @ np.atleast_1d(u)
        return self.C @ self.x


def test_mpc_tracks_the_chain_with_an_embedded_dmdc(data):
    """The condensed-QP MPC of DMDc(history=1) (affine, n_z = 5) with the parallel model
    estimator moves the second mass to 0.3 m: at rest, 0.3 m needs the force 0.4 N (static
    gain 3/4 m/N), within the bounds +-2 N."""
    from export.closed_loop import run_closed_loop

    model = DMDc(history=1).fit(data[0])
    config = ControllerConfig(horizon=20, estimator=DisturbanceEstimator("parallel"), target="steady_state")
    controller = MPController(model, outputs=[1], u_min=-2.0, u_max=2.0, config=config)
    assert controller.method == "qp" and controller.n_z == 5
    result = run_closed_loop(_ChainPlant(), controller, np.full((401, 1), 0.3), [1], 400, 20)
    assert result.solved.all()
    assert abs(result.y[-1, 0] - 0.3) < 1e-3 and abs(result.u[-1, 0] - 0.4) < 1e-2


# ---------------------------------------------------------------------------- the continuum study's baselines
def test_history_variants_of_the_study_baselines():
    model = _make_baseline("dmdc_h2", {})
    assert isinstance(model, DMDc) and model.history == 2
    edmdc = _make_baseline("edmdc_h3", {})
    assert isinstance(edmdc, EDMDKoopman) and isinstance(edmdc.lift, IdentityLift) and edmdc.history == 3
    config = ContinuumConfig("t", baselines=("mlp", "mlp_h2"), baseline_params={"mlp": {"max_iter": 7}})
    assert baseline_overrides(config, "mlp_h2") == {"max_iter": 7}  # the family's settings, then its own
    assert baseline_overrides(ContinuumConfig("t", baseline_params={"mlp": {"max_iter": 7}, "mlp_h2": {"max_iter": 9}}),
                              "mlp_h2") == {"max_iter": 9}
    assert _make_baseline("mlp_h2", baseline_overrides(config, "mlp_h2")).max_iter == 7
    # the MLP's nonlinearity ablation takes the MLP's settings, with an identity activation
    affine = _make_baseline("mlpaffine", baseline_overrides(config, "mlpaffine"))
    assert isinstance(affine, MLPDynamics) and affine.activation == "identity" and affine.max_iter == 7
    assert baseline_overrides(ContinuumConfig("t", baseline_params={"mlp": {"max_iter": 7}, "mlpaffine": {"max_iter": 3}}),
                              "mlpaffine") == {"max_iter": 3}
    for bad, why in (("n4sid_h2", "n4sid takes no history"), ("persistence_h1", "persistence takes no history"),
                     ("dmdc_hx", "unknown baseline 'dmdc_hx'"), ("nope", "unknown baseline 'nope'")):
        with pytest.raises(ValueError, match=why):
            _make_baseline(bad, {})


def test_learn_compares_the_export_with_baselines_with_memory(data, tmp_path):
    """``learn``'s fresh-input comparison takes baseline names with memory: DMDc with one past
    sample predicts the chain to round-off where persistence and predicting zero do not; a
    baseline that cannot be fitted on the data is a row with its reason; a bad name is refused
    before anything is simulated."""
    train, test = data
    rows = baseline_checks(("dmdc_h1", "dmdc"), train, test)
    assert set(rows) == {"DMDc (h = 1)", "DMDc"}
    exact, memoryless = rows["DMDc (h = 1)"], rows["DMDc"]
    assert exact["one_step"] < 1e-8 * exact["persistence_one_step"] and exact["rollout"] < 1e-8 * exact["zero"]
    assert memoryless["rollout"] > 0.1 * memoryless["zero"]
    short = Trajectories(train.x[:2, :2], train.u[:2, :2], train.dt)
    assert "needs trajectories of >= 3 samples" in baseline_checks(("n4sid",), short, test)["N4SID"]["refused"]
    with pytest.raises(ValueError, match=r"baseline 'n4sid_h2': n4sid takes no history"):
        learn_fmu(tmp_path / "absent.fmu", tmp_path / "out", baselines=("n4sid_h2",))
    assert not (tmp_path / "out").exists()
