"""Every FMI status through every call of FMUSimulator / MESimulator / run_fmu (FMI 2 and 3), on
the strict test FMU (strict_fmu.c), which records any call the standard's state machine forbids:
no such call, no crash, no hang, a one-line error naming the FMU file, the call and the status,
and no extracted folder left (on success, on error, at a worker's exit, after a SIGKILL)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fmpy")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from strict_fmu import CRASH_ENV, TRACE_ENV, strict_fmu, trace_lines, violations  # noqa: E402

from fmu_models import PlantStepError  # noqa: E402
from fmu_models.packaging.cosim import FMUSimulator, run_fmu  # noqa: E402
from fmu_models.packaging.extraction import PREFIX, process_folder  # noqa: E402
from fmu_models.packaging.guard import FMUCallError, FMUFatalError, FMUTimeoutError  # noqa: E402
from fmu_models.packaging.me_simulator import MESimulator  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
LABEL = {1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}
X2 = 1.0 - np.exp(-0.2)  # x after two samples of 0.1 s at u = 1 from x = 0 (x' = -x + u)


@pytest.fixture
def trace(tmp_path, monkeypatch):
    path = tmp_path / "trace.txt"
    monkeypatch.setenv(TRACE_ENV, str(path))
    return path


def _calls(version: int, kind: str):
    """(FMI function without prefix, nth call, phase) of the lifecycle; phase: where it fails."""
    set_, get = ("SetReal", "GetReal") if version == 2 else ("SetFloat64", "GetFloat64")
    step = "DoStep" if kind == "cs" else ("GetDerivatives" if version == 2 else "GetContinuousStateDerivatives")
    calls = [("Instantiate", 1, "new")]
    if version == 2:
        calls.append(("SetupExperiment", 1, "reset"))
    calls += [("EnterInitializationMode", 1, "reset"), ("ExitInitializationMode", 1, "reset"),
              (set_, 1, "reset"), (get, 1, "reset"), (set_, 2, "step"), (get, 2, "step"), (step, 1, "step"),
              ("Terminate", 1, "close")]
    if kind == "me":
        calls += [("EnterContinuousTimeMode", 1, "reset"), ("CompletedIntegratorStep", 1, "step")]
    return calls


CASES = [(v, kind, call, nth, phase, status)
         for v in (2, 3) for kind in ("cs", "me") for call, nth, phase in _calls(v, kind)
         for status in ((1, 2, 3, 4) if call != "Instantiate" else (0,)) + ((5,) if (v, kind, call) == (2, "cs", "DoStep") else ())]


def _folders(fmu: Path) -> list[Path]:
    return [p for p in process_folder().iterdir() if p.name.startswith(fmu.stem)]


def _one_line(exc: BaseException, fmu: Path, call: str, status: int) -> str:
    msg = str(exc)
    assert "\n" not in msg and fmu.name in msg and call in msg, msg
    if status:
        assert f"{LABEL[status]} (status {status})" in msg, msg
    return msg


@pytest.mark.parametrize("v, kind, call, nth, phase, status", CASES,
                         ids=[f"fmi{c[0]}{c[1]}-{c[2]}{c[3]}-{LABEL.get(c[5], 'null')}" for c in CASES])
def test_every_status_of_every_call_follows_the_state_machine(tmp_path, trace, v, kind, call, nth, phase, status):
    fmu = strict_fmu(tmp_path, v, kind, fail=call, status=status, nth=nth)
    fname = f"fmi{v}{call}"
    cls = FMUSimulator if kind == "cs" else MESimulator
    if phase == "new":
        with pytest.raises(FMUCallError) as err:
            cls(fmu)
        _one_line(err.value, fmu, fname, 0)
        assert "returned NULL" in str(err.value)
        assert violations(trace) == [] and _folders(fmu) == []
        return
    sim = cls(fmu)
    folder = sim._dir
    failed = None
    try:
        assert sim.reset([1.0]) == pytest.approx([0.0])
        sim.step([1.0])
        x = sim.step([1.0])
    except Exception as exc:  # noqa: BLE001 - checked below
        failed = exc
    if status == 1 or phase == "close":
        assert failed is None, failed
        assert x == pytest.approx([X2], rel=1e-6)
    else:
        assert failed is not None, "the failure was not reported"
        msg = _one_line(failed, fmu, fname, status)
        if status == 4:
            assert type(failed) is FMUFatalError
        elif phase == "step":
            assert type(failed) is PlantStepError, msg
        else:
            assert type(failed) is FMUCallError, msg
        n_before = len(trace_lines(trace))
        if status == 4:  # nothing may be called any more, by this instance or a new one
            with pytest.raises(FMUFatalError) as err:
                sim.reset()
            assert "\n" not in str(err.value)
            with pytest.raises(FMUFatalError):
                sim.step([1.0])
            with pytest.raises(FMUFatalError, match="not instantiated"):
                cls(fmu)
            assert len(trace_lines(trace)) == n_before
        else:  # Discard, Error, Pending: reset() goes on
            assert sim.reset([1.0]) == pytest.approx([0.0])
            sim.step([1.0])
            assert sim.step([1.0]) == pytest.approx([X2], rel=1e-6)
    sim.close()
    sim.close()
    lines = trace_lines(trace)
    assert violations(trace) == [], lines
    if status == 4:
        fatal = next(i for i, line in enumerate(lines) if line.endswith("-> 4"))
        assert lines[fatal + 1:] == [], lines  # not even fmiNFreeInstance
    else:
        assert lines[-1].startswith(f"fmi{v}FreeInstance"), lines
    if status == 5:
        assert any(line.startswith("fmi2CancelStep StepInProgress -> 0") for line in lines), lines
    assert not folder.exists() and _folders(fmu) == []


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # FMPy's CVode callback
@pytest.mark.parametrize("v, kind, call, status", [
    (v, kind, call, status) for v in (2, 3) for kind in ("cs", "me")
    for call in (("DoStep",) if kind == "cs" else ("GetDerivatives" if v == 2 else "GetContinuousStateDerivatives",))
    + ("EnterInitializationMode",) for status in (2, 3, 4)])
def test_run_fmu_follows_the_state_machine_and_leaves_no_folder(tmp_path, trace, v, kind, call, status):
    fmu = strict_fmu(tmp_path, v, kind, fail=call, status=status)
    with pytest.raises((FMUCallError, RuntimeError)) as err:
        run_fmu(fmu, stop_time=1.0)
    msg = str(err.value)
    assert "\n" not in msg and fmu.name in msg, msg
    if not (status == 2 and v == 2 and call == "DoStep"):  # FMI 2: a discarded step ends the run early
        assert f"fmi{v}{call}" in msg and f"{LABEL[status]} (status {status})" in msg, msg
    assert violations(trace) == [], trace_lines(trace)
    assert _folders(fmu) == []
    ok = run_fmu(strict_fmu(tmp_path, v, kind, name=f"ok{v}{kind}"), stop_time=1.0)
    assert ok.x[-1, 0] == pytest.approx(0.0)


def _python(code: str, **env):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=120,
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT), **env})


@pytest.mark.parametrize("v", [2, 3])
def test_a_fatal_do_step_is_one_line_and_no_segfault(tmp_path, v):
    """With the strict FMU crashing (SIGSEGV) on any call after Fatal, like a corrupted FMU: the
    process ends normally, before the fix closing the instance killed it (exit -11)."""
    fmu = strict_fmu(tmp_path, v, "cs", fail="DoStep", status=4)
    out = _python(f"""
        from fmu_models.packaging.cosim import FMUSimulator
        sim = FMUSimulator({str(fmu)!r})
        sim.reset()
        try:
            sim.step([0.0])
        except Exception as exc:
            print(type(exc).__name__, exc)
        sim.close()
        del sim
        import gc; gc.collect()
        print("done")
    """, **{CRASH_ENV: "1"})
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    first, done = out.stdout.splitlines()
    assert done == "done" and first.startswith("FMUFatalError") and f"fmi{v}DoStep returned fatal" in first


def test_learn_on_a_fatal_fmu_is_a_one_line_error_not_a_segfault(tmp_path):
    fmu = strict_fmu(tmp_path, 2, "cs", fail="DoStep", status=4, name="fatal_plant")
    out = subprocess.run([sys.executable, "-m", "anchortools", "learn", str(fmu), "--bounds", "u=-1:1",
                          "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=300, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT), CRASH_ENV: "1"})
    assert out.returncode > 0, (out.returncode, out.stderr[-2000:])
    err = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(err) == 1 and "fatal_plant.fmu" in err[0] and "fmi2DoStep returned fatal" in err[0], out.stderr


def test_killed_processes_folders_are_removed_by_the_next_instance(tmp_path):
    fmu = strict_fmu(tmp_path, 3, "cs")
    child = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from fmu_models.packaging.cosim import FMUSimulator
        from fmu_models.packaging.me_simulator import MESimulator
        sims = [FMUSimulator({str(fmu)!r}), FMUSimulator({str(fmu)!r})]
        for s in sims:
            s.reset(); s.step([1.0])
        print(sims[0]._dir.parent, *[s._dir for s in sims], flush=True)
        time.sleep(600)
    """)], stdout=subprocess.PIPE, text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        parent, *dirs = map(Path, child.stdout.readline().split())
        assert parent.name.startswith(f"{PREFIX}{child.pid}-") and all(d.parent == parent and d.exists() for d in dirs)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=60)
        child.stdout.close()
    assert parent.exists()  # a SIGKILL runs no code of the killed process: cleaned afterwards only
    with FMUSimulator(fmu) as sim:
        sim.reset()
        assert not parent.exists()
        mine = sim._dir
        assert mine.parent == process_folder() and mine.exists()
    assert not mine.exists()


