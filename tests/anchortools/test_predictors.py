"""Known answers on a linear plant, the shared interface, and bad input."""

import casadi as ca
import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from sklearn.base import clone

from anchortools import PRESETS, AnchoredPredictor, Equilibria, EquilibriumPrior, NeuralPrior, Residual, Trajectories, make_predictor, preset_name
from anchortools.core._validation import InvalidParameterError
from anchortools.analysis.selection import one_step_rmse

EXACT = {"anchor__alpha": 1e-10, "residual__alpha": 1e-10}


def _params(name, plant, **extra):
    keys = make_predictor(name).get_params()
    params = {k: v for k, v in EXACT.items() if k in keys}
    if name.startswith("neural"):
        params = {"residual__alpha": 1e-10} if "residual__alpha" in keys else {}
        params.update(anchor__hidden_layer_sizes=(16,), anchor__max_iter=30)
    if name.startswith("physics"):
        params = {"residual__alpha": 1e-10} if "residual__alpha" in keys else {}
        params.update(anchor__function=plant.one_step_function(plant.A * 0.9))
    return {**params, **extra}


def test_equilibrium_prior_recovers_the_linear_equilibrium_map(linear_plant, linear_data):
    equilibria, train = linear_data
    p = make_predictor("equilibrium_prior", anchor__alpha=1e-10).fit(train, equilibria)
    u = np.random.default_rng(3).uniform(-1, 1, size=(50, 2))
    xs = p.anchor_.predict(p._norm_u(u))
    assert np.abs(p.x_scaler_.inverse_transform(xs) - u @ linear_plant.M.T).max() < 1e-10
    # at a constant input, the anchor-only rollout converges geometrically (rate 1 - beta) to it
    out = p.rollout(np.zeros((1, 6)), np.repeat(u[:1, None], 80, axis=1))
    assert np.abs(out[0, -1] - u[0] @ linear_plant.M.T).max() < 1e-10


@pytest.mark.parametrize("beta", [0.3, 0.5, 0.75])
def test_hybrid_with_identity_lifts_recovers_linear_dynamics(linear_plant, linear_data, beta):
    equilibria, train = linear_data
    p = make_predictor("hybrid", beta=beta, **EXACT).fit(train, equilibria)
    rng = np.random.default_rng(5)
    x, u = rng.normal(size=(40, 6)), rng.uniform(-1, 1, size=(40, 2))
    assert np.abs(p.step(x, u) - (x @ linear_plant.A.T + u @ linear_plant.B.T)).max() < 1e-10
    x0, useq = rng.normal(size=(19, 6)), rng.uniform(-1, 1, size=(19, 200, 2))
    truth = linear_plant.simulate(x0, useq)
    pred = p.rollout(x0, useq)
    assert pred.shape == (19, 201, 6) and np.array_equal(pred[:, 0], x0)
    assert np.abs(pred - truth).max() < 1e-8


def test_residual_uses_eq13_and_hybrid_is_prior_consistent(linear_data):
    equilibria, train = linear_data
    res = make_predictor("residual").fit(train)
    xs, us = res.x_scaler_.transform(train.x[:, 0]), res._norm_u(train.u[:, 0])
    assert np.allclose(res._update(xs, us), xs + res.residual_.predict(np.hstack([xs, us])))

    hyb = make_predictor("hybrid", beta=0.5, **EXACT).fit(train, equilibria)
    x0, u0, x1 = train.transitions()
    xs0, us0, xs1 = hyb.x_scaler_.transform(x0), hyb._norm_u(u0), hyb.x_scaler_.transform(x1)
    xbar = 0.5 * xs0 + 0.5 * hyb.anchor_.predict(us0)  # Eq. 2 with the data state x_k
    # the residual was fitted on anchored states: it reproduces the targets r* = x_{k+1} - x_bar
    assert np.abs(hyb.residual_.predict(np.hstack([xbar, us0])) - (xs1 - xbar)).max() < 1e-9


@pytest.mark.parametrize("name", list(PRESETS))
def test_common_interface(name, linear_plant, linear_data):
    equilibria, train = linear_data
    p = make_predictor(name, **_params(name, linear_plant))
    assert p.fit(train, equilibria) is p
    assert preset_name(p) == name and p.dt_ == train.dt and p.layout_ == train.layout
    x0, u = train.x[:3, 0], train.u[:3, :10]
    out = p.rollout(x0, u)
    assert out.shape == (3, 11, 6) and np.array_equal(out[:, 0], x0)
    assert np.allclose(out[:, 1], p.step(x0, u[:, 0]))
    assert p.step(x0[0], u[0, 0]).shape == (6,)
    assert np.isfinite(one_step_rmse(p, train))


