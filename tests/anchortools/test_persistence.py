"""Round trips of every predictor, and refusal of corrupt, foreign and unsafe files."""

import json
import pickle

import numpy as np
import pytest

from anchortools import PRESETS, FileFormatError, load_predictor, make_predictor, save_predictor
from anchortools.models.features import HermiteLift, IdentityLift
from anchortools.io.persistence import _digest, describe_predictor


@pytest.mark.parametrize("name", list(PRESETS))
def test_round_trip_is_bit_identical(name, linear_plant, linear_data, tmp_path):
    equilibria, train = linear_data
    extra = {"anchor__hidden_layer_sizes": (8, 8), "anchor__max_iter": 20} if name.startswith("neural") else {}
    if name.startswith("physics"):
        extra = {"anchor__function": linear_plant.one_step_function(0.8 * linear_plant.A)}
    p = make_predictor(name, clip_x=6.0, **extra).fit(train, equilibria)
    save_predictor(p, tmp_path / "m.npz")
    q = load_predictor(tmp_path / "m.npz")
    assert q.get_params()["clip_x"] == 6.0 and q.dt_ == train.dt and q.layout_ == train.layout
    assert describe_predictor(q) == describe_predictor(p) and describe_predictor(q)["preset"] == name
    assert np.array_equal(q.state_std_, p.state_std_)
    assert list(tmp_path.iterdir()) == [tmp_path / "m.npz"]  # no temporary file left behind
    x0, u = train.x[:, 0], train.u[:, :30]
    assert np.array_equal(q.rollout(x0, u), p.rollout(x0, u))
    if not name.startswith("physics"):
        assert q.certificate().to_dict() == p.certificate().to_dict()


def test_a_stored_prior_is_rebuilt_from_elementary_operations_only(linear_plant, linear_data, tmp_path):
    import casadi as ca

    _, train = linear_data
    path = tmp_path / "phys.npz"
    save_predictor(make_predictor("physics_hybrid", anchor__function=linear_plant.one_step_function()).fit(train), path)
    with np.load(path, allow_pickle=False) as data:
        op = data["anchor/op"].copy()
    assert "anchor/function" not in np.load(path).files  # no CasADi serialisation in the file
    op[np.flatnonzero(op == ca.OP_MUL)[0]] = ca.OP_CALL  # a call node: could run external code
    _rewrite(path, tmp_path / "call.npz", replace={"anchor/op": op})
    with pytest.raises(FileFormatError, match="not an elementary function"):
        load_predictor(tmp_path / "call.npz")
    arg = np.load(path)["anchor/arg"].copy()
    arg[np.flatnonzero(op == ca.OP_INPUT)[0]] = [5, 0]  # an input that does not exist
    _rewrite(path, tmp_path / "input.npz", replace={"anchor/arg": arg})
    with pytest.raises(FileFormatError, match="out of range"):
        load_predictor(tmp_path / "input.npz")


def test_a_physics_prior_calling_other_functions_is_refused(linear_data):
    import casadi as ca

    _, train = linear_data
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    free = ca.Function("free", [x, u], [x * ca.SX.sym("p")], {"allow_free": True})
    with pytest.raises(ValueError, match="pure expression of x and u"):
        make_predictor("physics_prior", anchor__function=free).fit(train)
    inner = ca.Function("inner", [x, u], [2 * x], {"never_inline": True})
    calls = ca.Function("calls", [x, u], [inner(x, u)])  # an SXFunction with a call node (as to an External)
    with pytest.raises(ValueError, match="no calls to other or external functions"):
        make_predictor("physics_prior", anchor__function=calls).fit(train)


def test_round_trip_with_composite_lift(linear_data, tmp_path):
    equilibria, train = linear_data
    lift = HermiteLift(2, columns=[0, 1, 2]) + IdentityLift()
    p = make_predictor("hybrid", residual__lift=lift).fit(train, equilibria)
    save_predictor(p, tmp_path / "h.npz")
    q = load_predictor(tmp_path / "h.npz")
    assert np.array_equal(q.step(train.x[:, 0], train.u[:, 0]), p.step(train.x[:, 0], train.u[:, 0]))


@pytest.fixture
def saved(linear_data, tmp_path):
    equilibria, train = linear_data
    path = tmp_path / "good.npz"
    save_predictor(make_predictor("hybrid").fit(train, equilibria), path)
    return path


