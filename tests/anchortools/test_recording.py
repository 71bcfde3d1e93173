"""Rerun recordings of rollouts: every file is read back with Rerun's own reader
(``rerun.chunk.RrdReader`` and ``rerun rrd verify``) and compared with the arrays recorded."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from anchortools import StateLayout, Trajectories, make_predictor, save_predictor
from anchortools.cli import main
from anchortools.data.dataset_files import FILE_D2, FILE_TEST, FILE_TRAIN, write_equilibria_file, write_trajectories_file
from anchortools.io.recording import (
    RecordingError,
    record_rollouts,
    record_state_trajectories,
    rerun_env,
    rollout_entity_paths,
    state_entity_paths,
)
from anchortools.core.rollouts import rollout_trajectories

RrdReader = pytest.importorskip("rerun.chunk").RrdReader

T, DT, N_TRAJ, FAIL_AT = 25, 0.03, 3, 15


@pytest.fixture(autouse=True)
def _no_analytics(monkeypatch):
    """Rerun's analytics off for everything these tests start (CI set, see ANALYTICS_OFF_ENV)."""
    monkeypatch.setenv("CI", "1")


# ---------------------------------------------------------------------------- data
def _rotations(rng, shape) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=shape + (3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=-2, axis2=-1))[..., None, :]
    q[..., :, 2] *= np.sign(np.linalg.det(q))[..., None]
    return q


def _arm_states(rng, layout: StateLayout, n: int, steps: int) -> np.ndarray:
    pts = np.cumsum(rng.normal(scale=0.05, size=(n, steps, layout.n_points, 3)), axis=2)
    zeros = np.zeros((n, steps, layout.n_points, 3))
    return layout.pack(p=pts, R=_rotations(rng, (n, steps, layout.n_points)), n=zeros, m=zeros, q=zeros, omega=zeros)


@pytest.fixture(scope="module")
def arm():
    """(test trajectories of a 6-point Cosserat layout, predictions; 'drifty' fails in trajectory 1)."""
    rng = np.random.default_rng(3)
    layout = StateLayout.cosserat(6, 0.4)
    x = _arm_states(rng, layout, N_TRAJ, T)
    u = rng.uniform(-0.01, 0.01, size=(N_TRAJ, T, 3))
    traj = Trajectories(x, u, DT, layout)
    drifty = x + 0.002 * np.linspace(0, 1, T)[None, :, None]
    drifty[1, FAIL_AT:] = np.nan
    preds = {"steady": x + 0.001, "drifty": drifty}
    return traj, preds


