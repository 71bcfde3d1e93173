"""Worker processes of ``generate_dataset`` end with their parent, even when it is killed."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process parents from /proc")

SCRIPT = """
import sys
from anchortools import generate_dataset
from anchortools.data.generation import PlantSpec
if __name__ == "__main__":
    generate_dataset(sys.argv[1], preset="quick", plant_factory=PlantSpec("_toy_plant:ToyPlant"),
                     workers=2, progress=False)
"""


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_workers_exit_when_the_generating_process_is_killed(tmp_path):
    script = tmp_path / "gen.py"
    script.write_text(SCRIPT)
    here = Path(__file__).parent
    # _toy_plant (tests/anchortools) steps through conftest.LinearPlant (tests/); each call sleeps 0.2 s
    env = {**os.environ, "TOY_PLANT_DELAY": "0.2",
           "PYTHONPATH": os.pathsep.join([str(here), str(here.parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path / "out")], env=env)
    try:
        deadline = time.monotonic() + 60
        workers = []
        while time.monotonic() < deadline and len(workers) < 2:
            time.sleep(0.2)
            workers = [c for c in _children(proc.pid) if "multiprocessing" in Path(f"/proc/{c}/cmdline").read_text()
                       and "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
        assert len(workers) >= 2, "the pool's workers did not start"
        time.sleep(1.0)  # let the workers reach their tasks
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "workers outlived the killed parent"
    finally:
        if proc.poll() is None:
            proc.kill()
