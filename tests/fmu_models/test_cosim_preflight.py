"""``anchortools cosim`` checks everything before it simulates (issue 13, Bad 4 and Poor):
each bad option or input file is one line ``anchortools cosim: error: ...`` with exit code 2,
and nothing is written."""

from __future__ import annotations

import pytest

pytest.importorskip("fmpy")

from anchortools.cli import main  # noqa: E402
from fmu_models.packaging import build_fmu  # noqa: E402
from fmu_models.packaging.cosim import MAX_SAMPLES, check_run, read_fmu_description  # noqa: E402


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return build_fmu("van_der_pol", tmp_path_factory.mktemp("fmu"), fmi_version=2, kind="cs")  # dt = 0.02 s


def _files(tmp_path):
    (tmp_path / "ragged.csv").write_text("time,u\n0,1\n0.5,2,3\n")
    (tmp_path / "binary.csv").write_bytes(b"time,u\n\x00\x01\x02\xff")
    (tmp_path / "latin.csv").write_bytes(b"time,u\n0,\xe91\n")
    (tmp_path / "text.csv").write_text("time,u\n0,1\n0.5,abc\n")
    (tmp_path / "back.csv").write_text("time,u\n0,1\n0.5,2\n0.25,3\n")
    (tmp_path / "text.fmu").write_text("not an FMU\n")


CASES = [
    # Bad 4: an output interval <= 0 ran unbounded (20 GB, OOM killer)
    (["--output-interval", "0"], "--output-interval must be a positive number of seconds, got 0.0"),
    (["--output-interval", "-1"], "--output-interval must be a positive number of seconds, got -1.0"),
    (["--output-interval", "nan"], "--output-interval must be a positive number of seconds, got nan"),
    # stop times: 0 said "output times are not uniform"; one off the sample period said nothing
    (["--stop-time", "0"], "--stop-time (0.0 s) must be after the start time (0.0 s)"),
    (["--stop-time", "inf"], "--stop-time must be a finite number of seconds, got inf"),
    (["--stop-time", "0.03"], "not a whole number of the FMU's sample period 0.02 s (a trajectory has one sample "
                              "period): use a stop time of 0.02 or 0.04 s"),
    (["--stop-time", "1", "--output-interval", "0.03"], "--output-interval 0.03 s is not a multiple of the FMU's "
                                                        "sample period 0.02 s"),
    (["--stop-time", "1e6"], f"the run would record 50000001 samples (1000000.0 s / 0.02 s; at most {MAX_SAMPLES})"),
    # --set of a variable the FMU does not have raised a bare Exception
    (["--set", "bogus=1"], "the FMU has no variable 'bogus' to set (settable: x1, x2, u, mu, input_gain)"),
    (["--set", "mu"], "--set expects NAME=VALUE, got 'mu'"),
    (["--set", "mu=nan"], "--set mu: 'nan' is not finite"),
    # waveform index 1.5 was accepted
    (["--waveform", "1,1,0,1.5"], "the waveform index M must be an integer 1, 2 or 3, got 1.5"),
    (["--waveform", "1,1,0"], "--waveform expects four finite numbers A,F,PHI,M, got '1,1,0'"),
    (["--t-ramp", "-1", "--waveform", "1,1,0,1"], "--t-ramp must be a finite duration >= 0 s, got -1.0"),
    # CSV inputs: a ragged row was "non-numeric", a binary file was not named
    (["--input", "{tmp}/ragged.csv"], "{tmp}/ragged.csv line 3: 3 values, the header has 2 columns"),
    (["--input", "{tmp}/binary.csv"], "{tmp}/binary.csv: not a text CSV file (it holds NUL bytes: a binary file?)"),
    (["--input", "{tmp}/latin.csv"], "{tmp}/latin.csv: not a text CSV file (byte 9 is not UTF-8)"),
    (["--input", "{tmp}/text.csv"], "{tmp}/text.csv line 3, column 'u': 'abc' is not a number"),
    (["--input", "{tmp}/back.csv"], "{tmp}/back.csv line 4: time 0.25 s is before the previous row's 0.5 s"),
    (["--input", "{tmp}/absent.csv"], "absent.csv"),
]


@pytest.mark.parametrize("options, message", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_bad_options_are_one_line_before_anything_runs(fmu, tmp_path, capsys, options, message):
    _files(tmp_path)
    out = tmp_path / "out.h5"
    options = [o.replace("{tmp}", str(tmp_path)) for o in options]
    assert main(["cosim", str(fmu), *options, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("anchortools cosim: error: "), err
    assert message.replace("{tmp}", str(tmp_path)) in err[0]
    assert not out.exists()


def test_a_text_or_truncated_fmu_is_named(fmu, tmp_path, capsys):
    _files(tmp_path)
    (tmp_path / "truncated.fmu").write_bytes(fmu.read_bytes()[:4000])
    (tmp_path / "empty.fmu").write_bytes(b"")
    for name in ("text.fmu", "truncated.fmu", "empty.fmu"):
        assert main(["cosim", str(tmp_path / name), "--out", str(tmp_path / "o.h5")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"anchortools cosim: error: {tmp_path / name} is not an FMU (not a zip archive: a text file or a "
                       "truncated download?)"]
    assert main(["cosim", str(tmp_path / "absent.fmu"), "--out", str(tmp_path / "o.h5")]) == 2
    assert capsys.readouterr().err.strip() == f"anchortools cosim: error: no FMU file at {tmp_path / 'absent.fmu'}"


def test_the_library_checks_the_same(fmu):
    md = read_fmu_description(fmu)
    assert check_run(md, start_time=0.0, stop_time=2.0, output_interval=0.04, start_values={"mu": 1.0}) == 50
    with pytest.raises(ValueError, match="sample period 0.02 s"):
        check_run(md, start_time=0.0, stop_time=2.01, output_interval=None, start_values={})


def test_out_a_folder_is_one_line_before_the_run(fmu, tmp_path, capsys):
    """issue 26, Poor: `cosim --out DIR` failed after the run, naming a temporary file."""
    assert main(["cosim", str(fmu), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"anchortools cosim: error: --out {tmp_path} is a folder; give the name of the HDF5 file to "
                   f"write (e.g. {tmp_path / 'cosim.h5'})"]
    assert list(tmp_path.iterdir()) == []