def test_physics_anchor_exact_template_and_residual_correction(linear_plant, linear_data):
    _, train = linear_data
    rng = np.random.default_rng(8)
    x0, useq = rng.normal(size=(5, 6)), rng.uniform(-1, 1, size=(5, 200, 2))
    truth = linear_plant.simulate(x0, useq)
    exact = make_predictor("physics_prior", anchor__function=linear_plant.one_step_function()).fit(train)
    assert np.abs(exact.rollout(x0, useq) - truth).max() < 1e-10
    # a wrong template (A scaled by 0.7) is corrected exactly by the linear residual
    wrong = linear_plant.one_step_function(0.7 * linear_plant.A)
    prior_only = make_predictor("physics_prior", anchor__function=wrong).fit(train)
    hybrid = make_predictor("physics_hybrid", anchor__function=wrong, residual__alpha=1e-10).fit(train)
    assert np.abs(prior_only.rollout(x0, useq) - truth).max() > 0.1
    assert np.abs(hybrid.rollout(x0, useq) - truth).max() < 1e-8
    with pytest.raises(ValueError, match="no certificate"):
        hybrid.certificate()
    with pytest.raises(ValueError, match="casadi.Function"):
        make_predictor("physics_hybrid").fit(train)
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    with pytest.raises(ValueError, match="physics prior maps"):
        make_predictor("physics_prior", anchor__function=ca.Function("f", [x, u], [x])).fit(train)


def _nonlinear_equilibria():
    rng = np.random.default_rng(0)
    u = rng.uniform(-1, 1, size=(1500, 2))
    x_eq = np.stack([np.sin(2 * u[:, 0]), u[:, 0] * u[:, 1], np.zeros(1500)], axis=1)  # last entry constant
    train = Trajectories(rng.normal(size=(4, 20, 3)), rng.uniform(-1, 1, size=(4, 20, 2)), 0.1)
    return Equilibria(u, x_eq), train, rng.uniform(-0.9, 0.9, size=(200, 2))


def _neural(seed=1, **params):
    return make_predictor("neural_prior", beta=1.0, anchor__hidden_layer_sizes=(64, 64), anchor__max_iter=300,
                          anchor__random_state=seed, **params)


def test_neural_prior_fits_a_nonlinear_equilibrium_map():
    equilibria, train, test_u = _nonlinear_equilibria()
    p = _neural().fit(train, equilibria)
    pred = p.step(np.zeros((200, 3)), test_u)  # beta = 1: the anchor itself
    truth = np.stack([np.sin(2 * test_u[:, 0]), test_u[:, 0] * test_u[:, 1], np.zeros(200)], axis=1)
    assert np.sqrt(np.mean((pred - truth) ** 2)) < 0.05
    assert np.ptp(pred[:, 2]) == 0 and abs(pred[0, 2]) < 1e-12  # the constant output is copied, not learned
    assert np.array_equal(_neural().fit(train, equilibria).step(np.zeros((200, 3)), test_u), pred)  # seeded
    assert not np.array_equal(_neural(seed=2).fit(train, equilibria).step(np.zeros((200, 3)), test_u), pred)


def test_neural_prior_memory_reuses_an_identical_fit_only(tmp_path, monkeypatch):
    equilibria, train, test_u = _nonlinear_equilibria()
    trained = []
    original = NeuralPrior._train
    monkeypatch.setattr(NeuralPrior, "_train", lambda self, *a: (trained.append(1), original(self, *a))[1])
    first = _neural(anchor__memory=str(tmp_path)).fit(train, equilibria)
    again = _neural(anchor__memory=str(tmp_path)).fit(train, equilibria)
    assert len(trained) == 1 and len(list(tmp_path.glob("*.npz"))) == 1
    assert np.array_equal(again.step(np.zeros((200, 3)), test_u), first.step(np.zeros((200, 3)), test_u))
    _neural(seed=2, anchor__memory=str(tmp_path)).fit(train, equilibria)  # another seed: trained, kept beside
    assert len(trained) == 2 and len(list(tmp_path.glob("*.npz"))) == 2
    for f in tmp_path.glob("*.npz"):  # a damaged entry is never used: the network is trained again
        f.write_bytes(b"not a zip")
    damaged = _neural(anchor__memory=str(tmp_path)).fit(train, equilibria)
    assert len(trained) == 3
    assert np.array_equal(damaged.step(np.zeros((200, 3)), test_u), first.step(np.zeros((200, 3)), test_u))


