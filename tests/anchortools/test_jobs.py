"""The one job skeleton (:mod:`anchortools.data.jobs`): generation and CSV import killed with
SIGKILL mid-job and resumed (nothing finished recomputed, the files bit for bit those of an
uninterrupted run; ``learn``'s own is ``test_learn.test_a_killed_learn_resumes_with_nothing_recomputed``),
plants built once per worker per job and closed at its end (this process, the job's pool,
dask workers), the Counts layout, and the time limits."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from anchortools import generate_dataset
from anchortools.data.csv_import import import_csv
from anchortools.data.dataset_files import Counts
from anchortools.data.generation import GenerationPreset, PlantSpec
from anchortools.data.jobs import JobTimeoutError, TimeLimits, call_with_limits

HERE = Path(__file__).resolve().parent
FILES = ("D2_dataset.h5", "D1_train.h5", "D1_test.h5")
TINY = GenerationPreset("tiny", n_equilibria=12, n_train=2, n_test=2, n_steps=10, equilibria_per_task=4)
N_TASKS = 3 + 2 + 2


def _env(**extra) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), str(HERE.parent), *[p for p in sys.path if p]])
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _log(path: Path) -> list[list[str]]:
    return [line.split() for line in path.read_text().splitlines()] if path.exists() else []


# ---------------------------------------------------------------------------- kill and resume
_GENERATE = textwrap.dedent('''
    import os, signal, sys
    import anchortools.data.generation as G
    preset = G.GenerationPreset("tiny", n_equilibria=12, n_train=2, n_test=2, n_steps=10, equilibria_per_task=4)
    kill_at, run_task, calls = int(sys.argv[2]), G._run_task, []

    def killed_at(plant, task):
        if len(calls) == kill_at:  # the first kill_at parts are written: die without any clean-up
            os.kill(os.getpid(), signal.SIGKILL)
        calls.append(task.part_name)
        return run_task(plant, task)

    G._run_task = killed_at
    G.generate_dataset(sys.argv[1], preset, plant_factory=G.PlantSpec("_toy_plant:ToyPlant"), workers=1, seed=3,
                       progress=False)
''')


def test_a_killed_generation_resumes_with_nothing_recomputed(tmp_path, monkeypatch):
    script = tmp_path / "gen.py"
    script.write_text(_GENERATE)
    out, log = tmp_path / "killed", tmp_path / "log"
    proc = subprocess.run([sys.executable, str(script), str(out), "4"], env=_env(), capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    finished = {p.name: p.stat().st_mtime_ns for p in (out / ".parts").glob("*.npz")}
    assert len(finished) == 4

    monkeypatch.setenv("TOY_PLANT_LOG", str(log))  # read by the plant, not part of its description
    spec = PlantSpec("_toy_plant:ToyPlant")
    report = generate_dataset(out, TINY, plant_factory=spec, workers=1, seed=3, progress=False, keep_parts=True)
    assert (report.n_reused, report.n_computed) == (4, N_TASKS - 4)
    for name, stamp in finished.items():  # finished parts were neither recomputed nor rewritten
        assert (out / ".parts" / name).stat().st_mtime_ns == stamp
    # done before the kill: the 3 D2 chunks and train 0; left: train 1, test 0 and 1
    calls = Counter(what for _, what, _ in _log(log))
    assert (calls["equilibrium"], calls["simulate"]) == (0, 3)
    ref = tmp_path / "ref"
    generate_dataset(ref, TINY, plant_factory=spec, workers=1, seed=3, progress=False)
    assert all((out / n).read_bytes() == (ref / n).read_bytes() for n in FILES)


_IMPORT = textwrap.dedent('''
    import os, signal, sys
    import anchortools.data.csv_import as C
    read, calls = C.read_recording, []

    def killed_at(path, *args, **kw):
        if len(calls) == 2:  # two files read and stored: die without any clean-up
            os.kill(os.getpid(), signal.SIGKILL)
        calls.append(path)
        return read(path, *args, **kw)

    C.read_recording = killed_at
    C.import_csv(sys.argv[2:], sys.argv[1], target="train", time="t", inputs=["pwm"], states=["theta"], window=0.5)
''')


def _csvs(tmp_path, n=3) -> list[Path]:
    paths = []
    for k in range(n):
        t = np.arange(0, 2.0, 0.01)
        rows = ["t,pwm,theta"] + [f"{float(ti)!r},{float(ti > 0.5 + 0.1 * k)!r},{float(np.sin(3 * ti + k))!r}"
                                  for ti in t]
        paths.append(tmp_path / f"run{k}.csv")
        paths[-1].write_text("\n".join(rows) + "\n")
    return paths


def test_a_killed_import_resumes_with_nothing_recomputed(tmp_path, monkeypatch):
    files = _csvs(tmp_path)
    script = tmp_path / "imp.py"
    script.write_text(_IMPORT)
    out = tmp_path / "killed"
    proc = subprocess.run([sys.executable, str(script), str(out), *map(str, files)], env=_env(), capture_output=True,
                          text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    parts = out / ".parts-import-train"
    finished = {p.name: p.stat().st_mtime_ns for p in parts.glob("*.npz")}
    assert sorted(finished) == ["csv_00000.npz", "csv_00001.npz"] and not (out / "D1_train.h5").exists()

    import anchortools.data.csv_import as C

    read, calls = C.read_recording, []

    def counted(path, *args, **kw):
        calls.append(Path(path).name)
        return read(path, *args, **kw)

    monkeypatch.setattr(C, "read_recording", counted)
    kw = {"target": "train", "time": "t", "inputs": ["pwm"], "states": ["theta"], "window": 0.5}
    res = import_csv(files, out, **kw)
    assert calls == ["run2.csv"]  # only the file not read before the kill
    assert res.n_added == 3 * 4 and not parts.exists()
    again = import_csv(files, out, **kw)  # the same import again: recognised as done, nothing read
    assert calls == ["run2.csv"] and again.n_total == res.n_total
    ref = tmp_path / "ref"
    import_csv(files, ref, **kw)
    assert (out / "D1_train.h5").read_bytes() == (ref / "D1_train.h5").read_bytes()


# ---------------------------------------------------------------------------- plants of one job
def test_plants_are_built_once_per_worker_and_closed_at_the_end_of_the_job(tmp_path, monkeypatch):
    log = tmp_path / "log"
    monkeypatch.setenv("TOY_PLANT_LOG", str(log))
    for workers in (1, 2):
        log.unlink(missing_ok=True)
        generate_dataset(tmp_path / f"w{workers}", TINY, plant_factory=PlantSpec("_toy_plant:ToyPlant"),
                         workers=workers, seed=3, progress=False)
        built = Counter(pid for pid, what, _ in _log(log) if what == "build")
        closed = Counter(pid for pid, what, _ in _log(log) if what == "close")
        assert set(built.values()) == {1} and closed == built, (workers, built, closed)
        # this process (the description), and each worker that got a task
        assert len(built) == 1 if workers == 1 else 2 <= len(built) <= 3


def test_dask_workers_build_the_plant_once_per_job_and_close_it(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    log = tmp_path / "log"
    monkeypatch.setenv("TOY_PLANT_LOG", str(log))
    monkeypatch.setenv("PYTHONPATH", _env()["PYTHONPATH"])  # the dask workers import _toy_plant
    with distributed.Client(processes=True, n_workers=2, threads_per_worker=1, dashboard_address=None) as client:
        workers = set(client.run(os.getpid).values())
        generate_dataset(tmp_path / "d", TINY, plant_factory=PlantSpec("_toy_plant:ToyPlant"),
                         executor=client.get_executor(), seed=3, progress=False)
        lines = _log(log)
    built = Counter(int(pid) for pid, what, _ in lines if what == "build")
    closed = Counter(int(pid) for pid, what, _ in lines if what == "close")
    assert set(built) - {os.getpid()} and set(built) - {os.getpid()} <= workers, built
    assert set(built.values()) == {1}, built  # once per worker (and once here, for the description)
    assert closed == built  # closed at the job's end, in the workers too


# ---------------------------------------------------------------------------- counts, limits
def test_counts_layout_and_old_files():
    c = Counts.from_reasons(["", "not converged", "", "not converged", "boom"], errors=["boom"])
    assert c.to_dict() == {"n_total": 5, "n_used": 2, "n_excluded": 3, "excluded": [1, 3, 4],
                           "reasons": {"not converged": 2, "boom": 1}, "errors": ["boom"]}
    assert Counts.from_dict(c.to_dict()) == c
    old_import = Counts.from_dict({"n_total": 4, "imports": [{"rows_read": 9}]})
    assert (old_import.n_used, old_import.n_excluded, old_import.details) == (4, 0, {"imports": [{"rows_read": 9}]})


def _hung():
    return [("slow.fmu", "fmi2DoStep", 5.0)]


def test_a_call_over_its_limit_is_one_line_and_abandoned():
    with pytest.raises(RuntimeError, match=r"^slow.fmu: fmi2DoStep did not return within 0.1 s \(running for 5 s\)"):
        call_with_limits(lambda: time.sleep(30), TimeLimits(step=0.1, probe=_hung))
    with pytest.raises(JobTimeoutError, match="within the time limit of 0.1 s"):
        call_with_limits(lambda: time.sleep(30), TimeLimits(total=0.1))
    assert call_with_limits(lambda: 7, TimeLimits(step=0.1, total=5, probe=list)) == 7


_TOTAL_LIMIT = '''
import sys, time
import numpy as np
from anchortools.data.jobs import JobTimeoutError, Task, TimeLimits, run_tasks


def task_fn(plant, task):
    time.sleep(0.05 if task.index < 4 else 60)  # four quick tasks, then two that outlast the limit
    return task.index


if __name__ == "__main__":
    done = []
    tasks = [Task("t", i, np.zeros(0)) for i in range(6)]
    try:
        run_tasks(tasks, task_fn, None, handle=lambda t, r: done.append(r), workers=2,
                  limits=TimeLimits(total=float(sys.argv[1]), given_total=8.0, what="test job"))
    except JobTimeoutError as exc:
        print(len(done), exc)
'''


def test_the_total_limit_in_workers_counts_the_finished_tasks(tmp_path):
    """Two workers, a total limit the last two tasks outlast: the one line counts the tasks the
    parent kept (its workers' watchdogs cannot know them) and names the limit as it was given."""
    script = tmp_path / "total.py"
    script.write_text(_TOTAL_LIMIT)
    res = subprocess.run([sys.executable, str(script), "3.0"], capture_output=True, text=True, timeout=120, env=_env())
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == ("4 the test job did not finish within the time limit of 8 s "
                                  "(4 of the 6 tasks of this run done and kept: rerun to resume)")


_ORPHAN = '''
import os, sys, time
import numpy as np
from anchortools.data.jobs import Task, run_tasks
from fmu_models.packaging.extraction import process_folder


def task_fn(plant, task):
    print(process_folder(), flush=True)  # a worker's folder of extracted FMUs
    time.sleep(60)


if __name__ == "__main__":
    print(process_folder(), flush=True)
    run_tasks([Task("t", i, np.zeros(0)) for i in range(2)], task_fn, None, handle=lambda t, r: None, workers=2)
'''


def test_workers_of_a_killed_parent_remove_their_folders(tmp_path):
    """SIGKILL of the parent: it cannot clean up, but its workers notice within a second, remove
    their extracted-FMU folders and end (the parent's own folder goes with the next run's
    stale-folder sweep)."""
    script = tmp_path / "orphan.py"
    script.write_text(_ORPHAN)
    env = _env(TMPDIR=str(tmp_path))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env)
    folders = [Path(proc.stdout.readline().strip()) for _ in range(3)]
    assert len(set(folders)) == 3 and all(f.is_dir() for f in folders)
    proc.kill()
    proc.wait()
    for _ in range(100):
        if not any(f.exists() for f in folders[1:]):
            break
        time.sleep(0.1)
    assert [f.exists() for f in folders] == [True, False, False]