# ---------------------------------------------------------------------------- reading back
def _chunks(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream():
        out.setdefault(chunk.entity_path, []).append(chunk)
    return out


def _column(chunks, name: str):
    """(record batch of the one chunk of ``chunks`` holding component ``name``, its column)."""
    hits = [c.to_record_batch() for c in chunks if name in c.to_record_batch().schema.names]
    assert len(hits) == 1, f"{name}: expected one chunk, found {len(hits)}"
    return hits[0], hits[0].column(name)


def _points_per_row(col: pa.Array, n_points: int, per_row: int = 1) -> np.ndarray:
    """Nested list<list<[3]>> (strips) column -> (rows, n_points, 3), checking every row holds
    ``per_row`` strips of ``n_points`` points (so a flattened or 1-point layout fails)."""
    strips_per_row = np.diff(col.offsets.to_numpy())
    assert (strips_per_row == per_row).all(), strips_per_row
    strips = col.flatten()
    points_per_strip = np.diff(strips.offsets.to_numpy())
    assert (points_per_strip == n_points).all(), points_per_strip
    xyz = np.asarray(strips.flatten().flatten().to_numpy(zero_copy_only=False))
    return xyz.reshape(len(col), per_row * n_points, 3)


def _vectors_per_row(col: pa.Array, per_row: int) -> np.ndarray:
    counts = np.diff(col.offsets.to_numpy())
    assert (counts == per_row).all(), counts
    return np.asarray(col.flatten().flatten().to_numpy(zero_copy_only=False)).reshape(len(col), per_row, 3)


def _scalars(chunks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(step, time in s, values) of a Scalars entity."""
    rb, col = _column(chunks, "Scalars:scalars")
    values = np.asarray(col.flatten().to_numpy(zero_copy_only=False))
    assert len(values) == rb.num_rows  # one scalar per row
    return _steps(rb), _seconds(rb), values


def _steps(rb) -> np.ndarray:
    return rb.column("step").to_numpy()


def _seconds(rb) -> np.ndarray:
    return rb.column("time").cast(pa.int64()).to_numpy() / 1e9


def _properties(path: Path) -> dict[str, dict[str, str]]:
    out = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.startswith("/__properties/"):
            rb = chunk.to_record_batch()
            out[chunk.entity_path.removeprefix("/__properties/")] = {
                n: rb.column(n).to_pylist()[0][0] for n in rb.schema.names if not n.startswith("rerun.")
            }
    return out


def _blueprint_views(path: Path) -> set[tuple[str, str, str]]:
    """(view class, origin, contents query) of every view of the file's default blueprint."""
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    fields: dict[str, dict] = {}
    for chunk in reader.stream(store=bp):
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if name.startswith(("ViewBlueprint:", "ViewContents:")):
                view = chunk.entity_path.removesuffix("/ViewContents")
                fields.setdefault(view, {})[name.split(":")[1]] = rb.column(name).to_pylist()[0][0]
    return {(f["class_identifier"], f["space_origin"], f["query"])
            for f in fields.values() if "class_identifier" in f}


def _temporal_entities(chunks: dict) -> set[str]:
    return {e for e, cs in chunks.items() if not e.startswith("/__properties")}


# ---------------------------------------------------------------------------- continuum arm
def test_rollout_recording_round_trip(arm, tmp_path):
    traj, preds = arm
    layout = traj.layout
    paths = record_rollouts(tmp_path / "rrd", traj, preds, metadata={"source": "unit test", "n_points": 6},
                            predictor_params={"steady": {"beta": 0.5}, "drifty": {"lambda_r": 1.0}})
    assert [p.name for p in paths] == ["traj_00.rrd", "traj_01.rrd", "traj_02.rrd"]
    assert sorted(p.name for p in (tmp_path / "rrd").iterdir()) == [p.name for p in paths]  # no leftovers
    for i, path in enumerate(paths):
        reader = RrdReader(path)
        (store,) = reader.recordings()
        assert (store.application_id, store.recording_id) == ("anchortools", f"traj_{i:02d}")
        assert _blueprint_views(path) == {  # truth and predictions in one 3D scene, plots beside
            ("3D", "/world", "$origin/**"),
            ("TimeSeries", "/errors", "$origin/*/tip_cm"),
            ("TimeSeries", "/errors", "$origin/*/shape_rmse_cm"),
            ("TimeSeries", "/inputs", "$origin/**"),
        }
        chunks = _chunks(path)
        assert _temporal_entities(chunks) == set(rollout_entity_paths(preds, n_u=3))

        for src, x in {"truth": traj.x[i], **{k: v[i] for k, v in preds.items()}}.items():
            n_ok = FAIL_AT if (src == "drifty" and i == 1) else T
            rb, col = _column(chunks[f"/world/{src}/backbone"], "LineStrips3D:strips")
            assert rb.num_rows == n_ok
            np.testing.assert_array_equal(_steps(rb), np.arange(n_ok))
            np.testing.assert_allclose(_seconds(rb), np.arange(n_ok) * DT, atol=1e-9)
            stored = _points_per_row(col, 6)
            assert stored.shape == (n_ok, 6, 3)
            np.testing.assert_array_equal(stored, layout.positions(x[:n_ok]).astype(np.float32))
            _, tip_col = _column(chunks[f"/world/{src}/tip_path"], "LineStrips3D:strips")
            np.testing.assert_array_equal(_points_per_row(tip_col, n_ok)[0],
                                          layout.tip_position(x[:n_ok]).astype(np.float32))
            if src == "truth":
                continue
            d = layout.positions(x[:n_ok]) - layout.positions(traj.x[i, :n_ok])
            steps, secs, tip = _scalars(chunks[f"/errors/{src}/tip_cm"])
            np.testing.assert_array_equal(steps, np.arange(n_ok))
            np.testing.assert_allclose(tip, 100 * np.linalg.norm(d[:, -1], axis=-1), rtol=1e-12)
            _, _, shape = _scalars(chunks[f"/errors/{src}/shape_rmse_cm"])
            np.testing.assert_allclose(shape, 100 * np.sqrt(np.mean(d**2, axis=(1, 2))), rtol=1e-12)
        for j in range(3):
            steps, secs, u = _scalars(chunks[f"/inputs/u{j}"])
            np.testing.assert_array_equal(u, traj.u[i, :, j])
            np.testing.assert_allclose(secs, np.arange(T) * DT, atol=1e-9)

        props = _properties(path)
        assert props["dataset"]["source"] == "unit test" and props["dataset"]["trajectory"] == f"traj_{i:02d}"
        assert float(props["dataset"]["dt_s"]) == DT
        assert props["predictors"] == {"steady": '{"beta": 0.5}', "drifty": '{"lambda_r": 1.0}'}
        assert props["software"]["rerun_sdk"].startswith("0.41.")
        assert props.get("failed_at_step") == ({"drifty": str(FAIL_AT)} if i == 1 else None)


def test_rrd_verify_accepts_every_file_and_analytics_stay_off(arm, tmp_path):
    """``rerun rrd verify`` (Rerun's CLI) passes on every file; run in a fresh HOME with the
    environment from rerun_env(), it leaves no analytics config or event files behind (without
    CI set, the same command writes both)."""
    traj, preds = arm
    paths = record_rollouts(tmp_path / "rrd", traj, preds, frames=True)
    home = tmp_path / "home"
    home.mkdir()
    base = {k: v for k, v in os.environ.items() if k not in ("CI", "XDG_CONFIG_HOME", "XDG_DATA_HOME")}
    env = rerun_env({**base, "HOME": str(home)})
    proc = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", *map(str, paths)],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert f"{len(paths)} files verified without error" in proc.stdout + proc.stderr
    assert list(home.rglob("*")) == []


def test_frames_are_optional_and_hold_the_body_axes(arm, tmp_path):
    traj, preds = arm
    (plain,) = record_rollouts(tmp_path / "plain", traj, preds, indices=[0])
    assert not any(e.endswith("/frames") for e in _chunks(plain))
    (framed,) = record_rollouts(tmp_path / "framed", traj, preds, indices=[0], frames=True)
    chunks = _chunks(framed)
    assert _temporal_entities(chunks) == set(rollout_entity_paths(preds, n_u=3, frames=True))
    rb, vec = _column(chunks["/world/truth/frames"], "Arrows3D:vectors")
    _, org = _column(chunks["/world/truth/frames"], "Arrows3D:origins")
    assert rb.num_rows == T
    R = traj.layout.rotations(traj.x[0])  # (T, 6, 3, 3), columns = body axes
    expected = 0.015 * np.swapaxes(R, -1, -2).reshape(T, 18, 3)
    np.testing.assert_allclose(_vectors_per_row(vec, 18), expected, atol=1e-7)
    np.testing.assert_allclose(_vectors_per_row(org, 18),
                               np.repeat(traj.layout.positions(traj.x[0]), 3, axis=1), atol=1e-7)
    assert framed.stat().st_size > plain.stat().st_size


def test_state_trajectories_of_a_2d_plant(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(40) * 0.02
    x = np.stack([np.stack([np.sin(t + a), np.cos(t + a)], axis=-1) for a in rng.uniform(0, 3, 2)])
    u = rng.normal(size=(2, 40, 1))
    traj = Trajectories(x, u, 0.02, StateLayout.flat(2, ("phi", "phidot")))
    pred = x * 1.01
    pred[0, 30:] = np.nan
    paths = record_state_trajectories(tmp_path, traj, {"koopman": pred}, names=["run_a", "run_b"])
    assert [RrdReader(p).recordings()[0].recording_id for p in paths] == ["run_a", "run_b"]
    assert _blueprint_views(paths[0]) == {
        ("2D", "/phase", "$origin/**"),
        ("TimeSeries", "/states", "$origin/*/phi"),
        ("TimeSeries", "/states", "$origin/*/phidot"),
        ("TimeSeries", "/inputs", "$origin/**"),
    }
    chunks = _chunks(paths[0])
    assert _temporal_entities(chunks) == set(state_entity_paths(["koopman"], ["phi", "phidot"], n_u=1))
    steps, secs, phi = _scalars(chunks["/states/koopman/phi"])
    np.testing.assert_array_equal(phi, pred[0, :30, 0])
    np.testing.assert_allclose(secs, t[:30], atol=1e-9)
    rb, pos = _column(chunks["/phase/truth/state"], "Points2D:positions")
    assert rb.num_rows == 40
    np.testing.assert_array_equal(_vectors_per_row_2d(pos), x[0].astype(np.float32))
    _, path = _column(chunks["/phase/koopman/path"], "LineStrips2D:strips")
    assert np.diff(path.flatten().offsets.to_numpy()).tolist() == [30]


def test_state_recording_of_the_van_der_pol_plant(tmp_path):
    """A real benchmark plant and a fitted predictor, the ground truth given as plain arrays."""
    from fmu_models.van_der_pol import VanDerPol

    plant = VanDerPol()
    rng = np.random.default_rng(1)
    u = rng.uniform(-0.5, 0.5, size=(4, 40, 1))
    x = plant.simulate_batch(u, rng.uniform(-1.5, 1.5, size=(4, 2)))
    train = Trajectories(x[:3], u[:3], plant.dt)
    pred = rollout_trajectories(make_predictor("residual").fit(trajectories=train), Trajectories(x[3:], u[3:], plant.dt))
    (path,) = record_state_trajectories(tmp_path, (x[3:], u[3:]), {"residual": pred}, dt=plant.dt,
                                        state_names=plant.state_names, names=["vdp"])
    chunks = _chunks(path)
    assert _temporal_entities(chunks) == set(state_entity_paths(["residual"], plant.state_names, n_u=1))
    n_ok = int(np.isfinite(pred[0]).all(axis=1).sum())
    steps, secs, x2 = _scalars(chunks["/states/residual/x2"])
    np.testing.assert_array_equal(steps, np.arange(n_ok))
    np.testing.assert_array_equal(x2, pred[0, :n_ok, 1])
    np.testing.assert_allclose(secs, np.arange(n_ok) * plant.dt, atol=1e-9)
    rb, pos = _column(chunks["/phase/truth/state"], "Points2D:positions")
    np.testing.assert_array_equal(_vectors_per_row_2d(pos), x[3].astype(np.float32))


def _vectors_per_row_2d(col: pa.Array) -> np.ndarray:
    assert (np.diff(col.offsets.to_numpy()) == 1).all()
    return np.asarray(col.flatten().flatten().to_numpy(zero_copy_only=False)).reshape(len(col), 2)


def test_viewer_only_when_asked_and_without_analytics(arm, tmp_path, monkeypatch):
    """No process is started by default; spawn / serve start ``rerun`` on the written files with
    CI set (analytics off), serve bound to 127.0.0.1. Popen is replaced: no viewer really starts."""
    import anchortools.io.recording as recording

    started = []
    monkeypatch.setattr(recording.subprocess, "Popen", lambda argv, env: started.append((argv, env)))
    monkeypatch.delenv("CI")
    traj, preds = arm
    paths = record_rollouts(tmp_path / "a", traj, preds, indices=[0, 1])
    assert started == []
    record_rollouts(tmp_path / "b", traj, preds, indices=[0], spawn=True)
    record_state_trajectories(tmp_path / "c", (traj.x[:, :, :2], traj.u), {}, serve=True)
    (spawn_argv, spawn_env), (serve_argv, serve_env) = started
    assert spawn_argv == [sys.executable, "-m", "rerun", str(tmp_path / "b" / "traj_00.rrd")]
    assert serve_argv[-3:] == ["--serve-web", "--bind", "127.0.0.1"] and len(serve_argv) == 3 + 3 + 3
    assert spawn_env["CI"] == serve_env["CI"] == "1" and "CI" not in os.environ


# ---------------------------------------------------------------------------- errors
def test_misaligned_predictions_and_bad_arguments_are_named(arm, tmp_path):
    traj, preds = arm
    with pytest.raises(RecordingError, match=r"predictions\['bad'\] has shape \(3, 24, 144\)"):
        record_rollouts(tmp_path, traj, {"bad": traj.x[:, 1:]})
    with pytest.raises(RecordingError, match="reserved for the ground truth"):
        record_rollouts(tmp_path, traj, {"truth": traj.x})
    with pytest.raises(RecordingError, match="out of range"):
        record_rollouts(tmp_path, traj, preds, indices=[5])
    with pytest.raises(RecordingError, match="no positions 'p'"):
        record_rollouts(tmp_path, Trajectories(traj.x, traj.u, DT), {})
    with pytest.raises(RecordingError, match=r"ground truth trajectories \[1\] hold NaN"):
        record_rollouts(tmp_path, (preds["drifty"], traj.u), {}, layout=traj.layout)
    with pytest.raises(RecordingError, match="a Trajectories or a pair"):
        record_rollouts(tmp_path, traj.x, preds)
    with pytest.raises(RecordingError, match="not both"):
        record_rollouts(tmp_path, traj, preds, spawn=True, serve=True)
    assert list(tmp_path.iterdir()) == []  # nothing written, no viewer started


def test_options_are_checked_and_the_up_axis_is_stored(arm, tmp_path):
    from anchortools.io.recording import RecordingOptions

    with pytest.raises(ValueError, match="up_axis must be one of"):
        RecordingOptions(up_axis="up")
    with pytest.raises(ValueError, match="backbone_radius must be a positive length"):
        RecordingOptions(backbone_radius=-1.0)
    traj, preds = arm
    (path,) = record_rollouts(tmp_path, traj, {}, indices=[0], options=RecordingOptions(up_axis="+z"))
    _, col = _column(_chunks(path)["/world"], "ViewCoordinates:xyz")
    assert col.to_pylist() == [[[3, 5, 1]]]  # one row, one value: (Right, Forward, Up), z up


def test_unwritable_output_folder_is_a_clear_error(arm, tmp_path):
    traj, preds = arm
    a_file = tmp_path / "taken"
    a_file.write_text("")
    with pytest.raises(RecordingError, match="exists and is not a directory"):
        record_rollouts(a_file, traj, preds)
    with pytest.raises(RecordingError, match="is not writable"):
        record_rollouts(a_file / "sub", traj, preds)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="permission bits do not bind root")
def test_read_only_output_folder_is_a_clear_error(arm, tmp_path):
    traj, preds = arm
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(RecordingError, match="is not writable"):
            record_rollouts(ro, traj, preds)
    finally:
        ro.chmod(0o700)


# ---------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    """A small data set written with the anchortools writers, and two fitted predictor files."""
    from anchortools.studies.synthetic import make_synthetic_dataset

    root = tmp_path_factory.mktemp("tiny")
    equilibria, train, test = make_synthetic_dataset(n_equilibria=60, n_train=3, n_test=3, n_steps=20, seed=1)
    data = root / "data"
    data.mkdir()
    attrs = {"layout": test.layout.to_dict(), "generation": "tiny"}
    write_equilibria_file(data / FILE_D2, equilibria.u, equilibria.x, attrs)
    write_trajectories_file(data / FILE_TRAIN, train.x, train.u, train.dt, attrs)
    write_trajectories_file(data / FILE_TEST, test.x, test.u, test.dt, attrs)
    models = []
    for name in ("hybrid", "residual"):
        path = root / f"{name}.npz"
        save_predictor(make_predictor(name).fit(train, equilibria), path)
        models.append(path)
    return data, models, test, attrs


def test_cli_records_the_test_rollouts(tiny_dataset, tmp_path):
    from anchortools import load_predictor

    data, models, test, _ = tiny_dataset
    out = tmp_path / "rrd"
    proc = subprocess.run(
        [sys.executable, "-m", "anchortools", "record", "--data", str(data), "--model", *map(str, models),
         "--out", str(out), "--traj", "0", "2"],
        capture_output=True, text=True, timeout=120, env=rerun_env(),
    )
    assert proc.returncode == 0, proc.stderr
    assert "recorded 2 trajectories x (2 predictors + truth)" in proc.stdout
    assert sorted(p.name for p in out.iterdir()) == ["traj_00.rrd", "traj_02.rrd"]
    sub = test.subset([0, 2])
    expected = {m.stem: rollout_trajectories(load_predictor(m), sub) for m in models}
    for k, name in enumerate(["traj_00", "traj_02"]):
        path = out / f"{name}.rrd"
        assert RrdReader(path).recordings()[0].recording_id == name
        chunks = _chunks(path)
        assert _temporal_entities(chunks) == set(rollout_entity_paths(expected, n_u=test.n_u))
        for stem, x_pred in expected.items():
            rb, col = _column(chunks[f"/world/{stem}/backbone"], "LineStrips3D:strips")
            assert rb.num_rows == test.n_steps
            np.testing.assert_array_equal(_points_per_row(col, 6), test.layout.positions(x_pred[k]).astype(np.float32))
        props = _properties(path)
        assert '"preset": "hybrid"' in props["predictors"]["hybrid"]
        assert props["dataset"]["path"] == str(data)


def test_cli_records_a_flat_state_data_set(linear_data, tmp_path):
    """A data set without backbone positions (flat layout) gets state series and phase portraits."""
    equilibria, train = linear_data
    data = tmp_path / "data"
    data.mkdir()
    attrs = {"layout": train.layout.to_dict(), "generation": "flat"}
    write_equilibria_file(data / FILE_D2, equilibria.u, equilibria.x, attrs)
    write_trajectories_file(data / FILE_TRAIN, train.x[:6], train.u[:6], train.dt, attrs)
    write_trajectories_file(data / FILE_TEST, train.x[6:], train.u[6:], train.dt, attrs)
    model = tmp_path / "hybrid.npz"
    save_predictor(make_predictor("hybrid").fit(train.subset(slice(0, 6)), equilibria), model)
    proc = subprocess.run([sys.executable, "-m", "anchortools", "record", "--data", str(data), "--model", str(model),
                           "--out", str(tmp_path / "rrd")], capture_output=True, text=True, timeout=120, env=rerun_env())
    assert proc.returncode == 0, proc.stderr
    paths = sorted((tmp_path / "rrd").iterdir())
    assert [p.name for p in paths] == ["traj_00.rrd", "traj_01.rrd"]
    names = [f"x{d}" for d in range(6)]
    chunks = _chunks(paths[1])
    assert _temporal_entities(chunks) == set(state_entity_paths(["hybrid"], names, n_u=2))
    _, secs, x5 = _scalars(chunks["/states/truth/x5"])
    np.testing.assert_array_equal(x5, train.x[7, :, 5])
    np.testing.assert_allclose(secs, np.arange(train.n_steps) * train.dt, atol=1e-9)


def _run_cli(capsys, *argv) -> tuple[int, str]:
    rc = main(["record", *map(str, argv)])
    return rc, capsys.readouterr().err


def test_cli_errors_name_the_problem(tiny_dataset, linear_data, tmp_path, capsys):
    data, models, test, attrs = tiny_dataset
    out = tmp_path / "out"
    rc, err = _run_cli(capsys, "--data", data, "--model", tmp_path / "missing.npz", "--out", out)
    assert rc == 2 and "model file(s) not found" in err and "missing.npz" in err

    other = tmp_path / "other.npz"
    save_predictor(make_predictor("residual").fit(linear_data[1]), other)
    rc, err = _run_cli(capsys, "--data", data, "--model", other, "--out", out)
    assert rc == 2 and "fitted for n_x=6, n_u=2" in err and "n_x=144, n_u=3" in err

    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a predictor")
    rc, err = _run_cli(capsys, "--data", data, "--model", junk, "--out", out)
    assert rc == 2 and "cannot load model file" in err and "junk.npz" in err

    no_test = tmp_path / "no_test"
    no_test.mkdir()
    for name in (FILE_D2, FILE_TRAIN):
        (no_test / name).write_bytes((data / name).read_bytes())
    rc, err = _run_cli(capsys, "--data", no_test, "--model", models[0], "--out", out)
    assert rc == 2 and "has no test trajectories" in err and FILE_TEST in err

    write_trajectories_file(no_test / FILE_TEST, np.zeros((0, 20, test.n_x)), np.zeros((0, 20, test.n_u)), test.dt, attrs)
    rc, err = _run_cli(capsys, "--data", no_test, "--model", models[0], "--out", out)
    assert rc == 2 and "has no test trajectories" in err and "holds 0" in err

    taken = tmp_path / "taken"
    taken.write_text("")
    rc, err = _run_cli(capsys, "--data", data, "--model", models[0], "--out", taken / "rrd")
    assert rc == 2 and "is not writable" in err

    rc, err = _run_cli(capsys, "--data", data, "--model", models[0], "--out", out, "--traj", "7")
    assert rc == 2 and "out of range" in err
    assert not out.exists()
