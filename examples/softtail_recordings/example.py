# %% [markdown]
# # A recorded soft tail: CSV files -> `data import` -> `reproduce softtail --data`
#
# The path a user with a real tail takes, on the simulated hardware tail (`SoftTail.hardware()`),
# so that its answer is known: the CSV recordings of data seed 0 (static holds, 0.25 Hz training
# runs, 0.5 / 1 Hz test runs; angle in rad, every number as Python's `repr`) are imported with
# the `anchortools data import` commands the recordings come with (`import.sh`), and the study run
# on the imported data set gives the same table as the native `reproduce softtail --preset
# hardware --seeds 0`, exactly.
#
#     python examples/softtail_recordings/example.py [--out DIR]     # full hardware preset, about 30 s
#
# With a real tail, write your recordings in the same format (one file per hold and per run,
# columns t, pwm1, pwm2, theta or theta_deg) and run the same imports (see the README).

# %%
import argparse
import dataclasses
import tempfile
from pathlib import Path

from anchortools.cli import main as cli
from anchortools.studies.softtail import PRESETS, reproduce_softtail
from anchortools.studies.softtail_recordings import import_arguments, write_softtail_recordings


def config(quick: bool):
    """The hardware preset on data seed 0 (quick: a tiny protocol and few candidates)."""
    hardware = dataclasses.replace(PRESETS["hardware"], data_seeds=(0,))
    if not quick:
        return hardware
    protocol = dataclasses.replace(hardware.protocol, test_runs=1, train_s=8.0, test_s=4.0, d2_levels=4, hold_s=8.0,
                                   settle_tol_deg=90.0)
    return dataclasses.replace(hardware, protocol=protocol, mid_motion_s=2.0, histories=(0, 2), memory_alphas=(10.0,),
                               memory_lifts=("identity",), predictors=("equilibrium_prior", "residual", "hybrid"))


def run(out: Path, quick: bool = False) -> dict:
    cfg = config(quick)
    # %% the native study (generates OUT/native/seed0/data)
    native = reproduce_softtail(out / "native", config=cfg, progress=False)
    # %% the same tail, recorded: CSV files and the import commands (also in OUT/csv/import.sh)
    manifest = write_softtail_recordings(out / "csv", cfg.protocol, seed=0, plant=cfg.make_plant())
    for args in import_arguments(manifest, out / "data", out / "csv"):
        files = [a for a in args if a.endswith(".csv")]
        print("anchortools data import --csv", f"<{len(files)} files>", " ".join(args[3 + len(files):]))
        assert cli(args) == 0
    # %% the study on the imported data set
    given = reproduce_softtail(out / "given", config=cfg, data_dir=out / "data", progress=False)
    for name, claim in given["summary"]["claims"].items():
        ours = claim["measured"][0]
        theirs = native["summary"]["claims"][name]["measured"][0]
        print(f"{name}: imported {'n/a' if ours is None else f'{100 * ours:+.2f} %'}, "
              f"native {'n/a' if theirs is None else f'{100 * theirs:+.2f} %'}")
    same = given["summary"] == native["summary"] and given["mid_motion_summary"] == native["mid_motion_summary"]
    print("the --data run's table equals the native run's:", same)
    assert same
    return given["summary"]


def main(quick: bool = False, out=None) -> dict:
    if out is not None:
        return run(Path(out), quick)
    with tempfile.TemporaryDirectory() as tmp:
        return run(Path(tmp), quick)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="CSV recordings of the hardware tail -> data import -> reproduce --data")
    ap.add_argument("--out", default=None, help="keep the runs in this folder (default: a temporary one)")
    ap.add_argument("--quick", action="store_true", help="a tiny protocol (seconds)")
    a = ap.parse_args()
    main(a.quick, a.out)
