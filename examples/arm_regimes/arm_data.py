"""The data set the arm-regime research scripts study: ``OUT/[SIZE/]REGIME/seedSEED``, generated when missing."""

from __future__ import annotations

from pathlib import Path

from anchortools import load_dataset
from anchortools.data.dataset_files import Dataset
from anchortools.data.generation import generate_dataset
from anchortools.studies.regimes import ARMS


def arm_data_set(regime: str, seed: int, out: Path, size: str = "quick") -> Dataset:
    """The regime's data set of ``size`` ("quick" or "paper") drawn with ``seed``, read from (or
    first generated into) ``OUT/REGIME/seedSEED`` (quick) or ``OUT/SIZE/REGIME/seedSEED``."""
    data = (out if size == "quick" else out / size) / regime / f"seed{seed}"
    if not (data / "D1_test.h5").is_file():
        arm = ARMS[regime]
        generate_dataset(data, preset=arm.generation(size), plant_factory=arm.plant, workers=1, seed=seed,
                         progress=False)
    return load_dataset(data)
