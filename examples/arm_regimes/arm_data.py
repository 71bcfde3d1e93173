"""What the arm-regime research scripts share: their command line, their data set
(``OUT/[SIZE/]REGIME/seedSEED``, generated when missing) and their OOD scores."""

from __future__ import annotations

import argparse
from pathlib import Path

from anchortools import load_dataset
from anchortools.core.metrics import score_rollouts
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


def arm_arguments(description: str, default_out: str) -> argparse.Namespace:
    """``REGIME SEED [--out OUT] [--size quick|paper]`` parsed from the command line (OUT created)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("regime", choices=sorted(ARMS))
    parser.add_argument("seed", type=int)
    parser.add_argument("--out", type=Path, default=Path(default_out))
    parser.add_argument("--size", choices=("quick", "paper"), default="quick")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def test_scores(model, test, keys=("backbone_rmse_cm", "tip_rmse_cm", "state_rmse")) -> dict:
    """``keys`` of :func:`~anchortools.core.metrics.score_rollouts` for the open-loop rollouts of
    ``model`` from the first state of every test trajectory."""
    pred = model.rollout(test.x[:, 0], test.u[:, :-1])
    s = score_rollouts(test.x, pred, test.layout, model.state_std_)
    return {k: float(s[k]) for k in keys}
