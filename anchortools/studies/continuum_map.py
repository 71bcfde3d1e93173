"""The two-axis regime map of the continuum study (issue 23): training-band centre x test-band centre.

On the dynamic arm's plant, every predictor of Table I and the baselines (persistence, N4SID, the
MLP) are fitted on a training set whose command band is centred at ``c_train x f1`` and rolled
out on test sets centred at ``c_test x f1`` (f1 the first actuated bending mode), for every pair of
a grid. Hyper-parameters are the paper's fixed setting (no selection: nothing is chosen on a test
set, and the cost stays at one fit per training band). Per cell the map stores the backbone RMSE of
every model and the quasi-static error of the cell's test set (the error of a perfect static
anchor); per row the quasi-static error of the training set.

Bands (:func:`band`): frequency ``c f1 (1 -/+ relative_width)``; amplitude centred on the
piecewise-linear interpolation, in the band's centre frequency, of the amplitude centres of the
presets' bands (``dynamic`` training 7.5 mm at 0.475 Hz, ``resonant`` training 14 mm at 1.0 Hz,
OOD 17.5 mm at 1.2 Hz; held constant outside), +/- ``amplitude_half_width``, the top capped at
20.5 mm so that no waveform reaches the 25 mm stroke.

``BAND_MAPS["coarse"]`` (4 x 4, one seed) runs in ``reproduce continuum --preset paper``;
``BAND_MAPS["fine"]`` (7 x 7) with ``--map``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from anchortools.core.files import json_safe
from anchortools.core.metrics import score_rollouts
from anchortools.core.rollouts import rollout_trajectories
from anchortools.data.dataset_files import load_dataset
from anchortools.data.generation import generate_dataset
from anchortools.data.inputs import P2_PEAK, WaveformDistribution
from anchortools.models.baselines.names import baseline_params
from anchortools.models.predictors import make_predictor
from anchortools.studies.plant_diagnostics import plant_first_mode, quasi_static_error

__all__ = ["BAND_MAPS", "CLEAR_MARGIN", "BandMap", "band", "map_models", "run_band_map", "summarise_band_map"]

#: A relative margin below which HYBRID's lead over the better of PRIOR and RESIDUAL is called a tie.
CLEAR_MARGIN = 0.05
#: The presets' bands as (centre frequency Hz, centre amplitude m): the amplitude law of the map.
_AMPLITUDE_LAW = ((0.475, 0.0075), (1.0, 0.014), (1.2, 0.0175))
#: Largest amplitude whose waveform peak stays inside the 25 mm stroke (20.5 mm x P2_PEAK = 24.9 mm).
_AMPLITUDE_TOP = 0.0205


@dataclass(frozen=True)
class BandMap:
    """The grid and sizes of a two-axis regime map.

    Parameters
    ----------
    train_centres, test_centres : tuple of float
        Band centres in units of the first actuated mode f1.
    n_train, n_test : int
        Trajectories per training set and per test set (T and dt of the paper preset).
    seed : int
        Generation seed (D2, every training and test set).
    arm : str
        The regime whose plant is used (a key of :data:`anchortools.studies.regimes.ARMS`).
    relative_width : float
        Frequency band ``c f1 (1 -/+ relative_width)``.
    amplitude_half_width : float
        Amplitude band half-width (m).
    baselines : tuple of str
        Baselines beside the five predictors (keys of ``continuum.BASELINES``, or ``<key>_h<k>``
        with k past samples).
    baseline_params : dict
        Per baseline, constructor overrides (a ``<key>_h<k>`` also takes those of ``<key>``).
    """

    train_centres: tuple = (0.3, 0.6, 0.9, 1.2)
    test_centres: tuple = (0.3, 0.6, 0.9, 1.2)
    n_train: int = 30
    n_test: int = 10
    seed: int = 0
    arm: str = "dynamic"
    relative_width: float = 0.4
    amplitude_half_width: float = 0.0035
    baselines: tuple = ("persistence", "n4sid", "mlp")
    baseline_params: dict = field(default_factory=dict)

    def key(self, extra=None) -> str:
        """Hash of the settings (and of ``extra``).

        Parameters
        ----------
        extra : object, optional
            JSON-able settings the map also depends on (e.g. the neural anchors' size).

        Returns
        -------
        str
            16 hex digits.
        """
        text = json.dumps(json_safe({"map": asdict(self), "extra": extra}), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


_FINE = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4)
#: ``coarse``: the paper preset's 4 x 4 grid, one seed; ``fine``: 7 x 7 (``--map``).
BAND_MAPS = {
    "coarse": BandMap(),
    "fine": BandMap(train_centres=_FINE, test_centres=_FINE),
}


def band(centre: float, f1: float, spec: BandMap, name: str) -> WaveformDistribution:
    """The command distribution of a band centred at ``centre x f1`` (module docstring).

    Parameters
    ----------
    centre : float
        Band centre in units of f1.
    f1 : float
        First actuated mode (Hz).
    spec : BandMap
    name : str

    Returns
    -------
    WaveformDistribution
    """
    fc = centre * f1
    xs, ys = zip(*_AMPLITUDE_LAW, strict=True)
    a = float(np.interp(fc, xs, ys))
    hi = min(a + spec.amplitude_half_width, _AMPLITUDE_TOP)
    lo = max(hi - 2 * spec.amplitude_half_width, 0.001)
    assert hi * P2_PEAK <= 0.025
    return WaveformDistribution(amplitude=(lo, hi), frequency=(fc * (1 - spec.relative_width), fc * (1 + spec.relative_width)),
                                name=name)


def map_models(mlp: dict) -> dict:
    """The five predictors with the paper's fixed setting (beta 0.5, lambda_P 1e-3, lambda_R 1,
    clip_r 2, normalised saturation at 8; the neural anchors with ``mlp``).

    Parameters
    ----------
    mlp : dict
        Overrides of the neural anchors' MLP.

    Returns
    -------
    dict
        name -> parameters of :func:`~anchortools.make_predictor`.
    """
    common = {"clip_x": 8.0, "clip_u": 8.0}
    res = {"residual__alpha": 1.0, "residual__clip": 2.0}
    return {
        "equilibrium_prior": {"beta": 0.5, "anchor__alpha": 1e-3, **common},
        "neural_prior": {"beta": 0.5, **mlp, **common},
        "residual": {**res, **common},
        "hybrid": {"beta": 0.5, "anchor__alpha": 1e-3, **res, **common},
        "neural_hybrid": {"beta": 0.5, **mlp, **res, **common},
    }


def _generate(path: Path, preset, regime, seed, workers):
    if not all((path / f).is_file() for f in ("D2_dataset.h5", "D1_train.h5", "D1_test.h5")):
        generate_dataset(path, preset=preset, plant_factory=regime.plant, workers=workers, seed=seed, progress=False)
    return load_dataset(path)


def run_band_map(out, spec: BandMap, *, mlp: dict, make_baseline, stages, workers=None, log=None) -> dict:
    """Fit and roll out every model over the grid of ``spec`` (module docstring).

    Parameters
    ----------
    out : Path
        Folder of the map's data (``<run>/band_map``).
    spec : BandMap
    mlp : dict
        Overrides of the neural anchors' MLP.
    make_baseline : callable (name, overrides) -> unfitted baseline
    stages : object with ``get(name)`` and ``put(name, result)``
        Where each finished training row is kept (a killed run resumes per row).
    workers : int, optional
        Processes for data generation.
    log : callable, optional
        Progress messages.

    Returns
    -------
    dict
        ``f1_hz``, ``spec``, ``train_bands`` and ``test_bands`` (per centre: the distribution and
        the set's quasi-static error), ``cells`` (per training centre, per test centre, per model:
        scores), ``models``, ``seconds`` (compute, data generation included).
    """
    from anchortools.studies.regimes import ARMS

    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    out = Path(out)
    regime = ARMS[spec.arm]
    key = spec.key({"mlp": mlp})
    cached = stages.get(f"band_map-{key}")
    if cached is not None:
        return cached
    plant = regime.plant()
    f1 = float(plant_first_mode(plant, np.array([0.0175, 0.0, 0.0])).frequency)
    base = dataclasses.replace(regime.generation("paper"), name="band-map", n_equilibria=regime.generation("paper").n_equilibria,
                               n_train=1, n_test=1)
    equilibria = _generate(out / "d2", base, regime, spec.seed, workers).equilibria
    tests = {}
    for c in spec.test_centres:
        dist = band(c, f1, spec, f"map-test-{c:g}")
        preset = dataclasses.replace(base, name=f"map-test-{c:g}", n_equilibria=1, n_train=1, n_test=spec.n_test,
                                     test_inputs=dist)
        test = _generate(out / f"test_{c:g}", preset, regime, spec.seed, workers).test
        q = quasi_static_error(plant, test.x, test.u, every=2, layout=test.layout).to_dict()
        tests[c] = (dist, test, q)
    setup_s = time.perf_counter() - t0
    log(f"band map: D2 and {len(tests)} test sets ready (f1 = {f1:.3f} Hz, {setup_s:.0f} s)")
    models = map_models(mlp)
    memory = str(out / "mlp")
    rows, train_bands = {}, {}
    for c in spec.train_centres:
        row_key = f"band_map-{key}-train{c:g}"
        row = stages.get(row_key)
        if row is None:
            t1 = time.perf_counter()
            dist = band(c, f1, spec, f"map-train-{c:g}")
            preset = dataclasses.replace(base, name=f"map-train-{c:g}", n_equilibria=1, n_train=spec.n_train, n_test=1,
                                         train_inputs=dist)
            train = _generate(out / f"train_{c:g}", preset, regime, spec.seed, workers).train
            q = quasi_static_error(plant, train.x, train.u, every=2, layout=train.layout).to_dict()
            fitted = {}
            for name, params in models.items():
                extra = {"anchor__memory": memory} if name.startswith("neural") else {}
                fitted[name] = make_predictor(name, **params, **extra).fit(train, equilibria)
            std = fitted["hybrid"].x_scaler_.std_
            for name in spec.baselines:
                fitted[name] = make_baseline(name, baseline_params(spec.baseline_params, name)).fit(train)
            cells = {}
            for ct, (_, test, _) in tests.items():
                cells[f"{ct:g}"] = {}
                for name, model in fitted.items():
                    pred = rollout_trajectories(model, test)
                    cells[f"{ct:g}"][name] = score_rollouts(test.x, pred, test.layout, std)
            row = stages.put(row_key, {"band": dist.to_dict(), "quasi_static_error": q, "cells": cells,
                                       "seconds": time.perf_counter() - t1})
            log(f"band map: training band {c:g} f1 done ({row['seconds']:.0f} s)")
        rows[f"{c:g}"] = row["cells"]
        train_bands[f"{c:g}"] = {"band": row["band"], "quasi_static_error": row["quasi_static_error"],
                                 "seconds": row["seconds"]}
    result = {
        "f1_hz": f1, "spec": asdict(spec), "models": list(models) + list(spec.baselines),
        "train_bands": train_bands,
        "test_bands": {f"{c:g}": {"band": d.to_dict(), "quasi_static_error": q} for c, (d, _, q) in tests.items()},
        "cells": rows,
        # compute of this map: the set-up here plus each training row, whichever invocation ran it
        "seconds": setup_s + sum(r["seconds"] for r in train_bands.values()),
    }
    result["summary"] = summarise_band_map(result)
    return stages.put(f"band_map-{key}", result)


def _rmse(cell: dict, name: str) -> float:
    v = (cell.get(name) or {}).get("backbone_rmse_cm")
    return np.inf if v is None or not np.isfinite(v) else float(v)


def summarise_band_map(result: dict) -> dict:
    """Per cell, the winner among all models and among the paper's three (EQUILIBRIUM PRIOR,
    RESIDUAL, HYBRID), whether HYBRID beats both PRIOR and RESIDUAL, and the ratio of the
    training set's to the test set's quasi-static error; and the rule these give.

    Parameters
    ----------
    result : dict
        :func:`run_band_map` output (without ``summary``).

    Returns
    -------
    dict
        ``cells``: list of per-cell dicts (``train``, ``test``, ``qs_train_cm``, ``qs_test_cm``,
        ``ratio``, ``winner``, ``winner_rmse_cm``, ``winner_paper3``, ``hybrid_beats_both``,
        ``hybrid_margin`` (relative lead over the better of PRIOR and RESIDUAL),
        ``anchor_only_best_of_paper_family``, ``residual_family_beats_anchor``), and counts.
    """
    cells = []
    for ctr, row in result["cells"].items():
        qs_tr = result["train_bands"][ctr]["quasi_static_error"]["backbone_cm"]
        for cte, cell in row.items():
            qs_te = result["test_bands"][cte]["quasi_static_error"]["backbone_cm"]
            scores = {m: _rmse(cell, m) for m in cell}
            paper3 = {m: scores[m] for m in ("equilibrium_prior", "residual", "hybrid") if m in scores}
            anchors = min(scores.get("equilibrium_prior", np.inf), scores.get("neural_prior", np.inf))
            hybrids = min(scores.get("hybrid", np.inf), scores.get("neural_hybrid", np.inf))
            best_other = min(scores.get("equilibrium_prior", np.inf), scores.get("residual", np.inf))
            cells.append({
                "hybrid_margin": float((best_other - scores["hybrid"]) / best_other) if np.isfinite(best_other) else None,
                "train": float(ctr), "test": float(cte), "qs_train_cm": qs_tr, "qs_test_cm": qs_te,
                "ratio": qs_tr / qs_te if qs_te else None,
                "winner": min(scores, key=scores.get), "winner_rmse_cm": min(scores.values()),
                "winner_paper3": min(paper3, key=paper3.get),
                "hybrid_beats_both": bool(scores["hybrid"] < scores["equilibrium_prior"] and scores["hybrid"] < scores["residual"]),
                "anchor_only_best_of_paper_family": bool(anchors < min(hybrids, scores.get("residual", np.inf))),
                "residual_family_beats_anchor": bool(min(hybrids, scores.get("residual", np.inf)) < anchors),
            })
    return {"cells": cells, "n_cells": len(cells), "n_hybrid_beats_both": sum(c["hybrid_beats_both"] for c in cells)}
