"""The soft-tail protocol's runs as CSV recordings: the files a real tail gives, for ``data import``.

:func:`write_softtail_recordings` writes the runs of one data seed
(:func:`~anchortools.studies.softtail_protocol.simulate_protocol`, the same noise realisation as
the data set the native study generates) as the recordings a user of a real tail has: one CSV
file per static hold and per run, columns ``t`` (s), ``pwm1``, ``pwm2`` (duties) and ``theta``
(rad; ``theta_deg`` with ``angle_unit="deg"``), one header row, every number written with
Python's ``repr`` (the shortest text that reads back as the same float, so the round trip is
exact). It also writes the ``anchortools data import`` commands that turn them into a data set
(``import.sh``, and :func:`import_arguments` for Python) and a manifest, ``recordings.json``.

What the import reproduces, and how (the native data set is :func:`generate_softtail_dataset`'s):

* D2: ``--static --hold S`` with ``S = (average_s / dt - 1) dt`` (0.98 s for 1 s at 50 Hz): the
  import averages the samples in the last ``S`` seconds of each hold, both ends included, i.e.
  the same ``average_s / dt`` samples the native protocol averages. The native protocol drops an
  unsettled hold (its windowed mean moved by more than ``settle_tol_deg``); the import has no
  settling test, so an unsettled hold is not written (listed in the manifest as
  ``holds_unsettled``), as a user would discard it.
* D1: one import per split, switching frequency and PWM level, in the protocol's order (the
  later ones ``--append``), with ``--window`` the run length and the labels ``switching_hz``
  and ``level``; resampling to ``t_k = k dt`` at the recorded instants is exact (states at the
  grid points, inputs held). The native runs' other labels (``first_pump``, ``phase``,
  ``run``) are not imported: the study does not use them.

With ``angle_unit="rad"`` the imported data set therefore holds the native arrays bit for bit
(tested), and ``reproduce softtail --data`` gives the native study's numbers; what the ``--data``
run does not have is the plant, so it leaves out the plant's diagnostics (the quasi-static
errors, the plant's time constants and static angles, the data set's noise floor).
"""

from __future__ import annotations

import itertools
import shlex
from pathlib import Path

import numpy as np

from fmu_models import SoftTail

from anchortools.core.files import json_safe, write_json, write_text
from anchortools.studies.softtail_protocol import SwitchingProtocol, plant_description, simulate_protocol

__all__ = ["MANIFEST", "import_arguments", "write_softtail_recordings"]

#: Name of the manifest written next to the recordings.
MANIFEST = "recordings.json"
#: Placeholders of ``import.sh`` for the data-set folder and the recordings' folder.
_DATA, _HERE = "@DATA@", "@HERE@"


def _csv_text(t: np.ndarray, u: np.ndarray, theta: np.ndarray, angle_column: str) -> str:
    rows = [f"t,pwm1,pwm2,{angle_column}"]
    rows += [f"{a!r},{b!r},{c!r},{d!r}" for a, b, c, d in zip(t.tolist(), u[:, 0].tolist(), u[:, 1].tolist(),
                                                               theta.tolist(), strict=True)]
    return "\n".join(rows) + "\n"


def _groups(plan: list[dict]) -> list[tuple[float, float, list[int]]]:
    """Consecutive runs of one switching frequency and level: ``(hz, level, indices)``."""
    out = []
    for (hz, level), members in itertools.groupby(enumerate(plan), key=lambda e: (e[1]["switching_hz"],
                                                                                 e[1]["level"])):
        out.append((float(hz), float(level), [i for i, _ in members]))
    return out


