"""One error format and exit code for every command (issue 13, Poor): ``anchortools <command>:
error: <one line>`` on stderr and exit code 2; one progress flag; ``demo --out FILE`` refused
before the demo runs; a failed study leaves no empty output folder."""

from __future__ import annotations

import argparse

import pytest

from anchortools.cli import build_parser, main


def _one_error_line(capsys, command):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"anchortools {command}: error: "), err
    return err[0]


def test_every_command_reports_errors_alike(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    cases = [
        (["data", "info", str(tmp_path / "absent")], "data info"),
        (["record", "--data", str(tmp_path), "--model", str(tmp_path / "absent.npz"), "--out", str(tmp_path / "r")],
         "record"),
        (["fmu", "build", "nope", "--out", str(tmp_path)], "fmu build"),
        (["reproduce", "continuum", "--data", str(tmp_path / "absent"), "--out", str(tmp_path / "o")],
         "reproduce continuum"),
        (["reproduce", "benchmarks", "--seed", "-1", "--out", str(tmp_path / "o")], "reproduce benchmarks"),
        (["reproduce", "softtail", "--data", str(tmp_path / "absent"), "--out", str(tmp_path / "o")],
         "reproduce softtail"),
        (["data", "import", "--csv", str(tmp_path / "absent.csv"), "--inputs", "u", "--states", "x", "--static",
          "--out", str(tmp_path / "o")], "data import"),
        (["generate", "--plant", "nope", "--out", str(tmp_path / "g")], "generate"),
        (["cosim", str(tmp_path / "file"), "--out", str(tmp_path / "c.h5")], "cosim"),
        (["demo", "--out", str(tmp_path / "file")], "demo"),
    ]
    for argv, command in cases:
        assert main(argv) == 2, argv
        _one_error_line(capsys, command)
    assert not (tmp_path / "o").exists()


def test_demo_out_is_checked_before_the_demo_runs(tmp_path, capsys):
    (tmp_path / "results").write_text("a file")
    def not_run(*args, **kwargs):
        raise AssertionError("the demo started before --out was checked")

    # the demo's first steps (data, study) are never reached: no timing, the property itself
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("anchortools.studies.synthetic.make_synthetic_dataset", not_run)
        mp.setattr("anchortools.analysis.study.run_study", not_run)
        assert main(["demo", "--out", str(tmp_path / "results")]) == 2
    line = _one_error_line(capsys, "demo")
    assert f"--out {tmp_path / 'results'} is a file, not a folder" in line
    assert main(["demo", "--out", str(tmp_path / "results" / "sub")]) == 2
    assert "is a file, not a folder" in _one_error_line(capsys, "demo")


@pytest.mark.parametrize("argv", [["generate", "--out", "x"], ["reproduce", "continuum", "--out", "x"],
                                  ["reproduce", "benchmarks", "--out", "x"]])
def test_one_progress_flag_with_an_alias(argv):
    parser = build_parser()
    assert parser.parse_args(argv).no_progress is False
    assert parser.parse_args([*argv, "--no-progress"]).no_progress is True
    assert parser.parse_args([*argv, "--quiet"]).no_progress is True


def test_a_failed_study_leaves_no_empty_output_folder(tmp_path):
    from anchortools.cli.reproduce import _remove_if_left_empty

    with pytest.raises(ValueError), _remove_if_left_empty(tmp_path / "new"):
        (tmp_path / "new").mkdir()
        raise ValueError("the data set cannot be read")
    assert not (tmp_path / "new").exists()
    (tmp_path / "kept").mkdir()
    with pytest.raises(ValueError), _remove_if_left_empty(tmp_path / "kept"):
        raise ValueError("x")
    assert (tmp_path / "kept").is_dir()


def test_rollouts_of_no_step_or_no_trajectory(linear_data):
    import numpy as np

    from anchortools import make_predictor

    equilibria, train = linear_data
    for name in ("hybrid", "neural_hybrid", "physics_hybrid"):
        extra = {"anchor__hidden_layer_sizes": (4,), "anchor__max_iter": 5} if name.startswith("neural") else {}
        if name.startswith("physics"):
            import casadi as ca

            x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
            extra = {"anchor__function": ca.Function("f", [x, u], [0.5 * x + ca.vertcat(u, u, u)])}
        p = make_predictor(name, **extra).fit(train, equilibria)
        x0 = train.x[:3, 0]
        out = p.rollout(x0, np.zeros((3, 0, 2)))  # T = 0 was a reshape error
        assert out.shape == (3, 1, 6) and np.array_equal(out[:, 0], x0)
        assert p.rollout(np.zeros((0, 6)), np.zeros((0, 5, 2))).shape == (0, 6, 6)  # n = 0
        assert p.step(np.zeros((0, 6)), np.zeros((0, 2))).shape == (0, 6)


def test_ctrl_c_is_one_line_and_warnings_carry_no_source(tmp_path, capsys, monkeypatch):
    import warnings

    import anchortools.studies.softtail as softtail

    def interrupted(*args, **kwargs):
        warnings.warn("a part was unreadable; recomputing it", stacklevel=1)
        raise KeyboardInterrupt

    monkeypatch.setattr(softtail, "reproduce_softtail", interrupted)
    assert main(["reproduce", "softtail", "--out", str(tmp_path / "o")]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["warning: a part was unreadable; recomputing it",
                   "anchortools reproduce: interrupted; run the same command again to resume what it had finished"]
    assert not (tmp_path / "o").exists()  # nothing written before the interruption: no empty folder


def _leaf_commands(parser, prefix=()):
    """Every runnable command as its argv prefix, e.g. ("reproduce", "continuum")."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [prefix]
    out = []
    for name, sub in subs[0].choices.items():
        out += _leaf_commands(sub, (*prefix, name))
    return out


def test_usage_errors_are_one_line_for_every_command(capsys):
    """issue 26, Poor: argparse printed its usage block before the error line."""
    commands = _leaf_commands(build_parser(["--help"]))
    assert ("reproduce", "softtail") in commands and ("data", "import") in commands and len(commands) >= 12
    for argv in [*commands, ("reproduce",), ("data",)]:
        with pytest.raises(SystemExit) as exc:
            main([*argv, "--no-such-option"])
        assert exc.value.code == 2, argv
        line = _one_error_line(capsys, " ".join(argv))
        assert "usage:" not in line and line.endswith(f"(see anchortools {' '.join(argv)} --help)"), line
