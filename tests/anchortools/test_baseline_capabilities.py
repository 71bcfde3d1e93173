"""The linear and MLP baselines have the capabilities of issue 21: saved as arrays
(:class:`~anchortools.core.capabilities.SavesArrays`) and in state-space form
(:class:`~anchortools.core.capabilities.CasadiForm`), exported by :mod:`export.casadi_export`.

Known answers: on a linear plant ``x+ = A x + B u`` (6 states, 2 inputs, spectral radius 0.8;
``tests/conftest.py``) N4SID and DMDc are exact, so their exported step composed with the output
map and ``encode`` is the plant itself (to 1e-9 of the state scale). For every model, iterating
``F`` from ``encode(x0)`` and mapping with ``H`` equals ``rollout`` to 1e-10 of the state scale
(measured: below 1e-15 on the plant, 3e-14 on the arm), and a saved and loaded model rolls out
bit-identically.
"""

from __future__ import annotations

import dataclasses
import zipfile

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from anchortools import Trajectories, load_dataset, save_predictor
from anchortools.core.capabilities import CasadiForm, SavesArrays
from anchortools.io.persistence import FileFormatError, describe_predictor, load_predictor
from anchortools.models.baselines import DMDc, EDMDKoopman, MLPDynamics, N4SID
from anchortools.models.features import HermiteLift, IdentityLift
from export import output_function, rollout_function, to_casadi

#: (id, factory, whether the data get a constant state dimension, as the arm's clamped base).
MODELS = [
    ("n4sid", lambda: N4SID(), False),
    ("n4sid-order4-auto-rows-constant-dim", lambda: N4SID(order=4, block_rows=None), True),
    ("dmdc", lambda: DMDc(), False),
    ("dmdc-rank5", lambda: DMDc(rank=5), False),
    ("edmdc-identity", lambda: EDMDKoopman(lift=IdentityLift(), ridge=1e-9), True),
    ("edmd-hermite2", lambda: EDMDKoopman(lift=HermiteLift(2), ridge=1e-8), False),
    ("edmd-default-lift", lambda: EDMDKoopman(ridge=1e-6), False),
    ("mlp-constant-dim", lambda: MLPDynamics(hidden_layer_sizes=(16,), max_iter=5, batch_size=64), True),
    ("mlp-residual", lambda: MLPDynamics(hidden_layer_sizes=(16, 8), residual=True, max_iter=5, batch_size=64), False),
    ("mlp-identity", lambda: MLPDynamics(hidden_layer_sizes=(16, 8), activation="identity", max_iter=5, batch_size=64),
     False),
]
IDS = [m[0] for m in MODELS]

#: Tolerance of the exported form against the numpy model, relative to the state scale.
RTOL = 1e-10


def _with_constant_dim(t: Trajectories) -> Trajectories:
    """The trajectories with a seventh state held at 0.3 (left out of the normalised models)."""
    x = np.concatenate([t.x, np.full(t.x.shape[:2] + (1,), 0.3)], axis=2)
    return Trajectories(x, t.u, t.dt)


@pytest.fixture(scope="module")
def test_set(linear_plant):
    rng = np.random.default_rng(11)
    u = rng.uniform(-1, 1, size=(3, 31, 2))
    return Trajectories(linear_plant.simulate(rng.normal(size=(3, 6)), u[:, :-1]), u, dt=0.1)


_FITTED: dict = {}


def _fitted(name, linear_data, test_set):
    """(model, its test trajectories), fitted once per session."""
    if name not in _FITTED:
        factory, constant_dim = {m[0]: m[1:] for m in MODELS}[name]
        train = _with_constant_dim(linear_data[1]) if constant_dim else linear_data[1]
        _FITTED[name] = (factory().fit(train), _with_constant_dim(test_set) if constant_dim else test_set)
    return _FITTED[name]


@pytest.fixture(params=IDS)
def case(request, linear_data, test_set):
    return _fitted(request.param, linear_data, test_set)


