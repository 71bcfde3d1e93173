"""Every predictor and baseline follows the one contract of :mod:`anchortools.core.estimator`.

``ESTIMATORS`` lists the models checked: append an :class:`Spec` to add one. The factory takes
the shared ``linear_plant`` fixture (a 6-state, 2-input stable linear plant, ``tests/conftest.py``)
so that physics-based models can be built from it. ``DOCUMENTED_MODULES`` lists the packages
whose public functions, classes and methods must document every parameter (numpydoc).
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from typing import Callable, NamedTuple

import casadi as ca
import numpy as np
import pytest
from sklearn.base import BaseEstimator, clone
from sklearn.exceptions import NotFittedError

from anchortools import LATENT_PRESETS, PRESETS, Trajectories, make_predictor, save_predictor
from anchortools.core._validation import InvalidParameterError
from anchortools.models.baselines import DMDc, DirectEncodingKoopman, EDMDKoopman, MLPDynamics, N4SID, ResidualKoopman, SINDYc
from anchortools.core.estimator import Predictor
from anchortools.models.features import HermiteLift, IdentityLift
from anchortools.io.persistence import load_predictor

DT = 0.1  # the sample period of the linear_data fixture (s)


class Spec(NamedTuple):
    """One model under test."""

    id: str
    factory: Callable  # factory(linear_plant) -> unfitted estimator
    needs_equilibria: bool  # fit(trajectories, equilibria) rather than fit(trajectories)
    supports_save: bool  # anchortools.save_predictor(model, path) / load_predictor(path)
    bad_param: tuple  # (name, value) that the parameter constraints reject
    requires: str | None = None  # optional library, skipped when missing
    markov: bool = True  # the rollout iterates step (False: a latent state carried between steps)


def _template_field(plant):
    """A continuous-time template of the plant (forward-Euler inverse over DT): a plain callable."""
    Ac, Bc = (plant.A - np.eye(plant.A.shape[0])) / DT, plant.B / DT
    return lambda x, u: x @ Ac.T + u @ Bc.T


def _prior(plant):
    return DirectEncodingKoopman(_template_field(plant), lift=IdentityLift(), state_box=(-3.0, 3.0),
                                 input_box=(-1.0, 1.0), n_samples=500, gram="full")


def _preset(name):
    """A preset of make_predictor, small enough to fit in a second (physics: a 0.9 A template)."""
    params = {"anchor__hidden_layer_sizes": (16,), "anchor__max_iter": 20} if name.startswith("neural") else {}
    return lambda plant: make_predictor(
        name, **params, **({"anchor__function": plant.one_step_function(0.9 * plant.A)} if name.startswith("physics") else {})
    )


ESTIMATORS: list[Spec] = [
    *[Spec(name, _preset(name), PRESETS[name][0] is not None and PRESETS[name][0].needs_equilibria, True,
           ("beta", 0.0)) for name in PRESETS],
    Spec("hybrid-training-options",
         lambda plant: make_predictor("hybrid", residual__rank=4, equilibrium_weight=1.0, multistep_iterations=2,
                                      multistep_horizon=10, enforce_stability=True, clip_x=8.0),
         True, True, ("multistep_horizon", 1)),
    Spec("residual-direct", lambda plant: make_predictor("residual", residual__form="direct"), False, True,
         ("clip_x", 0.0)),
    Spec("dmdc", lambda plant: DMDc(), False, True, ("ridge", -1.0)),
    Spec("dmdc-rank", lambda plant: DMDc(rank=5), False, True, ("rank", 0)),
    Spec("edmdc-identity", lambda plant: EDMDKoopman(lift=IdentityLift()), False, True, ("ridge", float("nan"))),
    Spec("edmd-hermite2", lambda plant: EDMDKoopman(lift=HermiteLift(2), ridge=1e-8), False, True, ("lift", 2)),
    Spec("koopman-prior", _prior, False, False, ("gram", "partial")),
    Spec("koopman-residual", lambda plant: ResidualKoopman(_prior(plant)), False, False, ("mode", "exact")),
    Spec("koopman-residual-paper", lambda plant: ResidualKoopman(_prior(plant), mode="paper_described",
                                                                 ridge=[0.0, 1e-6]),
         False, False, ("gamma_grid", [0.5, -1.0])),
    Spec("n4sid", lambda plant: N4SID(), False, True, ("order", 0)),
    *[Spec(name, lambda plant, name=name: make_predictor(name, order=3, **({"anchor__hidden_layer_sizes": (16,),
                                                                           "anchor__max_iter": 20}
                                                                          if "neural" in name else {})),
           True, True, ("latent_input", "state"), markov=False) for name in LATENT_PRESETS],
    Spec("latent-prior", lambda plant: make_predictor("latent_hybrid", order=2, latent_input="prior", prior_rank=2,
                                                      clip_u=8.0, block_rows=2), True, True, ("noise_floor", 0.0),
         markov=False),
    Spec("sindyc", lambda plant: SINDYc(threshold=0.0, ridge=0.0), False, False, ("max_iter", 0), "pysindy"),
    Spec("mlp", lambda plant: MLPDynamics(hidden_layer_sizes=(16,), max_iter=5, batch_size=64), False, True,
         ("hidden_layer_sizes", (16, 0))),
    # with memory (history=h: the delay-embedded state of tests/anchortools/test_baseline_memory.py)
    Spec("hybrid-history2", lambda plant: make_predictor("hybrid", history=2), True, True, ("history", -1)),
    Spec("dmdc-history2", lambda plant: DMDc(history=2), False, True, ("history", -1)),
    Spec("edmd-hermite2-history1", lambda plant: EDMDKoopman(lift=HermiteLift(2), ridge=1e-8, history=1), False, True,
         ("history", 1.5)),
    Spec("sindyc-history1", lambda plant: SINDYc(threshold=0.0, ridge=0.0, history=1), False, False, ("history", True),
         "pysindy"),
    Spec("mlp-history2", lambda plant: MLPDynamics(hidden_layer_sizes=(16,), max_iter=5, batch_size=64, history=2),
         False, True, ("history", -2)),
]


@pytest.fixture(params=ESTIMATORS, ids=[spec.id for spec in ESTIMATORS])
def spec(request):
    if request.param.requires:
        pytest.importorskip(request.param.requires)
    return request.param


_FITTED: dict = {}


@pytest.fixture
def fitted(spec, linear_plant, linear_data):
    """(estimator, return value of fit), fitted once per estimator and test session."""
    if spec.id not in _FITTED:
        equilibria, trajectories = linear_data
        est = spec.factory(linear_plant)
        _FITTED[spec.id] = (est, est.fit(trajectories, equilibria if spec.needs_equilibria else None))
    return _FITTED[spec.id]


@pytest.fixture(scope="module")
def test_data(linear_plant):
    rng = np.random.default_rng(11)
    u = rng.uniform(-1, 1, size=(4, 40, 2))
    return Trajectories(linear_plant.simulate(rng.normal(size=(4, 6)), u[:, :-1]), u, dt=DT)


def _same(a, b) -> bool:
    """Parameter equality: estimators by their parameters, arrays by value, the rest by ==."""
    if isinstance(a, BaseEstimator) or isinstance(b, BaseEstimator):
        return type(a) is type(b) and _same_params(a.get_params(deep=False), b.get_params(deep=False))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b)
    if isinstance(a, ca.Function) and isinstance(b, ca.Function):  # immutable graphs: equal if they serialise alike
        return a.serialize() == b.serialize()
    return a is b or a == b


def _same_params(p, q) -> bool:
    return p.keys() == q.keys() and all(_same(p[k], q[k]) for k in p)


# ---------------------------------------------------------------------------- construction
def test_is_a_predictor(spec, linear_plant):
    assert isinstance(spec.factory(linear_plant), Predictor)


def test_clone_gives_equal_params(spec, linear_plant):
    est = spec.factory(linear_plant)
    copy = clone(est)
    assert copy is not est and type(copy) is type(est)
    assert _same_params(copy.get_params(deep=False), est.get_params(deep=False))


def test_get_set_params_round_trip(spec, linear_plant):
    est = spec.factory(linear_plant)
    params = est.get_params(deep=False)
    other = type(est)(**params)
    assert other.set_params(**params) is other
    assert _same_params(other.get_params(deep=False), params)
    name, value = spec.bad_param
    est.set_params(**{name: value})
    assert est.get_params(deep=False)[name] is value  # stored as given, checked in fit


def test_unknown_keyword_is_a_type_error(spec, linear_plant):
    est = spec.factory(linear_plant)
    with pytest.raises(TypeError):
        type(est)(**est.get_params(deep=False), not_a_parameter=1)


def test_bad_hyper_parameter_names_it(spec, linear_plant, linear_data):
    equilibria, trajectories = linear_data
    name, value = spec.bad_param
    est = spec.factory(linear_plant).set_params(**{name: value})
    with pytest.raises(InvalidParameterError, match=rf"^The '{name}' parameter of {type(est).__name__} must be "):
        est.fit(trajectories, equilibria)


# ---------------------------------------------------------------------------- fitting
def test_unfitted_use_raises_not_fitted(spec, linear_plant, test_data):
    est = spec.factory(linear_plant)
    with pytest.raises(NotFittedError):
        est.step(test_data.x[:, 0], test_data.u[:, 0])
    with pytest.raises(NotFittedError):
        est.rollout(test_data.x[:, 0], test_data.u[:, :-1])
    with pytest.raises(NotFittedError):
        est.score(test_data)


def test_fit_returns_self_and_records_the_data(fitted, linear_data):
    est, returned = fitted
    _, trajectories = linear_data
    assert returned is est
    assert (est.n_x_, est.n_u_) == (trajectories.n_x, trajectories.n_u)
    assert isinstance(est.dt_, float) and est.dt_ == trajectories.dt
    assert est.layout_ == trajectories.layout
    assert est.state_std_.shape == (trajectories.n_x,)


def test_swapped_fit_arguments_are_a_clear_error(spec, linear_plant, linear_data):
    equilibria, trajectories = linear_data
    with pytest.raises(ValueError, match=r"fit takes \(trajectories, equilibria=None\): the arguments are swapped"):
        spec.factory(linear_plant).fit(equilibria, trajectories)


def test_fit_needs_trajectories(spec, linear_plant, linear_data):
    with pytest.raises(ValueError, match="fit needs trajectories=Trajectories"):
        spec.factory(linear_plant).fit(linear_data[1].x)


# ---------------------------------------------------------------------------- prediction
def test_rollout_iterates_step(spec, fitted, test_data):
    """The rollout iterates the one-step map; with memory (history h) the one step from the
    predicted past (before x0: at rest with zero input). A model with a latent state steps from
    rest (its ``step``), and its rollout carries the latent state on: only the first step is ``step``."""
    est, _ = fitted
    u = test_data.u[:, :25]
    pred = est.rollout(test_data.x[:, 0], u)
    assert pred.shape == (4, 26, 6)
    np.testing.assert_array_equal(pred[:, 0], test_data.x[:, 0])
    assert np.isfinite(pred).all()
    h = getattr(est, "history", 0)
    xs = np.concatenate([np.repeat(pred[:, :1], h, axis=1), pred], axis=1)  # x_{k-h} .. at index k
    us = np.concatenate([np.zeros((4, h, 2)), u], axis=1)
    for k in range(u.shape[1] if spec.markov else 1):
        if h:
            one = est.rollout(pred[:, k], u[:, k:k + 1], past=(xs[:, k:k + h], us[:, k:k + h]))[:, 1]
        else:
            one = est.step(pred[:, k], u[:, k])
        assert np.max(np.abs(one - pred[:, k + 1])) <= 1e-10 * np.max(np.abs(pred[:, k + 1])), k


def test_single_sample_step(fitted, test_data):
    est, _ = fitted
    x, u = test_data.x[:, 3], test_data.u[:, 3]
    one = est.step(x[0], u[0])
    assert one.shape == (6,)
    np.testing.assert_allclose(one, est.step(x, u)[0], rtol=1e-12, atol=1e-12)


def test_score_gives_finite_metrics(fitted, test_data):
    est, _ = fitted
    scores = est.score(test_data)
    assert set(scores) == {"state_rmse", "state_rmse_raw", "completion_rate"}  # flat layout: no positions
    assert all(np.isfinite(v) for v in scores.values())
    assert scores["completion_rate"] == 1.0


def test_save_load_round_trip(spec, fitted, test_data, tmp_path):
    if not spec.supports_save:
        pytest.skip(f"{spec.id} has no persistence (its fit is not a set of arrays: SavesArrays)")
    est, _ = fitted
    save_predictor(est, tmp_path / "model.npz")
    loaded = load_predictor(tmp_path / "model.npz")
    x0, u = test_data.x[:, 0], test_data.u[:, :-1]
    np.testing.assert_array_equal(loaded.rollout(x0, u), est.rollout(x0, u))


# ---------------------------------------------------------------------------- documentation
#: Packages (walked recursively) whose public API must document every parameter.
DOCUMENTED_MODULES = ["anchortools", "export", "fmu_models"]


def _modules(names):
    for name in names:
        module = importlib.import_module(name)
        yield module
        for info in pkgutil.walk_packages(getattr(module, "__path__", []), prefix=f"{name}."):
            if not info.name.endswith(".__main__"):  # running it would start the command line
                yield importlib.import_module(info.name)


def _public_callables(module_names):
    """(qualified name, object) of every public function, class and method defined in the modules:
    the names of a module's ``__all__`` (all names without a leading underscore where it has
    none), in modules whose own name has no leading underscore."""
    seen = set()
    for module in _modules(module_names):
        if any(part.startswith("_") for part in module.__name__.split(".")):
            continue
        public = getattr(module, "__all__", None)
        for name, obj in vars(module).items():
            if name.startswith("_") or (public is not None and name not in public):
                continue
            if getattr(obj, "__module__", None) != module.__name__ or id(obj) in seen:
                continue
            if inspect.isfunction(obj):
                seen.add(id(obj))
                yield f"{module.__name__}.{name}", obj
            elif inspect.isclass(obj):
                seen.add(id(obj))
                yield f"{module.__name__}.{name}", obj
                for attr, member in vars(obj).items():
                    func = member.__func__ if isinstance(member, (staticmethod, classmethod)) else member
                    if not attr.startswith("_") and inspect.isfunction(func):
                        yield f"{module.__name__}.{name}.{attr}", func


def _documented_parameters(doc: str) -> set[str]:
    """Names in the numpydoc "Parameters" section (``a, b : type`` documents a and b)."""
    lines = inspect.cleandoc(doc or "").splitlines()
    for i, line in enumerate(lines[:-1]):
        if line.strip() == "Parameters" and set(lines[i + 1].strip()) == {"-"}:
            body = lines[i + 2:]
            break
    else:
        return set()
    names = set()
    for j, line in enumerate(body):
        if not line.strip() or line[0].isspace():  # blank, or a description (indented)
            continue
        if j + 1 < len(body) and body[j + 1].strip() and set(body[j + 1].strip()) == {"-"}:
            break  # the next section's header
        names.update(part.strip().lstrip("*") for part in line.split(":")[0].split(","))
    return names


def _required_parameters(obj) -> list[str]:
    target = obj.__init__ if inspect.isclass(obj) else obj
    if inspect.isclass(obj) and target is object.__init__:
        return []
    skip = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    params = inspect.signature(target).parameters.values()
    return [p.name for p in params if p.name not in ("self", "cls") and p.kind not in skip]


def test_public_api_documents_every_parameter():
    missing = []
    for qualname, obj in _public_callables(DOCUMENTED_MODULES):
        needed = _required_parameters(obj)
        if not needed:
            continue
        undocumented = [p for p in needed if p not in _documented_parameters(obj.__doc__)]
        if undocumented:
            missing.append(f"{qualname}: {', '.join(undocumented)}")
    assert not missing, "parameters without a numpydoc entry:\n" + "\n".join(missing)


def test_documented_parameters_parser():
    doc = """Summary.

    Parameters
    ----------
    x, u : arrays (n, n_x), (n, n_u)
        States and inputs.
    **kwargs
        Passed on.

    Returns
    -------
    y : array
    """
    assert _documented_parameters(doc) == {"x", "u", "kwargs"}
    assert _documented_parameters("No sections.") == set()