def test_components_are_nested_parameters():
    p = AnchoredPredictor(anchor=EquilibriumPrior(alpha=1e-2), residual=Residual(lift="quadratic"), beta=0.75)
    params = p.get_params()
    assert params["anchor__alpha"] == 1e-2 and params["residual__lift"] == "quadratic" and params["beta"] == 0.75
    q = clone(p).set_params(residual__alpha=3.0)
    assert q.residual.alpha == 3.0 and p.residual.alpha == 1.0 and q.anchor is not p.anchor
    assert preset_name(p) == "hybrid" and preset_name(AnchoredPredictor(residual=Residual())) == "residual"
    made = make_predictor("hybrid", beta=0.75, anchor__alpha=1e-2, residual__lift="quadratic")
    assert made.get_params(deep=True).keys() == params.keys()
    assert all(made.get_params()[k] == v for k, v in params.items() if k not in ("anchor", "residual"))


def test_divergent_rollout_is_marked_not_raised(recwarn):
    rng = np.random.default_rng(0)
    A = 1.9 * np.eye(2)  # unstable plant: the residual learns to explode
    x = np.zeros((3, 30, 2))
    x[:, 0] = rng.normal(size=(3, 2))
    for k in range(29):
        x[:, k + 1] = x[:, k] @ A.T
    train = Trajectories(x / np.abs(x).max(axis=(1, 2), keepdims=True), np.zeros((3, 30, 1)), 1.0)
    p = make_predictor("residual", residual__alpha=1e-12, residual__fit_intercept=False).fit(train)
    # the second start is the normalised origin, a fixed point of the intercept-free residual
    out = p.rollout(np.stack([np.ones(2), p.x_scaler_.mean_]), np.zeros((2, 3000, 1)))
    fail = np.flatnonzero(~np.isfinite(out[0]).all(axis=1))
    assert fail.size and np.isnan(out[0, fail[0]:]).all() and np.isfinite(out[0, : fail[0]]).all()
    assert np.isfinite(out[1]).all()  # the other trajectory is unaffected
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_make_predictor_errors():
    with pytest.raises(ValueError, match="unknown predictor 'hybird'"):
        make_predictor("hybird")
    with pytest.raises(ValueError, match="no parameter.*betta"):
        make_predictor("hybrid", betta=0.5)


@pytest.mark.parametrize(
    "name, params, match",
    [
        ("hybrid", {"beta": 0.0}, "'beta' parameter of AnchoredPredictor must be a number in \\(0, 1\\]"),
        ("hybrid", {"beta": 1.5}, "'beta'"),
        ("equilibrium_prior", {"beta": -0.1}, "'beta'"),
        ("hybrid", {"residual__alpha": -1.0}, "'alpha' parameter of Residual"),
        ("equilibrium_prior", {"anchor__alpha": float("nan")}, "'alpha' parameter of EquilibriumPrior"),
        ("residual", {"residual__clip": 0.0}, "'clip'"),
        ("hybrid", {"residual__lift": "cubic"}, "unknown lift"),
        ("neural_prior", {"anchor__max_iter": 0}, "'max_iter'"),
        ("hybrid", {"anchor": Residual()}, "'anchor' parameter of AnchoredPredictor must be None or an instance of"),
    ],
)
def test_bad_hyper_parameters_fail_in_fit(name, params, match, linear_data):
    equilibria, train = linear_data
    p = make_predictor(name, **params)  # construction never validates (scikit-learn convention)
    with pytest.raises(InvalidParameterError if "lift" not in match else ValueError, match=match):
        p.fit(train, equilibria)


def test_bad_data_and_unfitted_use(linear_data):
    equilibria, train = linear_data
    p = make_predictor("hybrid")
    for call in (lambda: p.step(np.zeros(6), np.zeros(2)), lambda: p.rollout(np.zeros((1, 6)), np.zeros((1, 3, 2))),
                 p.certificate, lambda: p.score(train)):
        with pytest.raises(NotFittedError):
            call()
    with pytest.raises(ValueError, match="needs equilibria"):
        p.fit(train)
    with pytest.raises(ValueError, match="swapped"):
        p.fit(equilibria, train)
    with pytest.raises(ValueError, match="needs trajectories"):
        p.fit(None, equilibria)
    with pytest.raises(ValueError, match="needs an anchor, a residual or both"):
        AnchoredPredictor().fit(train)
    with pytest.raises(ValueError, match="\\(n_x, n_u\\)"):
        p.fit(equilibria=Equilibria(np.zeros((3, 2)), np.zeros((3, 5))), trajectories=train)
    p.fit(equilibria=equilibria, trajectories=train)  # keywords keep working
    with pytest.raises(ValueError, match="trailing shape \\(6,\\)"):
        p.step(np.zeros((2, 5)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="x has 2 rows but u has 3"):
        p.step(np.zeros((2, 6)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="NaN"):
        p.rollout(np.full((1, 6), np.nan), np.zeros((1, 3, 2)))
    with pytest.raises(ValueError, match="3 dimensions"):
        p.rollout(np.zeros((1, 6)), np.zeros((3, 2)))