def _iterate(model, x0, u, kind="MX"):
    """Outputs y_1 .. y_T of F iterated from encode(x0), mapped by H: (n, T, n_x)."""
    F, H = to_casadi(model, kind=kind), output_function(model, kind=kind)
    z, out = model.encode(x0), []
    for k in range(u.shape[1]):
        z = np.stack([np.asarray(F(z[j], u[j, k])).ravel() for j in range(len(z))])
        out.append(np.stack([np.asarray(H(zj)).ravel() for zj in z]))
    return np.stack(out, axis=1)


# ---------------------------------------------------------------------------- capabilities
def test_each_model_has_both_capabilities(case):
    model, _ = case
    assert isinstance(model, CasadiForm) and isinstance(model, SavesArrays)


@pytest.mark.parametrize("kind", ["MX", "SX"])
def test_exported_form_reproduces_the_rollout(case, kind):
    model, data = case
    x0, u = data.x[:, 0], data.u[:, :-1]
    ref = model.rollout(x0, u)
    scale = np.abs(ref).max()
    assert np.isfinite(ref).all()
    assert np.abs(_iterate(model, x0, u, kind) - ref[:, 1:]).max() <= RTOL * scale
    R = rollout_function(model, u.shape[1], kind=kind)
    Y = np.asarray(R(model.encode(x0[:1])[0], u[0].T)).T
    assert np.abs(Y - ref[0, 1:]).max() <= RTOL * scale


def test_memoryless_models_keep_the_state_names(case):
    model, _ = case
    F, H = to_casadi(model), output_function(model)
    if isinstance(model, N4SID):  # a latent state
        assert (F.name_in(), F.name_out(), H.name_in(), H.name_out()) == (["z", "u"], ["z_next"], ["z"], ["y"])
        assert model.n_z_ == model.order_ and F.size1_in(0) == model.order_
    else:
        assert (F.name_in(), F.name_out(), H.name_in(), H.name_out()) == (["x", "u"], ["x_next"], ["x"], ["y"])
        assert model.n_z_ == model.n_x_
        x = np.random.default_rng(0).normal(size=(4, model.n_x_))
        np.testing.assert_array_equal(model.encode(x), x)


def test_exact_models_export_the_plant(linear_plant, linear_data, test_set):
    """Known answer: N4SID (latent form) and DMDc identify the plant exactly."""
    x, u = test_set.x[:, 3], test_set.u[:, 3]
    truth = x @ linear_plant.A.T + u @ linear_plant.B.T
    for model in (N4SID().fit(linear_data[1]), DMDc().fit(linear_data[1])):
        y = _iterate(model, x, u[:, None])[:, 0]
        assert np.abs(y - truth).max() <= 1e-9 * np.abs(truth).max(), type(model).__name__


@pytest.mark.parametrize("name", [i for i in IDS if i.startswith("n4sid")])
def test_n4sid_encode_is_the_rollout_initialisation(name, linear_data, test_set):
    model, data = _fitted(name, linear_data, test_set)
    x0 = data.x[:, 0]
    s0 = model.encode(x0)
    assert s0.shape == (len(x0), model.order_)
    z0 = ((x0 - model.x_scaler_.mean_) / model.x_scaler_.scale_)[:, model.varying_]
    np.testing.assert_array_equal(s0, (z0 - model.e_) @ model.C_pinv_.T)
    np.testing.assert_array_equal(model.encode(x0, past=(np.zeros((3, 2, model.n_x_)), np.zeros((3, 2, 2)))), s0)


def test_to_casadi_needs_the_capability(linear_data):
    with pytest.raises(ValueError, match=r"^to_casadi exports a fitted model in state-space form \(CasadiForm\), got "
                                         r"object$"):
        to_casadi(object())
    with pytest.raises(NotFittedError):
        to_casadi(N4SID())
    with pytest.raises(ValueError, match="kind"):
        output_function(DMDc().fit(linear_data[1]), kind="XX")