def _rewrite(path, out, mutate_header=None, drop=None, replace=None, resign=True):
    """Rewrite a saved file with a changed header or arrays; ``resign``: with a digest that
    matches the change (as a deliberate tamperer would write), so the checks behind it are
    tested."""
    with np.load(path, allow_pickle=False) as data:
        contents = {k: data[k] for k in data.files}
    header = json.loads(contents.pop("__header__").tobytes())
    if mutate_header:
        mutate_header(header)
    if drop:
        contents.pop(drop)
    contents.update(replace or {})
    if resign and isinstance(header, dict) and "sha256" in header:
        header["sha256"] = _digest(header, contents)
    contents["__header__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(out, **contents)
    return out


def test_corrupt_truncated_foreign_and_unsafe_files(saved, linear_data, tmp_path):
    cases = {}
    (tmp_path / "random.npz").write_bytes(np.random.default_rng(0).bytes(500))
    cases["random.npz"] = "not a readable"
    (tmp_path / "truncated.npz").write_bytes(saved.read_bytes()[: saved.stat().st_size // 2])
    cases["truncated.npz"] = "not a readable"
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    cases["foreign.npz"] = "no __header__"
    with open(tmp_path / "pickled.npz", "wb") as fh:  # a pickle payload must never be loaded
        np.savez(fh, __header__=np.array([{"format": "x"}], dtype=object))
    cases["pickled.npz"] = "dtype .O"
    (tmp_path / "plain.pkl").write_bytes(pickle.dumps({"kind": "hybrid"}))
    cases["plain.pkl"] = "not a readable"
    _rewrite(saved, tmp_path / "version.npz", lambda h: h.update(format_version=99))
    cases["version.npz"] = "version 99"
    _rewrite(saved, tmp_path / "format.npz", lambda h: h.update(format="something.else"))
    cases["format.npz"] = "foreign file"
    _rewrite(saved, tmp_path / "kind.npz", lambda h: h["params"]["anchor"].update(type="Transformer"))
    cases["kind.npz"] = "unknown anchor"
    _rewrite(saved, tmp_path / "swap.npz", lambda h: h["params"].update(anchor=h["params"]["residual"]))
    cases["swap.npz"] = "'params.anchor.type': expected one of"
    _rewrite(saved, tmp_path / "missing.npz", drop="residual/coef")
    cases["missing.npz"] = "array list does not match"
    _rewrite(saved, tmp_path / "unlisted.npz", lambda h: h["arrays"].pop("residual/coef"))
    cases["unlisted.npz"] = r"missing \['residual/coef'\]"
    _rewrite(saved, tmp_path / "shape.npz", replace={"anchor/coef": np.zeros((5, 5))})
    cases["shape.npz"] = r"anchor/coef': shape \[5, 5\] in the archive"
    # consistent header, but an output width that no longer fits the state: refused, not broadcast
    _rewrite(saved, tmp_path / "width.npz", lambda h: h["arrays"].update({"residual/coef": [8, 1], "residual/intercept": [1]}),
             replace={"residual/coef": np.zeros((8, 1)), "residual/intercept": np.zeros(1)})
    cases["width.npz"] = r"arrays.residual/coef': expected the shape \[8, 6\]"
    _rewrite(saved, tmp_path / "std.npz", replace={"x_scaler/std": -np.ones(6)})
    cases["std.npz"] = "x_scaler/std': deviations must be non-negative"
    _rewrite(saved, tmp_path / "nan.npz", replace={"anchor/coef": np.full((2, 6), np.nan)})
    cases["nan.npz"] = "anchor/coef' is not a finite numeric array"
    _rewrite(saved, tmp_path / "param.npz", lambda h: h["params"].update(beta=7.0))
    cases["param.npz"] = "beta"
    _rewrite(saved, tmp_path / "params.npz", lambda h: h.update(params=[1, 2]))
    cases["params.npz"] = "'params': expected an object"
    _rewrite(saved, tmp_path / "arrays.npz", lambda h: h.update(arrays=3))
    cases["arrays.npz"] = "'arrays': expected an object"
    _rewrite(saved, tmp_path / "lift.npz", lambda h: h["params"]["residual"]["params"].update(lift={"name": "cubic"}))
    cases["lift.npz"] = "residual.params.lift.name': expected one of"
    _rewrite(saved, tmp_path / "layout.npz", lambda h: h["layout"].update(n_x=12))
    cases["layout.npz"] = "layout.n_x"
    _rewrite(saved, tmp_path / "noanchor.npz", lambda h: h["params"].update(anchor=None))
    cases["noanchor.npz"] = "not part of it"
    equilibria, train = linear_data
    neural = tmp_path / "neural.npz"
    save_predictor(make_predictor("neural_prior", anchor__hidden_layer_sizes=(4,), anchor__max_iter=5).fit(train, equilibria),
                   neural)
    _rewrite(neural, tmp_path / "memory.npz", lambda h: h["params"]["anchor"]["params"].update(memory=str(tmp_path)))
    cases["memory.npz"] = "anchor.params.memory': expected null"
    for name, match in cases.items():
        with pytest.raises(FileFormatError, match=match) as info:
            load_predictor(tmp_path / name)
        assert str(tmp_path / name) in str(info.value)
    with pytest.raises(FileNotFoundError):
        load_predictor(tmp_path / "absent.npz")


def test_round_trip_with_principal_lift(linear_data, tmp_path):
    from anchortools.models.features import PrincipalLift

    equilibria, train = linear_data
    p = make_predictor("hybrid", residual__lift=PrincipalLift(2, degree=3, columns=range(6))).fit(train, equilibria)
    save_predictor(p, tmp_path / "p.npz")
    q = load_predictor(tmp_path / "p.npz")
    assert np.array_equal(q.residual_.lift_.projection_, p.residual_.lift_.projection_)
    assert np.array_equal(q.step(train.x[:, 0], train.u[:, 0]), p.step(train.x[:, 0], train.u[:, 0]))
    cq, cp = q.certificate(), p.certificate()
    assert (cq.lipschitz, cq.contraction_factor) == (cp.lipschitz, cp.contraction_factor) and not cp.lipschitz_exact
