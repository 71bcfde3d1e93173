"""Data-set generation with a cheap stand-in plant: exclusion counting, determinism across
workers and executors, refusal to mix parameters, a real SIGKILL-and-resume run, and the CLI."""

import functools
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from _toy_plant import ToyPlant
from anchortools import generate_dataset, load_dataset
from anchortools.data.generation import PRESETS, GenerationPreset, PlantSpec, task_seed
from anchortools.data.inputs import OOD, TRAIN, WaveformDistribution, sample_constant_inputs

HERE = Path(__file__).resolve().parent
FILES = ("D2_dataset.h5", "D1_train.h5", "D1_test.h5")
TINY = GenerationPreset("tiny", n_equilibria=30, n_train=3, n_test=2, n_steps=20, equilibria_per_task=5)
N_TASKS = 6 + 3 + 2
FAIL_EQ, FAIL_SIM = 0.015, 0.0195
FAILING = PlantSpec("_toy_plant:ToyPlant", {"fail_equilibrium_above": FAIL_EQ, "fail_simulation_above": FAIL_SIM})
SEED = 5


def _bytes(d: Path) -> dict:
    return {n: (d / n).read_bytes() for n in FILES}


def _env(**extra) -> dict:
    env = dict(os.environ)
    # _toy_plant (here) steps through conftest.LinearPlant (in tests/)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), str(HERE.parent), env.get("PYTHONPATH", "")])
    env.update({k: str(v) for k, v in extra.items()})
    return env


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted single-process generation of TINY with the failing toy plant."""
    out = tmp_path_factory.mktemp("reference")
    report = generate_dataset(out, TINY, plant_factory=FAILING, workers=1, seed=SEED, progress=False)
    return out, report


def test_toy_equilibrium_is_the_fixed_point_of_its_sampled_dynamics():
    plant = ToyPlant()
    u = np.array([0.01, -0.02, 0.005])
    np.testing.assert_allclose(plant.discrete.M @ u, plant.equilibrium(u).x, atol=1e-12)
    sim = plant.simulate(np.tile(u, (5, 1)))
    np.testing.assert_allclose(sim.x, np.tile(plant.equilibrium(u).x, (5, 1)), atol=1e-12)


def test_presets():
    p = PRESETS["paper"]
    assert (p.n_equilibria, p.n_train, p.n_test, p.n_steps, p.dt) == (4520, 30, 20, 200, 0.03)
    assert p.train_inputs == TRAIN and p.test_inputs == OOD
    q = PRESETS["quick"]
    assert q.n_equilibria < p.n_equilibria and q.n_train < p.n_train and q.n_steps <= p.n_steps
    ss = np.random.SeedSequence(7).spawn(3)[2].spawn(4)[3]
    np.testing.assert_array_equal(task_seed(7, "test", 3).generate_state(4), ss.generate_state(4))


def test_failures_are_excluded_counted_and_printed(tmp_path, reference, capsys):
    out, report = reference
    u2 = np.stack([sample_constant_inputs(np.random.default_rng(task_seed(SEED, "d2", j)), 1)[0] for j in range(30)])
    bad_eq = np.flatnonzero(u2[:, 0] > FAIL_EQ)
    assert 0 < bad_eq.size < 30
    ds = load_dataset(out)
    np.testing.assert_array_equal(ds.equilibria.excluded, bad_eq)
    assert ds.equilibria.count_text() == f"{30 - bad_eq.size}/30"
    np.testing.assert_array_equal(ds.equilibria.x[:, :3], 10.0 * np.delete(u2, bad_eq, axis=0))
    with h5py.File(out / "D2_dataset.h5", "r") as f:
        x = f["D2_states"][()]
        np.testing.assert_array_equal(f["D2_inputs"][()], u2)  # inputs of failed samples are kept
    # The toy returns a finite state with converged=False; it must be stored as NaN.
    assert np.isnan(x[bad_eq]).all() and np.isfinite(np.delete(x, bad_eq, axis=0)).all()

    for kind, dist, n, part in (("train", TRAIN, 3, ds.train), ("test", OOD, 2, ds.test)):
        u = np.stack([dist.sample_inputs(np.random.default_rng(task_seed(SEED, kind, i)), 20, 0.03)[0]
                      for i in range(n)])
        bad = [i for i in range(n) if (u[i, :, 0] > FAIL_SIM).any()]
        assert part.excluded == tuple(bad) and part.n_total == n
        name = f"D1_{kind}.h5"
        with h5py.File(out / name, "r") as f:
            np.testing.assert_array_equal(f["D1_inputs"][()], u)
            c = json.loads(f.attrs["counts"])
        assert c["n_excluded"] == len(bad) and c["excluded"] == bad
        assert report.counts[name]["n_excluded"] == len(bad)

    counts = ds.metadata["counts"]["D2_dataset.h5"]
    assert counts["n_excluded"] == counts["n_not_converged"] == bad_eq.size
    assert counts["reasons"] == {"not converged": int(bad_eq.size)}
    md = ds.metadata
    assert md["seeds"]["master"] == SEED and "SeedSequence" in md["seeds"]["derivation"]
    assert md["parameters"]["preset"]["name"] == "tiny"
    assert md["parameters"]["preset"]["test_inputs"] == OOD.to_dict()
    assert md["plant"]["name"] == "toy-oscillator" and md["plant"]["param_vector"] == [2.4, 0.08, 10.0]
    assert {"python", "numpy", "h5py", "anchortools"} <= set(md["versions"])
    assert md["layout"]["n_x"] == 6

    # The counts are printed with the progress output.
    generate_dataset(tmp_path, TINY, plant_factory=FAILING, workers=1, seed=SEED, progress=True)
    printed = capsys.readouterr().out
    assert f"D2_dataset.h5: {30 - bad_eq.size}/30 equilibria converged, {bad_eq.size} excluded" in printed
    assert _bytes(tmp_path) == _bytes(out)


def test_solver_errors_are_counted(tmp_path):
    spec = PlantSpec("_toy_plant:ToyPlant", {"raise_equilibrium_above": 0.02})
    report = generate_dataset(tmp_path, TINY, plant_factory=spec, workers=1, seed=SEED, progress=False)
    c = report.counts["D2_dataset.h5"]
    assert c["n_excluded"] == c["reasons"]["RuntimeError"] > 0
    assert "toy solver blew up" in c["errors"][0]
    assert load_dataset(tmp_path).equilibria.n_excluded == c["n_excluded"]


def test_worker_count_does_not_change_the_data(tmp_path, reference):
    out, _ = reference
    report = generate_dataset(tmp_path, TINY, plant_factory=FAILING, workers=2, seed=SEED, progress=False)
    assert report.n_computed == N_TASKS
    assert _bytes(tmp_path) == _bytes(out)


def test_dask_distributed_executor(tmp_path, reference):
    distributed = pytest.importorskip("distributed")
    out, _ = reference
    with distributed.Client(processes=True, n_workers=1, threads_per_worker=2, dashboard_address=None) as client:
        generate_dataset(tmp_path, TINY, plant_factory=FAILING, executor=client.get_executor(), seed=SEED,
                         progress=False)
    assert _bytes(tmp_path) == _bytes(out)


def test_refuses_to_mix_parameters_and_resumes_partial_runs(tmp_path, reference):
    out, _ = reference
    generate_dataset(tmp_path, TINY, plant_factory=FAILING, workers=1, seed=SEED, progress=False, keep_parts=True)
    again = generate_dataset(tmp_path, TINY, plant_factory=FAILING, workers=1, seed=SEED, progress=False)
    assert again.already_complete and again.n_computed == 0
    assert not (tmp_path / ".parts").exists()  # removed once complete
    with pytest.raises(ValueError, match="seed: stored 5, requested 6"):
        generate_dataset(tmp_path, TINY, plant_factory=FAILING, workers=1, seed=6, progress=False)

    # An unfinished run (parts without final files) with one part missing.
    other = tmp_path / "partial"
    generate_dataset(other, TINY, plant_factory=FAILING, workers=1, seed=SEED, progress=False, keep_parts=True)
    for name in FILES:
        (other / name).unlink()
    (other / ".parts" / "train_00001.npz").unlink()
    with pytest.raises(ValueError, match="n_steps: stored 20, requested 21"):
        generate_dataset(other, GenerationPreset("tiny", 30, 3, 2, 21, equilibria_per_task=5),
                         plant_factory=FAILING, workers=1, seed=SEED, progress=False)
    with pytest.raises(ValueError, match="different parameters.*fail_equilibrium_above"):
        generate_dataset(other, TINY, plant_factory=PlantSpec("_toy_plant:ToyPlant"), workers=1, seed=SEED,
                         progress=False)
    report = generate_dataset(other, TINY, plant_factory=FAILING, workers=1, seed=SEED, progress=False)
    assert (report.n_reused, report.n_computed) == (N_TASKS - 1, 1)
    assert _bytes(other) == _bytes(out)


def test_corrupt_part_and_stale_temporaries(tmp_path, reference):
    out, _ = reference
    generate_dataset(tmp_path, TINY, plant_factory=FAILING, workers=1, seed=SEED, progress=False, keep_parts=True)
    for name in FILES:
        (tmp_path / name).unlink()
    part = tmp_path / ".parts" / "d2_00002.npz"
    part.write_bytes(part.read_bytes()[:100])  # damaged on disk
    (tmp_path / ".parts" / ".d2_00003.npz.tmp-999").write_bytes(b"half a part")
    (tmp_path / ".D2_dataset.h5.tmp-999").write_bytes(b"half a file")
    with pytest.warns(UserWarning, match="unreadable part"):
        report = generate_dataset(tmp_path, TINY, plant_factory=FAILING, workers=1, seed=SEED, progress=False)
    assert report.n_computed == 1
    assert _bytes(tmp_path) == _bytes(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(FILES)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="dt = 0.02 s"):
        generate_dataset(tmp_path, TINY, plant_factory=functools.partial(ToyPlant, dt=0.02), workers=1, progress=False)
    two = WaveformDistribution(amplitude=(0.01, 0.02), frequency=(0.5, 1.0), n_u=2)
    preset = GenerationPreset("two", 5, 1, 1, 5, train_inputs=two, test_inputs=two)
    with pytest.raises(ValueError, match="n_u = 3"):
        generate_dataset(tmp_path, preset, plant_factory=ToyPlant, workers=1, progress=False)
    with pytest.raises(ValueError, match="unknown preset"):
        generate_dataset(tmp_path, "huge", plant_factory=ToyPlant)
    with pytest.raises(ValueError, match="seed"):
        generate_dataset(tmp_path, TINY, plant_factory=ToyPlant, seed=-1)
    with pytest.raises(ValueError, match="n_steps"):
        GenerationPreset("bad", 5, 1, 1, 1)


_SCRIPT = textwrap.dedent(
    """
    import json, sys
    from anchortools.data.generation import GenerationPreset, PlantSpec, generate_dataset
    preset = GenerationPreset("tiny", n_equilibria=30, n_train=3, n_test=2, n_steps=20, equilibria_per_task=5)
    spec = PlantSpec("_toy_plant:ToyPlant", {"fail_equilibrium_above": %r, "fail_simulation_above": %r})
    if __name__ == "__main__":
        r = generate_dataset(sys.argv[1], preset, plant_factory=spec, workers=int(sys.argv[2]), seed=%d,
                             progress=False, keep_parts=True)
        print(json.dumps({"reused": r.n_reused, "computed": r.n_computed}))
    """
) % (FAIL_EQ, FAIL_SIM, SEED)


def test_killed_and_resumed_generation_equals_an_uninterrupted_one(tmp_path, reference):
    ref, _ = reference
    script = tmp_path / "gen.py"
    script.write_text(_SCRIPT)
    out = tmp_path / "data"
    parts = out / ".parts"
    log1, log2 = tmp_path / "first.log", tmp_path / "second.log"
    proc = subprocess.Popen([sys.executable, str(script), str(out), "2"], env=_env(TOY_PLANT_DELAY=0.08,
                            TOY_PLANT_LOG=log1), start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if parts.is_dir() and len(list(parts.glob("*.npz"))) >= 4:
                break
            time.sleep(0.01)
        assert proc.poll() is None, f"generation ended before it could be killed: {proc.communicate()}"
        os.killpg(proc.pid, signal.SIGKILL)  # the generator and its worker processes
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    finished = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in parts.glob("*.npz")}
    assert 4 <= len(finished) < N_TASKS
    assert not any((out / n).exists() for n in FILES)  # nothing final (and nothing corrupt) yet

    res = subprocess.run([sys.executable, str(script), str(out), "1"], env=_env(TOY_PLANT_LOG=log2),
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    counts = json.loads(res.stdout.strip().splitlines()[-1])
    assert counts == {"reused": len(finished), "computed": N_TASKS - len(finished)}
    # Finished parts were neither recomputed nor rewritten.
    for name, stamp in finished.items():
        p = parts / name
        assert (p.stat().st_ino, p.stat().st_mtime_ns) == stamp
    u2 = np.stack([sample_constant_inputs(np.random.default_rng(task_seed(SEED, "d2", j)), 1)[0] for j in range(30)])
    reused_u = {repr(float(u2[5 * c + k, 0])) for c in range(6) if f"d2_{c:05d}.npz" in finished for k in range(5)}
    second = [line.split() for line in log2.read_text().splitlines()]
    assert not {u for _, what, u in second if what == "equilibrium"} & reused_u
    n_traj_left = sum(f"{k}_{i:05d}.npz" not in finished for k, n in (("train", 3), ("test", 2)) for i in range(n))
    assert sum(what == "simulate" for _, what, _ in second) == n_traj_left
    # Same files, byte for byte, as the uninterrupted run.
    assert _bytes(out) == _bytes(ref)
    assert load_dataset(out).equilibria.n_total == 30


# The real ``anchortools.cli.main``, restricted to the commands under test so that a broken or
# not-yet-written command module of another part of the CLI does not fail these tests.
_MAIN = ("import sys, anchortools.cli as c; c.COMMAND_MODULES = [m for m in c.COMMAND_MODULES "
         "if m in ('generate', 'data')]; sys.exit(c.main(sys.argv[1:]))")


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-c", _MAIN, *args], env=_env(), capture_output=True, text=True,
                          timeout=120, **kw)


def test_cli_registers_the_commands():
    from anchortools import cli

    assert {"generate", "data"} <= set(cli.COMMAND_MODULES)


def test_cli_generate_and_data_info(tmp_path):
    out = tmp_path / "q"
    res = _cli("generate", "--preset", "quick", "--out", str(out), "--workers", "1", "--seed", "2",
               "--plant", "_toy_plant:ToyPlant", "--no-progress")
    assert res.returncode == 0, res.stderr
    assert "D2_dataset.h5: 452/452 equilibria converged" in res.stdout
    assert "D1_test.h5: 4/4 trajectories finite" in res.stdout
    info = _cli("data", "info", str(out))
    assert info.returncode == 0, info.stderr
    for piece in ("D1_train.h5: D1_converged (6, 200)", "used 452/452 equilibria, excluded 0", "dt: 0.03 s",
                  "seeds: master 2", "plant parameters: freq=2.4", "versions: anchortools"):
        assert piece in info.stdout
    clash = _cli("generate", "--preset", "quick", "--out", str(out), "--workers", "1", "--seed", "3",
                 "--plant", "_toy_plant:ToyPlant", "--no-progress")
    assert clash.returncode == 2 and "different generation" in clash.stderr and "seed: stored 2" in clash.stderr
    missing = _cli("data", "info", str(tmp_path / "nothing"))
    assert missing.returncode == 2 and "not found" in missing.stderr


def test_cli_on_a_dask_scheduler(tmp_path, reference):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "d"
    # Scheduler and worker threads live in this process (loopback only); the CLI connects to it.
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        res = _cli("generate", "--out", str(out), "--dask", cluster.scheduler_address, "--no-progress",
                   "--plant", "_toy_plant:ToyPlant", "--seed", "4")
    assert res.returncode == 0, res.stderr
    assert "D2_dataset.h5: 452/452 equilibria converged" in res.stdout
    assert load_dataset(out).metadata["seeds"]["master"] == 4


@pytest.mark.slow
def test_small_generation_with_the_continuum_arm(tmp_path):
    """The real plant (first run may compile its C code): a small data set, 1 vs 2 workers."""
    pytest.importorskip("fmu_models.rod")
    preset = GenerationPreset("arm-small", n_equilibria=40, n_train=2, n_test=2, n_steps=30, equilibria_per_task=10)
    a = generate_dataset(tmp_path / "a", preset, workers=1, seed=1, progress=False)
    generate_dataset(tmp_path / "b", preset, workers=2, seed=1, progress=False)
    assert _bytes(tmp_path / "a") == _bytes(tmp_path / "b")
    ds = load_dataset(tmp_path / "a")
    assert ds.layout.n_x == 144 and list(ds.layout.fields) == ["p", "R", "n", "m", "q", "omega"]
    assert ds.metadata["plant"]["class"].endswith("ContinuumArm")
    assert a.counts["D2_dataset.h5"]["n_total"] == 40 and ds.train.n_steps == 30


def test_refuses_to_resume_after_the_plant_code_changed(tmp_path, monkeypatch):
    pkg = tmp_path / "src"
    pkg.mkdir()
    (pkg / "toy_copy.py").write_text((HERE / "_toy_plant.py").read_text())
    monkeypatch.syspath_prepend(str(pkg))
    spec = PlantSpec("toy_copy:ToyPlant")
    generate_dataset(tmp_path / "d", TINY, plant_factory=spec, workers=1, seed=SEED, progress=False, keep_parts=True)
    for name in FILES:
        (tmp_path / "d" / name).unlink()
    with open(pkg / "toy_copy.py", "a") as fh:
        fh.write("\n# a change to the simulator\n")
    with pytest.raises(ValueError, match="different parameters.*plant.source_sha256"):
        generate_dataset(tmp_path / "d", TINY, plant_factory=spec, workers=1, seed=SEED, progress=False)