# ---------------------------------------------------------------------------- saved arrays
def test_array_shapes_come_from_the_json_parameters(case):
    model, _ = case
    arrays = model.get_arrays()
    shapes = type(model).array_shapes(describe_predictor(model)["params"], model.n_x_, model.n_u_)
    assert set(arrays) == set(shapes)
    free = {}
    for name, want in shapes.items():
        a = np.asarray(arrays[name])
        assert a.dtype.kind == want[-1] and a.dtype.itemsize == 8, name
        assert len(a.shape) == len(want) - 1 and all(w is None or w == d for w, d in zip(want[:-1], a.shape)), name
        free.setdefault(name.split("/")[0], set()).update(d for w, d in zip(want[:-1], a.shape) if w is None)
    assert all(len(dims) <= 1 for dims in free.values()), free  # at most one free size per prefix


def test_save_load_is_bit_identical(case, tmp_path):
    model, data = case
    save_predictor(model, tmp_path / "m.npz")
    loaded = load_predictor(tmp_path / "m.npz")
    assert type(loaded) is type(model) and describe_predictor(loaded) == describe_predictor(model)
    x0, u = data.x[:, 0], data.u[:, :-1]
    np.testing.assert_array_equal(loaded.rollout(x0, u), model.rollout(x0, u))
    np.testing.assert_array_equal(loaded.state_std_, model.state_std_)
    np.testing.assert_array_equal(loaded.encode(x0), model.encode(x0))
    for name, a in model.get_arrays().items():
        np.testing.assert_array_equal(loaded.get_arrays()[name], a, err_msg=name)
    z, u0 = model.encode(x0[:1])[0], u[0, 0]
    np.testing.assert_array_equal(np.asarray(to_casadi(loaded)(z, u0)), np.asarray(to_casadi(model)(z, u0)))


def _rewrite(path, name, change):
    """Copy of the archive with the array ``name`` changed by ``change`` (header untouched)."""
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    arrays[name] = change(arrays[name].copy())
    out = path.with_name("tampered.npz")
    np.savez(out, **arrays)
    return out


def test_a_changed_array_is_refused(linear_data, tmp_path):
    model = N4SID().fit(linear_data[1])
    save_predictor(model, tmp_path / "m.npz")

    def nudge(a):
        a[0, 0] = np.nextafter(a[0, 0], np.inf)
        return a

    with pytest.raises(FileFormatError, match="sha256"):
        load_predictor(_rewrite(tmp_path / "m.npz", "latent/A", nudge))
    with zipfile.ZipFile(tmp_path / "m.npz") as zf:
        assert "latent/C_pinv.npy" in zf.namelist()


def test_set_arrays_checks_the_free_sizes(linear_data):
    model = N4SID().fit(_with_constant_dim(linear_data[1]))
    arrays = model.get_arrays()
    with pytest.raises(ValueError, match="state/varying"):
        N4SID().set_arrays({**arrays, "state/varying": np.ones(7, dtype=np.int64)}, 7, 2)  # 7 varying, C has 6 rows
    mlp = MLPDynamics(hidden_layer_sizes=(4,), max_iter=2).fit(_with_constant_dim(linear_data[1]))
    with pytest.raises(ValueError, match="network"):
        MLPDynamics(hidden_layer_sizes=(4,)).set_arrays({**mlp.get_arrays(), "state/varying": np.ones(7, np.int64)}, 7, 2)
    dmdc = DMDc().fit(linear_data[1])
    K = dmdc.get_arrays()["operator/koopman"].copy()
    K[-1, -1] = 2.0
    with pytest.raises(ValueError, match=r"input rows must be \[0, I\]"):
        DMDc().set_arrays({**dmdc.get_arrays(), "operator/koopman": K}, 6, 2)


# ---------------------------------------------------------------------------- the arm
@pytest.fixture(scope="module")
def tiny_arm_data(tmp_path_factory):
    """The dynamic arm (144 states, 3 inputs) on 3 training trajectories of 80 samples and one
    OOD test trajectory (about 4 s to simulate)."""
    from anchortools.data.generation import generate_dataset
    from anchortools.studies.regimes import ARMS

    arm = ARMS["dynamic"]
    preset = dataclasses.replace(arm.generation("quick"), n_equilibria=3, n_train=3, n_test=1, n_steps=80,
                                 equilibria_per_task=3)
    out = tmp_path_factory.mktemp("tiny_arm")
    generate_dataset(out, preset=preset, plant_factory=arm.plant, workers=1, seed=0, progress=False)
    return load_dataset(out)


