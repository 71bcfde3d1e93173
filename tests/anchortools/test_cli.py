import json
import subprocess
import sys

import pytest

from anchortools import load_predictor
from anchortools.cli import main


def test_demo_end_to_end(tmp_path):
    """The README's main command on the quick preset: prints Table I, writes the results."""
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
    from anchortools.reproduction import benchmarks_config, continuum

    reproduce = next(a for a in build_parser()._subparsers._group_actions[0].choices.items() if a[0] == "reproduce")[1]
    studies = reproduce._subparsers._group_actions[0].choices
    for name, presets in (("continuum", continuum.PRESETS), ("benchmarks", benchmarks_config.PRESETS)):
        preset = next(a for a in studies[name]._actions if a.dest == "preset")
        assert sorted(preset.choices) == sorted(presets), name
