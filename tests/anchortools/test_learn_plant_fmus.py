"""``anchortools learn`` on the project's own plant FMUs without ``--bounds`` (issue 25).

Every plant with stable equilibria declares its inputs' min/max in its FMU: the arm's tendons
+-25 mm, the soft tail's duties [0, 1], the pendulum's force +-10 N (the benchmark protocol's
larger forcing case; its default stop time, 80 s, is long enough for the lightly damped swing to
settle; the hardware tail's, 60 s, for its 6.7 s creep). Van der Pol declares none: its fixed points are stable only for |b u| > 1 (the origin
is inside the limit cycle), two rays and no interval around its start input, so learn refuses it
without --bounds, in one line. The default run checks what learn reads from each model
description; the slow run learns each FMU end to end through the CLI (a tiny preset; measured
with the real quick preset: pendulum 67 s, soft tail 36 s, arm 309 s, README).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("fmpy")

import anchortools.fmu.learn as learn_mod  # noqa: E402
from anchortools.analysis.certified import CertifiedGrid  # noqa: E402
from anchortools.cli import main  # noqa: E402
from anchortools.fmu.learn import LearnPreset, describe_fmu  # noqa: E402
from fmu_testing import cached_fmu  # noqa: E402

#: Declared input ranges (what the plants' docs state) and the settling limit learn takes from
#: the FMU's default stop time (s).
DECLARED = {
    "continuum_arm": ({"u1": (-0.025, 0.025), "u2": (-0.025, 0.025), "u3": (-0.025, 0.025)}, None),
    "soft_tail": ({"u1": (0.0, 1.0), "u2": (0.0, 1.0)}, None),
    "soft_tail_hardware": ({"u1": (0.0, 1.0), "u2": (0.0, 1.0)}, 60.0),
    "pendulum_cart": ({"u": (-10.0, 10.0)}, 80.0),
}


@pytest.mark.parametrize("plant", sorted(DECLARED))
def test_learn_reads_the_declared_bounds(plant):
    info = describe_fmu(cached_fmu(plant, 2, "cs"), preflight=False)
    bounds, stop = DECLARED[plant]
    assert dict(zip(info.input_names, zip(info.u_min, info.u_max))) == bounds
    if stop is not None:
        assert info.stop_time == stop


def test_van_der_pol_needs_bounds(tmp_path, capsys):
    fmu = cached_fmu("van_der_pol", 2, "cs")
    with pytest.raises(ValueError, match=r"input 'u' has no bounded range .* declare min/max in the FMU or give "
                                         r"--bounds u=LO:HI"):
        describe_fmu(fmu, preflight=False)
    assert main(["learn", str(fmu), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--bounds u=LO:HI" in err[0]


@pytest.mark.slow
@pytest.mark.parametrize("plant", sorted(DECLARED))
def test_learn_runs_without_bounds(plant, tmp_path, monkeypatch, capsys):
    tiny = LearnPreset("quick", n_equilibria=12, n_train=3, n_test=2, n_steps=60, equilibria_per_task=6,
                       predictors=("equilibrium_prior", "hybrid"))
    monkeypatch.setitem(learn_mod.PRESETS, "quick", tiny)
    monkeypatch.setattr(learn_mod, "LEARN_GRID", CertifiedGrid(presets=()))
    out = tmp_path / plant
    assert main(["learn", str(cached_fmu(plant, 2, "cs")), "--out", str(out), "--preset", "quick", "--quiet"]) == 0
    results = json.loads((out / "results.json").read_text())
    bounds, _ = DECLARED[plant]
    fmu = results["fmu"]
    assert {n: (a, b) for n, a, b in zip(fmu["input_names"], fmu["u_min"], fmu["u_max"])} == bounds
    counts = results["data"]["counts"]["D2_dataset.h5"]
    assert counts["n_used"] == counts["n_total"] == 12  # every constant input inside the box settles
    assert np.isfinite(results["best"]["fresh_inputs"]["export"]["one_step"])
    assert (out / "best_predictor.casadi").is_file()