#: The study's settings of the four baselines (the MLP smaller and shorter).
ARM_MODELS = {"n4sid": N4SID, "dmdc": DMDc, "edmdc": lambda: EDMDKoopman(lift=IdentityLift()),
              "mlp": lambda: MLPDynamics(hidden_layer_sizes=(32,), max_iter=3)}


@pytest.mark.parametrize("name", ARM_MODELS)
def test_arm_models_save_load_and_export(name, tiny_arm_data, tmp_path):
    """On arm data a saved model rolls out bit-identically and its exported step equals
    ``step`` to 1e-10 of the state scale; for N4SID (the study's: full order, one block row, a
    latent dimension per varying state, the clamped base point being constant) and the MLP the
    exported form also equals a 40-step rollout to 1e-10. DMDc and EDMDc fitted on these 3
    trajectories are ill-conditioned (operator entries up to 2e9, spectral radius 1.05): their
    step is checked to 1e-10 of the size of the terms it sums, and not over 40 steps, in which
    they amplify round-off to O(1) (a property of these fits, not of the export)."""
    ds = tiny_arm_data
    model = ARM_MODELS[name]().fit(ds.train)
    if name == "n4sid":
        assert model.n_z_ == int(model.varying_.sum()) < ds.train.n_x
    save_predictor(model, tmp_path / "model.npz")
    loaded = load_predictor(tmp_path / "model.npz")
    x0, u = ds.test.x[:, 0], ds.test.u[:, :40]
    ref = model.rollout(x0, u)
    np.testing.assert_array_equal(loaded.rollout(x0, u), ref)
    x, uk = ds.train.x[:, 30], ds.train.u[:, 30]
    step = model.step(x, uk)
    if name != "n4sid":  # memoryless: one step of F from the measured state is step
        scale = np.abs(step).max()
        if name in ("dmdc", "edmdc"):  # the size of the terms summed: |K| ~ 2e9 here (ill-conditioned fit)
            scale = (np.abs(np.hstack([x, uk])) @ np.abs(model.koopman_[: model.n_x_]).T).max()
        assert np.abs(_iterate(loaded, x, uk[:, None])[:, 0] - step).max() <= RTOL * scale
    if name in ("n4sid", "mlp"):
        assert np.isfinite(ref).all()
        assert np.abs(_iterate(loaded, x0, u) - ref[:, 1:]).max() <= RTOL * np.abs(ref).max()


@pytest.mark.slow
def test_n4sid_on_the_quick_dynamic_arm_data_set(tmp_path):
    """Issue 21's check on the study's own data: the dynamic arm's quick data set (30 training
    and 20 OOD trajectories of 200 samples; about a minute to simulate on one core), N4SID as
    the study fits it, saved, loaded and exported: bit-identical 199-step OOD rollouts, and the
    exported form equal to them to 1e-10 of the state scale."""
    from anchortools.data.generation import generate_dataset
    from anchortools.studies.regimes import ARMS

    arm = ARMS["dynamic"]
    generate_dataset(tmp_path / "data", preset=arm.generation("quick"), plant_factory=arm.plant, workers=2, seed=0,
                     progress=False)
    ds = load_dataset(tmp_path / "data")
    model = N4SID().fit(ds.train)
    save_predictor(model, tmp_path / "n4sid.npz")
    loaded = load_predictor(tmp_path / "n4sid.npz")
    x0, u = ds.test.x[:, 0], ds.test.u[:, :-1]
    ref = model.rollout(x0, u)
    np.testing.assert_array_equal(loaded.rollout(x0, u), ref)
    R = rollout_function(loaded, u.shape[1])
    Y = np.stack([np.asarray(R(z0, uj.T)).T for z0, uj in zip(loaded.encode(x0), u)])
    assert np.abs(Y - ref[:, 1:]).max() <= RTOL * np.abs(ref).max()