def write_softtail_recordings(out_dir, protocol: SwitchingProtocol, seed: int = 0, plant: SoftTail | None = None,
                              *, angle_unit: str = "rad") -> dict:
    """Write the runs of data seed ``seed`` as CSV recordings and their import commands (module docstring).

    Parameters
    ----------
    out_dir : path-like
        Target folder (created): ``holds/hold_NNN.csv``, ``train/train_NNN.csv``,
        ``test/test_NNN.csv``, ``import.sh`` and ``recordings.json``; every file written atomically.
    protocol : SwitchingProtocol
    seed : int, default=0
        Data seed (as ``reproduce softtail --seeds``).
    plant : SoftTail, optional
        Default ``SoftTail()``; ``SoftTail.hardware()`` for the ``hardware`` preset.
    angle_unit : {"rad", "deg"}, default="rad"
        Unit of the angle column (``theta`` or ``theta_deg``); only radians round-trip exactly
        (``rad2deg`` rounds), and the study then needs ``--angle-unit deg``.

    Returns
    -------
    dict
        The manifest: ``protocol``, ``seed``, ``plant``, ``angle_unit``, ``angle_column``,
        ``hold_s`` (the import's ``--hold``), ``holds_unsettled`` (indices of the holds not
        written), ``files`` per kind (paths relative to ``out_dir``) and ``imports`` (one dict
        per import: ``target``, ``files``, ``window``, ``hold``, ``labels``, ``append``).
    """
    if angle_unit not in ("rad", "deg"):
        raise ValueError(f"write_softtail_recordings: angle_unit must be 'rad' or 'deg', got {angle_unit!r}")
    runs = simulate_protocol(protocol, seed, plant)
    plant, plan, holds = runs["plant"], runs["plan"], runs["holds"]
    column = "theta" if angle_unit == "rad" else "theta_deg"
    convert = (lambda a: a) if angle_unit == "rad" else np.rad2deg
    out = Path(out_dir)
    files: dict = {"holds": [], "train": [], "test": []}
    for kind in files:
        (out / kind).mkdir(parents=True, exist_ok=True)
    # D2: the settled holds, each a recording from rest
    y = holds["y"]
    t = np.arange(y.shape[1]) * plant.dt
    for i in np.flatnonzero(holds["settled"]):
        name = f"holds/hold_{i:03d}.csv"
        write_text(out / name, _csv_text(t, np.repeat(holds["u"][i][None], len(t), axis=0), convert(y[i]), column),
                   "CSV recording")
        files["holds"].append(name)
    w = int(round(protocol.average_s / plant.dt))
    hold = (w - 1) * plant.dt
    imports = [{"target": "static", "files": files["holds"], "hold": hold, "window": None, "labels": {},
                "append": False}]
    # D1: one import per split, frequency and level, in the protocol's order
    for kind, seconds in (("train", protocol.train_s), ("test", protocol.test_s)):
        y, u = runs[kind]
        t = np.arange(y.shape[1]) * plant.dt
        for i in range(len(y)):
            name = f"{kind}/{kind}_{i:03d}.csv"
            write_text(out / name, _csv_text(t, u[i], convert(y[i, :, 0]), column), "CSV recording")
            files[kind].append(name)
        for j, (hz, level, idx) in enumerate(_groups(plan[kind])):
            imports.append({"target": kind, "files": [files[kind][i] for i in idx], "hold": None,
                            "window": float(seconds), "labels": {"switching_hz": hz, "level": level},
                            "append": j > 0})
    manifest = {"protocol": protocol.to_dict(), "seed": int(seed), "plant": plant_description(plant),
                "angle_unit": angle_unit, "angle_column": column, "hold_s": hold,
                "holds_unsettled": [int(i) for i in np.flatnonzero(~holds["settled"])], "files": files,
                "imports": imports}
    write_text(out / "import.sh", _script(manifest), "import script")
    write_json(out / MANIFEST, json_safe(manifest))
    return manifest


def _script(manifest: dict) -> str:
    """``import.sh``: the imports, with the recordings found next to the script and the data set
    folder its first argument."""
    def word(arg: str) -> str:
        if arg == _DATA:
            return '"$DATA"'
        if arg.startswith(_HERE + "/"):
            return '"$HERE"/' + shlex.quote(arg[len(_HERE) + 1:])
        return shlex.quote(arg)

    lines = ["#!/bin/sh", "# The data set of these recordings: sh import.sh DATA_DIR (then anchortools reproduce "
             "softtail --data DATA_DIR).", "set -e", 'DATA="${1:?give the data-set folder}"', 'HERE="$(dirname "$0")"']
    lines += [" ".join(word(a) for a in ["anchortools", *args]) for args in import_arguments(manifest, _DATA, _HERE)]
    return "\n".join(lines) + "\n"


def import_arguments(manifest: dict, data_dir, recordings_dir) -> list[list[str]]:
    """The ``anchortools data import`` arguments (after ``anchortools``) of the recordings.

    Parameters
    ----------
    manifest : dict
        :func:`write_softtail_recordings`'s (or its ``recordings.json``).
    data_dir : path-like
        The data set to write (``--out``).
    recordings_dir : path-like
        The folder of the recordings (the manifest's paths are relative to it).

    Returns
    -------
    list of list of str
        One argument list per import, in order (D2, then the training and the test runs).
    """
    base = Path(recordings_dir)
    common = ["--time", "t", "--inputs", "pwm1,pwm2", "--states", manifest["angle_column"], "--out", str(data_dir)]
    out = []
    for imp in manifest["imports"]:
        args = ["data", "import", "--csv", *(str(base / f) for f in imp["files"])]
        args += ["--static", "--hold", repr(imp["hold"])] if imp["target"] == "static" else \
            ["--split", imp["target"], "--window", repr(imp["window"])]
        for key, value in imp["labels"].items():
            args += ["--label", f"{key}={value!r}"]
        out.append(args + (["--append"] if imp["append"] else []) + common)
    return out
