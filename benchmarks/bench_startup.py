"""Start-up time of the command line: ``anchortools --help`` in a fresh interpreter.

``import anchortools`` loads nothing heavy (the public names are imported on first use), and the
CLI imports a command's modules only when that command runs, so ``--help`` stays fast.
Prints the median and best of ``--repeat`` runs beside the bare interpreter start-up
(``python -c pass``), measured in the same run.

Goal: ``anchortools --help`` median < 0.3 s.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

GOAL_S = 0.3


def wall_times(cmd: list[str], repeat: int) -> list[float]:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    return times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args(argv)
    bare = wall_times([sys.executable, "-c", "pass"], args.repeat)
    cli = wall_times([sys.executable, "-m", "anchortools", "--help"], args.repeat)
    median = statistics.median(cli)
    print(f"python -c pass          : median {statistics.median(bare):.3f} s, best {min(bare):.3f} s")
    print(f"anchortools --help      : median {median:.3f} s, best {min(cli):.3f} s  "
          f"(goal < {GOAL_S} s)  {'met' if median < GOAL_S else 'NOT met'}")
    return 0 if median < GOAL_S else 1


if __name__ == "__main__":
    raise SystemExit(main())
