import json
import subprocess
import sys

import pytest

from anchortools import load_predictor
from anchortools.cli import main


@pytest.mark.slow
def test_demo_end_to_end(tmp_path):
    """``anchortools demo --preset quick`` in a fresh process: prints Table I, writes the results.
    The default run covers the same command on a tiny preset (test_demo_on_a_tiny_preset)."""
    proc = subprocess.run(
        [sys.executable, "-m", "anchortools", "demo", "--preset", "quick", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    for name in ("equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid"):
        assert name in proc.stdout
        load_predictor(tmp_path / f"{name}.npz")
    summary = json.loads((tmp_path / "results.json").read_text())
    assert set(summary) >= {"dataset", "hyperparameters", "table1", "certificates", "timings"}
    assert summary["table1"]["hybrid"]["completion_rate"] == 1.0


TINY_DEMO = {
    "data": {"n_equilibria": 150, "n_train": 6, "n_test": 3, "n_steps": 40},
    "mlp": {"anchor__hidden_layer_sizes": (8,), "anchor__max_iter": 20},
}


def test_demo_on_a_tiny_preset(tmp_path, capsys, monkeypatch):
    """The demo command (parsing, study, Table I, certificates, written files) in process, on a
    tiny synthetic data set and MLP so that it takes seconds."""
    from anchortools.cli import demo

    monkeypatch.setitem(demo.PRESETS, "quick", TINY_DEMO)
    assert main(["demo", "--preset", "quick", "--out", str(tmp_path), "--seed", "1"]) == 0
    stdout = capsys.readouterr().out
    assert "synthetic arm: D2 150/150 equilibria, D1 6/6 training and 3/3 OOD test trajectories of T = 40" in stdout
    assert "Stability certificate" in stdout and "wrote" in stdout
    for name in ("equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid"):
        assert name in stdout
        load_predictor(tmp_path / f"{name}.npz")
    summary = json.loads((tmp_path / "results.json").read_text())
    assert set(summary) >= {"dataset", "hyperparameters", "table1", "certificates", "timings"}
    assert set(summary["table1"]) == {"equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid"}


def test_help_and_unknown_command(capsys):
    assert main([]) == 2
    with pytest.raises(SystemExit):
        main(["frobnicate"])
    assert "invalid choice" in capsys.readouterr().err


def test_bad_input_is_one_line_not_a_traceback(tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    assert main(["reproduce", "continuum", "--out", str(a_file)]) == 2
    err = capsys.readouterr().err
    assert "is not a folder" in err and "Traceback" not in err


def test_reproduce_preset_choices_are_the_studies_presets():
    from anchortools.cli import build_parser
    from anchortools.studies import benchmarks_config, continuum

    reproduce = next(a for a in build_parser()._subparsers._group_actions[0].choices.items() if a[0] == "reproduce")[1]
    studies = reproduce._subparsers._group_actions[0].choices
    for name, presets in (("continuum", continuum.PRESETS), ("benchmarks", benchmarks_config.PRESETS)):
        preset = next(a for a in studies[name]._actions if a.dest == "preset")
        assert sorted(preset.choices) == sorted(presets), name


def test_help_texts_are_plain_text():
    from anchortools.cli.text import plain_text

    assert plain_text("Uses :mod:`anchortools.studies.synthetic`, :func:`~a.b` and ``--out DIR``.") == \
        "Uses anchortools.studies.synthetic, a.b and --out DIR."
