"""Wall time of the reproductions on their quick presets (moved here from the tests, which
no longer assert on wall-clock time).

* ``reproduce benchmarks --preset quick`` (pendulum-cart Table II and Van der Pol): goal
  < 150 s on 2 cores (the module documents about a minute on idle cores);
* ``reproduce continuum --preset quick`` (the README's main command: the dynamic arm, one data
  seed, data generation included): goal < 3 min on 2 cores;
* ``reproduce softtail --preset quick`` (one data seed of the simulated tail, data included):
  goal < 20 s on 2 cores.

Each runs once in a temporary folder, through the same Python entry points as the CLI. The
figure printed is the run's own ``timings.total_s`` and, beside it, the outside wall time.

    python benchmarks/bench_reproduce.py [--only benchmarks|continuum|softtail] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

GOALS_S = {"benchmarks": 150.0, "continuum": 180.0, "softtail": 20.0}


def run_benchmarks(out, workers):
    from anchortools.studies.benchmarks import reproduce_benchmarks

    return reproduce_benchmarks(out, preset="quick", progress=False)


def run_continuum(out, workers):
    from anchortools.studies.continuum import reproduce_continuum

    return reproduce_continuum(out, "quick", workers=workers, progress=False)


def run_softtail(out, workers):
    from anchortools.studies.softtail import reproduce_softtail

    return reproduce_softtail(out, "quick", progress=False)


RUNS = {"benchmarks": run_benchmarks, "continuum": run_continuum, "softtail": run_softtail}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", choices=sorted(RUNS), action="append", help="run only this reproduction (repeatable)")
    parser.add_argument("--workers", type=int, default=2, help="processes for the continuum data generation")
    args = parser.parse_args(argv)

    print(f"cores: {os.cpu_count()}, load average at start: {os.getloadavg()[0]:.2f}")
    ok = True
    for name in args.only or list(RUNS):
        with tempfile.TemporaryDirectory(prefix=f"bench_{name}_") as out:
            t0 = time.perf_counter()
            results = RUNS[name](out, args.workers)
            wall = time.perf_counter() - t0
        total = results["timings"]["total_s"]
        met = total < GOALS_S[name]
        ok &= met
        print(f"reproduce {name} --preset quick: {total:.1f} s (goal < {GOALS_S[name]:.0f} s on 2 cores; "
              f"wall {wall:.1f} s) {'ok' if met else 'MISSED'}")
    print(f"goals met: {ok}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