WORKERS = """
import json, multiprocessing, os, sys
from concurrent.futures import ProcessPoolExecutor

_SIM = None

def work(path):
    global _SIM  # cached per worker and never closed, like generation.plant_for's plants
    from fmu_models.packaging.cosim import FMUSimulator
    if _SIM is None:
        _SIM = FMUSimulator(path)
    _SIM.reset()
    _SIM.step([1.0])
    return os.getpid(), str(_SIM._dir)

if __name__ == "__main__":
    ex = ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn"))
    try:
        out = list(ex.map(work, [sys.argv[1]] * 6))
    finally:
        ex.shutdown(wait=True)
    print(json.dumps(out))
"""


def test_worker_processes_remove_their_folders_at_exit(tmp_path):
    fmu = strict_fmu(tmp_path, 2, "cs")
    script = tmp_path / "workers.py"
    script.write_text(WORKERS)
    out = subprocess.run([sys.executable, str(script), str(fmu)], capture_output=True, text=True, timeout=300,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr[-2000:]
    done = json.loads(out.stdout.splitlines()[-1])
    assert len({pid for pid, _ in done}) >= 1
    for _, d in done:
        assert not Path(d).exists() and not Path(d).parent.exists(), d


def test_an_extraction_error_leaves_nothing(tmp_path):
    bad = tmp_path / "bad.fmu"
    ok = strict_fmu(tmp_path, 2, "cs")
    import zipfile

    with zipfile.ZipFile(ok) as src, zipfile.ZipFile(bad, "w") as z:
        for item in src.infolist():
            z.writestr(item, src.read(item))
        z.writestr("/etc/evil", "x")  # an illegal (absolute) entry: FMPy refuses to extract
    with pytest.raises(ValueError, match="bad.fmu: could not be extracted"):
        FMUSimulator(bad)
    assert _folders(bad) == []


def test_a_hung_call_is_visible_to_a_watchdog_thread_with_its_name_and_time(tmp_path):
    """A doStep that never returns cannot be interrupted; a watchdog thread sees which call hangs and
    for how long (the GIL is released), says so in one line and ends the process; a job runner
    does the same from outside with the nominal step time."""
    fmu = strict_fmu(tmp_path, 2, "cs", hang="DoStep", nth=1, name="hangs")
    out = _python(f"""
        import os, sys, threading, time
        from fmu_models.packaging.cosim import FMUSimulator
        from fmu_models.packaging.guard import FMUTimeoutError
        sim = FMUSimulator({str(fmu)!r})
        sim.reset()
        def watch(limit=0.5):
            while True:
                busy = sim.call_in_progress
                if busy is not None and busy[1] > limit:
                    print(FMUTimeoutError(sim.fmu.name, busy[0], busy[1], limit, "the process ends"), flush=True)
                    sim.close()  # only removes the files: a call is in progress, none is made
                    os._exit(3)
                time.sleep(0.05)
        threading.Thread(target=watch, daemon=True).start()
        sim.step([1.0])
    """)
    # _python's timeout (120 s) fails the test if the watchdog never ends the process
    assert out.returncode == 3, (out.returncode, out.stderr[-2000:])
    line, = out.stdout.splitlines()
    assert line.startswith("hangs.fmu: fmi2DoStep did not return within 0.5 s (running for ") and "the process ends" in line


def test_nominal_step_time_and_timeout_error(tmp_path):
    with FMUSimulator(strict_fmu(tmp_path, 3, "cs")) as sim:
        assert sim.nominal_step_time is None and sim.call_in_progress is None
        sim.reset()
        for _ in range(5):
            sim.step([1.0])
        assert 0 < sim.nominal_step_time < 1.0
    import pickle

    e = pickle.loads(pickle.dumps(FMUTimeoutError("a.fmu", "fmi3DoStep", 12.0, 10.0)))
    assert str(e) == "a.fmu: fmi3DoStep did not return within 10 s (running for 12 s): the worker process was killed"
    assert isinstance(e, FMUCallError) and e.call == "fmi3DoStep" and e.limit == 10.0
