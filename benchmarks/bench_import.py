"""Peak memory of ``anchortools data import`` on a large generated CSV (issue 26, item 4).

Generates a CSV of ``--size-mb`` megabytes (default 1000, i.e. 1 GB) of a soft-tail-like recording
(``t, pwm1, pwm2, theta_deg, likelihood`` at 50 frames/s in runs of 10 000 s separated by 10 s
gaps; the likelihood column is not imported),
imports it as training trajectories (``--window 10``) in a fresh subprocess, and prints that
process's peak resident set size (``resource.getrusage``), its peak above the interpreter with
the package imported (measured in the same process just before the import), and the size of the
output arrays (the float64 states and inputs written).

Goal: the import's peak above the interpreter is at most :data:`GOAL_MULTIPLE` times the output
arrays, whatever the CSV's size (the bound ``tests/anchortools/test_data_import.py`` checks with
tracemalloc). Before the fix 244 MB of CSV peaked at 4.76 GB (19.5x the file, 24.7x the output
on this benchmark's 50 MB file). Of the measured ~6x, reading takes about 2x its arrays (the
used columns); the rest is the assembly of the windows (every resampled piece, then their
stacked copy) and the writer.

Run:  python benchmarks/bench_import.py [--size-mb 1000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

#: The goal: peak RSS above the interpreter at most this many times the output arrays' bytes.
GOAL_MULTIPLE = 8.0
DT = 0.02
_ROWS_PER_BLOCK = 200_000
_ROWS_PER_RUN = 500_000

_CHILD = r"""
import json, resource, sys
from anchortools.data.csv_import import import_csv
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
res = import_csv([sys.argv[1]], sys.argv[2], target="train", time="t", inputs=["pwm1", "pwm2"],
                 states=["theta_deg"], window=10.0)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"base_kib": base, "peak_kib": peak, "n_traj": res.n_added, "n_steps": res.n_steps,
                  "rows": res.counts["rows_read"]}))
"""


def write_csv(path: Path, size_bytes: int, seed: int = 0) -> int:
    """Write a recording of about ``size_bytes`` bytes to ``path``; return its rows."""
    rng = np.random.default_rng(seed)
    rows = 0
    with open(path, "w") as fh:
        fh.write("t,pwm1,pwm2,theta_deg,likelihood\n")
        while fh.tell() < size_bytes:
            k = rows + np.arange(_ROWS_PER_BLOCK)
            t = k * DT + 10.0 * (k // _ROWS_PER_RUN)  # runs of 10 000 s, 10 s apart (a piece is at most 10^7 samples)
            on = (np.floor(t / 2.0) % 2).astype(bool)  # 0.25 Hz switching
            duty = 0.75
            block = np.column_stack([t, np.where(on, duty, 0.0), np.where(on, 0.0, duty),
                                     40 * np.sin(2 * np.pi * 0.25 * t) + rng.normal(0, 0.5, k.size),
                                     rng.uniform(0.9, 1.0, k.size)])
            np.savetxt(fh, block, fmt="%.2f,%.3f,%.3f,%.4f,%.4f")
            rows += k.size
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size-mb", type=float, default=1000.0, help="CSV size in MB (10^6 bytes; default 1000)")
    ap.add_argument("--keep", default=None, metavar="DIR", help="write the CSV and the data set here and keep them")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_import_") as tmp:
        where = Path(args.keep or tmp)
        where.mkdir(parents=True, exist_ok=True)
        csv_path, out = where / "recording.csv", where / "data"
        rows = write_csv(csv_path, int(args.size_mb * 1e6))
        size = csv_path.stat().st_size
        root = str(Path(__file__).resolve().parents[1])  # this checkout's package, not an installed one
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
        done = subprocess.run([sys.executable, "-c", _CHILD, str(csv_path), str(out)], capture_output=True,
                              text=True, env=env)
        if done.returncode:
            print(f"the import failed:\n{done.stderr}", file=sys.stderr)
            return 1
        m = json.loads(done.stdout.strip().splitlines()[-1])
    output = m["n_traj"] * m["n_steps"] * 3 * 8  # theta_deg, pwm1, pwm2 as float64
    peak, above = m["peak_kib"] * 1024, (m["peak_kib"] - m["base_kib"]) * 1024
    print(f"CSV {size / 1e6:.0f} MB ({rows} rows, 5 columns, 3 imported); output arrays {output / 1e6:.0f} MB "
          f"({m['n_traj']} trajectories x {m['n_steps']} samples x 3 channels, float64)")
    print(f"peak RSS {peak / 1e6:.0f} MB ({peak / size:.2f}x the CSV); above the interpreter with the package "
          f"imported ({m['base_kib'] * 1024 / 1e6:.0f} MB) {above / 1e6:.0f} MB = {above / output:.2f}x the output "
          f"arrays; goal <= {GOAL_MULTIPLE:g}x: {'met' if above <= GOAL_MULTIPLE * output else 'MISSED'}")
    return 0 if above <= GOAL_MULTIPLE * output else 1


if __name__ == "__main__":
    sys.exit(main())
