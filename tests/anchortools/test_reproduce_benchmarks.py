"""``anchortools reproduce benchmarks``: a run end to end through the CLI, the structure and
sanity of what it writes, a regression pin of the quick preset's headline numbers, the small
protocol helpers and the argument errors.

The structure tests run on a tiny protocol in the default run (``TINY``, monkeypatched in as
the quick preset: the same code path, seconds of CPU) and on the real quick preset under
``-m slow`` (through ``python -m anchortools`` in a subprocess, about 30 s on 2 cores), where
the headline numbers are pinned."""

import contextlib
import io
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from anchortools.cli import main
from anchortools.studies import benchmarks as bm
from anchortools.studies import benchmarks_config as cfgs
from anchortools.studies import benchmarks_data as bdata
from anchortools.studies import benchmarks_scoring as scoring

#: The protocol shrunk to seconds: two forcing cases and two horizons (4 s: the paper comparison), two Van der Pol systems and
#: two m values, a 2 x 2 HYBRID grid; every stage of the study runs (a reduction is listed, so the
#: report's reduced-protocol note is written).
TINY = cfgs.BenchmarkConfig(
    pendulum=cfgs.PendulumProtocol(kp_samples=2000, horizons_s=(0.4, 4.0), n_train=3, train_duration_s=4.0, n_test=3,
                                   hermite_degree=3),
    van_der_pol=cfgs.VanDerPolProtocol(n_systems=2, n_train_traj=2, train_duration_s=2.0, m_values=(60, 120),
                                       n_test=3, id_duration_s=1.0, ood_duration_s=2.0, kp_samples=2000),
    hybrid_grid=cfgs.HybridGrid(lambda_r=(1e-2, 1.0), lift_z=("identity", "quadratic")),
    reductions=("tiny protocol of the default test run",),
)


def _tiny_run(out):
    """The CLI in this process with the quick preset replaced by TINY."""
    stdout, stderr = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        mp.setitem(cfgs.PRESETS, "quick", TINY)
        code = main(["reproduce", "benchmarks", "--preset", "quick", "--out", str(out)])
    return subprocess.CompletedProcess([], code, stdout.getvalue(), stderr.getvalue())


def _quick_run(out):
    """The real quick preset through ``python -m anchortools``."""
    return subprocess.run(
        [sys.executable, "-m", "anchortools", "reproduce", "benchmarks", "--preset", "quick", "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )


_RUNS = {}


def _run(name, tmp_path_factory):
    """One run per test process of the tiny or the real quick preset through the command line."""
    if name not in _RUNS:
        out = tmp_path_factory.mktemp(f"benchmarks_{name}")
        proc = (_tiny_run if name == "tiny" else _quick_run)(out)
        assert proc.returncode == 0, proc.stderr[-3000:]
        results = json.loads((out / "results.json").read_text(), parse_constant=_reject_constant)
        _RUNS[name] = out, results, proc
    return _RUNS[name]


@pytest.fixture(scope="module", params=["tiny", pytest.param("quick", marks=pytest.mark.slow)])
def quick_run(request, tmp_path_factory):
    """(out folder, results, CompletedProcess) of the tiny (default run) or the real quick preset (slow)."""
    return _run(request.param, tmp_path_factory)


def _config(results):
    """The BenchmarkConfig a run's results come from."""
    return TINY if results["config"]["reductions"] == list(TINY.reductions) else cfgs.PRESETS["quick"]


def _reject_constant(name):
    raise AssertionError(f"results.json holds the non-JSON constant {name}")


def _walk_numbers(obj, path="$"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _walk_numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _walk_numbers(v, f"{path}[{i}]")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield path, obj


# ---------------------------------------------------------------------------- end to end
def test_quick_preset_writes_everything(quick_run):
    out, results, proc = quick_run
    assert set(results) >= {"pendulum_cart", "van_der_pol", "preset", "seeds", "timings", "software", "config"}
    assert results["preset"] == "quick"
    assert (out / "report.md").is_file()
    assert len(results["figures"]) == 5
    for name in results["figures"].values():
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    # progress lines on stderr, the tables on stdout
    n = results["config"]["van_der_pol"]["n_systems"]
    assert "[benchmarks" in proc.stderr and f"Van der Pol system {n}/{n}" in proc.stderr
    assert "Table II" in proc.stdout and "Van der Pol OOD" in proc.stdout


def test_every_number_is_finite(quick_run):
    _, results, _ = quick_run
    for path, value in _walk_numbers(results):
        assert math.isfinite(value), path


def test_headline_numbers_are_present(quick_run):
    """The Table II cells and the catastrophic rates are numbers (never null)."""
    _, results, _ = quick_run
    for case in results["pendulum_cart"]["cases"].values():
        for h in case["horizons"].values():
            for hyb in cfgs.HYBRIDS:
                for b in cfgs.BASELINES:
                    pair = h["pairs"][hyb][b]
                    for side in ("hybrid", "baseline"):
                        for key in ("completion_rate", "catastrophic_rate", "median_rmse", "win_rate"):
                            assert isinstance(pair[side][key], float), (hyb, b, side, key)
    for block in results["van_der_pol"]["tests"].values():
        for entry in block["methods"].values():
            assert all(isinstance(r, float) for r in entry["catastrophic_rate"])


def test_pendulum_counts_are_consistent(quick_run):
    _, results, _ = quick_run
    pend = results["pendulum_cart"]
    p = results["config"]["pendulum"]
    assert set(pend["cases"]) == {f"F{b:g}" for b in p["force_bounds"]}
    for case in pend["cases"].values():
        assert case["n_fit"] + case["n_validation"] == p["n_train"]
        assert set(case["horizons"]) == {f"{h:g}s" for h in p["horizons_s"]}
        for h in case["horizons"].values():
            n = h["n_test"]
            assert n == p["n_test"] and h["n_steps"] * p["dt"] in p["horizons_s"]
            assert set(h["solo"]) == set(cfgs.METHODS)
            for hyb in cfgs.HYBRIDS:
                for b in cfgs.BASELINES:
                    pair = h["pairs"][hyb][b]
                    assert len(pair["k_common"]) == n and max(pair["k_common"]) <= h["n_steps"] + 1
                    both = np.array(pair["hybrid"]["completed"]) & np.array(pair["baseline"]["completed"])
                    assert pair["stable_n"] == both.sum()
                    for side in ("hybrid", "baseline"):
                        s = pair[side]
                        assert len(s["rmse"]) == len(s["completed"]) == n
                        assert s["n_catastrophic"] == round(s["catastrophic_rate"] * n)
                        assert s["n_catastrophic"] >= n - sum(s["completed"])  # not completed -> catastrophic
                        assert s["completion_rate"] == pytest.approx(np.mean(s["completed"]))
                    # win rates of the two sides add to at most 1 (ties count for neither)
                    assert pair["hybrid"]["win_rate"] + pair["baseline"]["win_rate"] <= 1 + 1e-12
                assert 0 <= h["solo"][hyb]["n_saturated"] <= n
                # the same HYBRID rollout in every pair
                completions = {h["pairs"][hyb][b]["hybrid"]["completion_rate"] for b in cfgs.BASELINES}
                assert len(completions) == 1


def test_van_der_pol_counts_are_consistent(quick_run):
    _, results, _ = quick_run
    v = results["config"]["van_der_pol"]
    vdp = results["van_der_pol"]
    n_trials = v["n_systems"] * v["n_test"]
    assert len(vdp["systems"]) == v["n_systems"]
    for s in vdp["systems"]:
        assert 0 <= s["mu"] <= 1
        assert s["n_pairs"] == v["n_train_traj"] * round(v["train_duration_s"] / v["dt"])
        assert s["n_fit_pool"] + s["n_validation"] == s["n_pairs"]
        assert [c["m"] for c in s["cells"]] == list(v["m_values"])
        for c in s["cells"]:
            for mode in ("paper_described", "faithful"):
                k = c["koopman"][mode]
                assert k["n_fit_pairs"] == c["m"] and k["n_validation_pairs"] == s["n_validation"]
                assert k["gamma"] >= 0 and k["spectral_radius_Kp"] == pytest.approx(vdp["kp"]["spectral_radius"])
            assert 0 <= c["koopman"]["faithful"]["gamma"] <= 1
    for name in ("id", "ood"):
        block = vdp["tests"][name]
        assert block["n_trials_per_m"] == n_trials and block["m"] == list(v["m_values"])
        assert set(block["methods"]) == set(cfgs.METHODS)
        for entry in block["methods"].values():
            assert len(entry["n_catastrophic"]) == len(v["m_values"])
            for c, r in zip(entry["n_catastrophic"], entry["catastrophic_rate"]):
                assert 0 <= c <= n_trials and r == pytest.approx(c / n_trials)


def test_runs_are_logged(quick_run):
    """Seeds, boxes, sample counts, K_p's spectral radius and gamma are in the results."""
    _, results, _ = quick_run
    assert results["seeds"]["master"] == 0 and "SeedSequence" in results["seeds"]["derivation"]
    p, v = results["config"]["pendulum"], results["config"]["van_der_pol"]
    config = _config(results)
    assert p["kp_state_box"] == [-10.0, 10.0] and p["kp_samples"] == config.pendulum.kp_samples
    assert v["kp_state_box"] == [-2.5, 2.5] and v["kp_samples"] == config.van_der_pol.kp_samples
    assert results["pendulum_cart"]["kp"]["spectral_radius"] > 0.9
    for case in results["pendulum_cart"]["cases"].values():
        assert {"gamma", "ridge", "spectral_radius_Kc", "spectral_radius_Kp"} <= set(case["koopman"]["faithful"])
        assert "residual__lift" in case["hybrid_selection"]["hybrid"]["best_params"]
        grid = config.hybrid_grid
        assert len(case["hybrid_selection"]["hybrid"]["grid"]) == len(grid.lambda_r) * len(grid.lift_z)
        assert case["hybrid_selection"]["hybrid"]["best_params"]["clip_x"] == dict(grid.fixed)["clip_x"]
        assert "clip_x" not in case["hybrid_selection"]["hybrid_unclipped"]["best_params"]
        assert len(case["template_mismatch_rms"]) == 2
        assert set(case["noise_free_hybrid"]["tests"]) == set(case["horizons"])
    for s in results["van_der_pol"]["systems"]:
        nf = s["noise_free_hybrid"]
        assert nf["m"] == v["m_values"][-1] and set(nf["tests"]) == {"id", "ood"}
        assert all(len(t["rmse"]) == v["n_test"] for t in nf["tests"].values())


def test_report_states_protocol_and_comparison(quick_run):
    out, results, _ = quick_run
    report = (out / "report.md").read_text()
    for text in ("Reduced protocol (quick preset)", "**Catastrophic** = the rollout did not complete",
                 "paper: HYBRID / K_c", "3.835 / 4.144", "Where our numbers differ from the paper's",
                 "spectral radius", "Ablation", "noise-free", "Analysis (computed from this run)"):
        assert text in report, text
    for name in results["figures"].values():
        assert f"({name})" in report


# ---------------------------------------------------------------------------- regression pin
#: Headline numbers of the quick preset, seed 0 (measured 2026-12-13). Rates are pinned to within
#: one trial; RMSEs to 2 % (they go through long nonlinear rollouts).
QUICK_PIN = {
    "pendulum": {
        # (case, horizon, side): (completion, catastrophic, median shared-prefix RMSE) vs K_c paper_described
        ("F1", "4s", "hybrid"): (1.0, 0.0, 0.677),
        ("F1", "4s", "baseline"): (1.0, 0.0, 0.738),
        ("F1", "30s", "hybrid"): (1.0, 0.0, 0.440),
        ("F1", "30s", "baseline"): (1.0, 0.0, 1.172),
        ("F10", "4s", "hybrid"): (1.0, 0.0, 0.556),
        ("F10", "4s", "baseline"): (0.9, 0.1, 0.481),
        ("F10", "30s", "hybrid"): (1.0, 0.0, 0.275),
        ("F10", "30s", "baseline"): (1.0, 0.0, 0.279),
    },
    # Van der Pol OOD catastrophic counts per m (15 trials each)
    "vdp_ood": {"hybrid": [0, 0, 0], "hybrid_unclipped": [5, 2, 0], "kc_paper_described": [3, 0, 0],
                "kc_faithful": [5, 2, 1]},
}


@pytest.mark.slow
def test_quick_headline_numbers_regression(tmp_path_factory):
    _, results, _ = _run("quick", tmp_path_factory)
    n = results["config"]["pendulum"]["n_test"]
    for (case, hkey, side), (comp, cat, med) in QUICK_PIN["pendulum"].items():
        s = results["pendulum_cart"]["cases"][case]["horizons"][hkey]["pairs"]["hybrid"]["kc_paper_described"][side]
        where = (case, hkey, side)
        assert s["completion_rate"] == pytest.approx(comp, abs=1 / n + 1e-9), where
        assert s["catastrophic_rate"] == pytest.approx(cat, abs=1 / n + 1e-9), where
        assert s["median_rmse"] == pytest.approx(med, rel=0.02), where
    ood = results["van_der_pol"]["tests"]["ood"]["methods"]
    for k, counts in QUICK_PIN["vdp_ood"].items():
        assert np.abs(np.array(ood[k]["n_catastrophic"]) - counts).max() <= 1, (k, ood[k]["n_catastrophic"])


# ---------------------------------------------------------------------------- helpers
def test_piecewise_linear_force_waypoints_and_bounds():
    rng = np.random.default_rng(3)
    u = bdata.piecewise_linear_force(rng, 4, 200, 0.02, 1.5, 2.0)
    assert u.shape == (4, 201, 1) and np.abs(u).max() <= 1.5
    # linear between waypoints (every 100 samples): second differences vanish inside a segment
    d2 = np.diff(u[:, :, 0], 2, axis=1)
    inside = np.ones(199, bool)
    inside[[98, 99]] = False  # the kink at t = 2 s
    assert np.abs(d2[:, inside]).max() < 1e-12


def test_noise_spares_the_initial_state():
    x = np.zeros((3, 50, 2))
    y = bdata.add_noise(np.random.default_rng(0), x, 0.1)
    assert np.all(y[:, 0] == 0) and 0.08 < y[:, 1:].std() < 0.12


def test_mark_divergence_fails_from_the_first_large_state():
    x = np.ones((2, 5, 2))
    x[0, 2] = 1e7
    x[1, 3] = np.inf
    out = scoring.mark_divergence(x, 1e6)
    assert np.isnan(out[0, 2:]).all() and np.isfinite(out[0, :2]).all()
    assert np.isnan(out[1, 3:]).all() and np.isfinite(out[1, :3]).all()


def test_saturated_trials_flags_rollouts_at_the_state_bound():
    from anchortools import Trajectories, make_predictor
    from anchortools.models.anchors import prior_from_plant
    from fmu_models import VanDerPol, VanDerPolParams

    plant = VanDerPol(VanDerPolParams(mu=0.5, input_gain=0.0))
    u = np.ones((2, 51, 1))
    train = Trajectories(plant.simulate_batch(u, np.array([[1.0, 0.0], [-1.0, 0.5]])), u, plant.dt)
    model = make_predictor("physics_hybrid", anchor__function=prior_from_plant(plant), clip_x=2.0).fit(trajectories=train)
    pred = model.rollout(np.array([[0.5, 0.0], [50.0, 0.0]]), np.ones((2, 10, 1)))
    assert scoring.saturated_trials(model, pred).tolist() == [False, True]
    unclipped = make_predictor("physics_hybrid", anchor__function=prior_from_plant(plant)).fit(trajectories=train)
    assert not scoring.saturated_trials(unclipped, pred).any()


def test_presets_differ_only_where_the_report_says():
    quick, paper = cfgs.PRESETS["quick"], cfgs.PRESETS["paper"]
    assert paper.reductions == () and len(quick.reductions) == 2
    assert paper.van_der_pol.m_values == tuple(range(300, 1200, 100)) and paper.van_der_pol.n_systems == 9
    assert paper.pendulum.kp_samples == 1_000_000 and paper.pendulum.n_test == 10
    assert quick.pendulum.horizons_s == paper.pendulum.horizons_s == (4.0, 30.0)


# ---------------------------------------------------------------------------- bad arguments
def test_bad_arguments_give_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown preset 'huge'.*paper.*quick"):
        bm.reproduce_benchmarks(tmp_path, preset="huge")
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        bm.reproduce_benchmarks(tmp_path, seed=-1)
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        bm.reproduce_benchmarks(tmp_path, seed=1.5)
    with pytest.raises(TypeError, match="config must be a BenchmarkConfig"):
        bm.reproduce_benchmarks(tmp_path, config={"pendulum": None})
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    with pytest.raises(ValueError, match="exists and is not a folder"):
        bm.reproduce_benchmarks(afile)
    assert not (tmp_path / "results.json").exists()


def test_van_der_pol_m_larger_than_the_fit_pool_is_refused(tmp_path):
    cfg = cfgs.BenchmarkConfig(
        pendulum=cfgs.PendulumProtocol(kp_samples=1000, force_bounds=(1.0,), horizons_s=(0.2,), n_train=2,
                                     train_duration_s=1.0, n_test=2),
        van_der_pol=cfgs.VanDerPolProtocol(n_systems=1, n_train_traj=1, train_duration_s=2.0, m_values=(300,)),
    )
    with pytest.raises(ValueError, match="m = 300 exceeds the 90 fit pairs"):
        bm.reproduce_benchmarks(tmp_path, config=cfg, progress=False)


def test_cli_rejects_bad_arguments(capsys):
    with pytest.raises(SystemExit):
        main(["reproduce", "benchmarks", "--preset", "huge", "--out", "/tmp/unused"])
    assert "invalid choice: 'huge'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["reproduce", "benchmarks", "--preset", "quick"])
    assert "--out" in capsys.readouterr().err
    assert main(["reproduce", "benchmarks", "--out", "/tmp/unused", "--seed", "-3"]) == 2
    assert "--seed must be >= 0" in capsys.readouterr().err


def test_record_examples_writes_verifiable_recordings(tmp_path):
    from anchortools.io.recording import rerun_command, rerun_env
    from anchortools.studies.benchmarks import record_examples
    from anchortools.studies.benchmarks_config import PRESETS

    rng = np.random.default_rng(0)
    truth = rng.normal(size=(2, 6, 2))
    preds = {"hybrid": truth + 0.1, "kc_faithful": np.where(np.arange(6)[None, :, None] < 4, truth, np.nan)}
    pend = {"moderate": {"u": rng.normal(size=(2, 5)), "truth": truth, "preds": preds}}
    vdp = {"ood": {"truth": truth, "preds": preds, "mu": 0.5, "m": 300}}
    n = record_examples(tmp_path, pend, vdp, PRESETS["quick"])
    files = sorted(tmp_path.rglob("*.rrd"))
    assert n == len(files) == 4
    assert {f.parent.name for f in files} == {"pendulum_cart_moderate", "van_der_pol_ood"}
    proc = subprocess.run(rerun_command() + ["rrd", "verify", *map(str, files)], capture_output=True, text=True,
                          env=rerun_env())
    assert proc.returncode == 0, proc.stderr
