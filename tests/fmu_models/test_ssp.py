"""SSP 1.0 systems (fmu_models.packaging.ssp): a two-FMU feedback system runs through libcosim and
through an fmucontainer with identical results, parameter values apply, and bad files are
refused in one line."""

import zipfile

import numpy as np
import pytest

import anchortools.cli as cli
from fmu_models.packaging.importers import fmucontainer_exe, libcosim_available
from fmu_models.packaging.ssp import SSPError, read_ssp, run_ssp, side_by_side_ssp, write_ssp
from anchortools.data.dataset_files import read_trajectories_file
from fmu_testing import cached_fmu

needs_engines = pytest.mark.skipif(not libcosim_available() or fmucontainer_exe() is None,
                                   reason="libcosimpy and fmu-manipulation-toolbox are needed")


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    """Van der Pol driven by the pendulum's angle, the pendulum forced by x1 (both FMI 2.0, dt 0.02 s)."""
    path = tmp_path_factory.mktemp("ssp") / "loop.ssp"
    return write_ssp(path, {"vdp": cached_fmu("van_der_pol", 2), "cart": cached_fmu("pendulum_cart", 2)},
                     [("vdp.x1", "cart.u"), ("cart.phi", "vdp.u")], parameters={"vdp.mu": 0.5},
                     stop_time=1.0, step_size=0.02)


def test_read_back(system):
    s = read_ssp(system)
    assert list(s.components) == ["vdp", "cart"] and s.fmi_versions == {2}
    assert s.components["vdp"].parameters == {"mu": 0.5} and s.step_size == 0.02 and s.stop_time == 1.0
    assert s.outputs() == ["vdp.x1", "vdp.x2", "cart.phi", "cart.phidot", "cart.tip.p[1]", "cart.tip.p[2]"]


@needs_engines
def test_libcosim_and_container_agree_exactly(system, tmp_path):
    a = run_ssp(system, engine="libcosim")
    b = run_ssp(system, engine="container")
    assert a.values.shape == (50, 6) and np.array_equal(a.time, b.time)
    assert np.array_equal(a.values, b.values)  # the same FMUs, the same Jacobi coupling
    assert np.isfinite(a.values).all() and np.abs(a["cart.phi"]).max() > 1e-3  # the loop is closed
    other = write_ssp(tmp_path / "mu1.ssp", {"vdp": cached_fmu("van_der_pol", 2), "cart": cached_fmu("pendulum_cart", 2)},
                      [("vdp.x1", "cart.u"), ("cart.phi", "vdp.u")], parameters={"vdp.mu": 1.5}, stop_time=1.0)
    assert not np.allclose(run_ssp(other, engine="libcosim")["vdp.x2"], a["vdp.x2"])  # the parameter value applies


@needs_engines
def test_system_inputs_drive_both_components(tmp_path):
    """Side by side, the same plant twice: the two copies agree with each other under the same input."""
    vdp = cached_fmu("van_der_pol", 2)
    path = side_by_side_ssp(tmp_path / "sbs.ssp", vdp, vdp, stop_time=0.4)
    u = 0.5 * np.sin(np.arange(21))
    for engine in ("libcosim", "container"):
        r = run_ssp(path, inputs={"u": u}, engine=engine)
        assert np.array_equal(r["plant.x2"], r["surrogate.x2"]) and np.array_equal(r.u[:, 0], u[1:])
    with pytest.raises(ValueError, match="need signals"):
        run_ssp(path)


@needs_engines
def test_cosim_runs_an_ssp_file_from_the_command_line(system, tmp_path, capsys):
    """``anchortools cosim SYSTEM.ssp --out F.h5``: the stored trajectory is the engine's run."""
    out = tmp_path / "loop.h5"
    assert cli.main(["cosim", str(system), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == (
        f"{out}: 50 samples of 6 outputs of 2 FMUs, step 0.02 s, t = 0.02 .. 1 s (libcosim)")
    x, _, dt, info = read_trajectories_file(out)
    ref = run_ssp(system, engine="libcosim")
    assert dt == pytest.approx(0.02) and np.array_equal(x[0], ref.values)
    assert info["attrs"]["plant"]["state_names"] == list(ref.names) == info["attrs"]["layout"]["state_names"]


@needs_engines
def test_cosim_writes_the_ssp_file_it_runs(tmp_path, capsys):
    """``--ssp-from side-by-side PLANT OTHER`` writes the system first; the same FMU twice under
    the same waveform gives the same outputs on both engines."""
    vdp = str(cached_fmu("van_der_pol", 2))
    runs = {}
    for engine in ("libcosim", "container"):
        ssp, out = tmp_path / f"sbs_{engine}.ssp", tmp_path / f"sbs_{engine}.h5"
        assert cli.main(["cosim", str(ssp), "--ssp-from", "side-by-side", vdp, vdp, "--waveform", "0.5,1,0,1",
                         "--stop-time", "0.4", "--engine", engine, "--out", str(out)]) == 0, capsys.readouterr().err
        assert read_ssp(ssp).components.keys() == {"plant", "surrogate"}
        x, u, _, _ = read_trajectories_file(out)
        names = read_ssp(ssp).outputs()
        plant = x[0][:, [i for i, n in enumerate(names) if n.startswith("plant.")]]
        surrogate = x[0][:, [i for i, n in enumerate(names) if n.startswith("surrogate.")]]
        assert np.array_equal(plant, surrogate) and np.abs(u).max() > 0.1
        runs[engine] = x[0]
    assert np.array_equal(runs["libcosim"], runs["container"])
    assert cli.main(["cosim", str(tmp_path / "x.ssp"), "--ssp-from", "sideways", vdp, vdp, "--out",
                     str(tmp_path / "x.h5")]) == 2
    assert capsys.readouterr().err.strip() == ("anchortools cosim: error: --ssp-from KIND must be side-by-side or "
                                               "feedback, got 'sideways'")


def _edit(good, tmp_path, old, new, name="bad.ssp", drop=None):
    """A copy of the SSP file ``good`` with one text replacement in its SSD (or a file left out)."""
    out = tmp_path / name
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.namelist():
            if item == drop:
                continue
            data = zin.read(item)
            if item == "SystemStructure.ssd":
                text = data.decode()
                assert old in text, old
                data = text.replace(old, new, 1).encode()
            zout.writestr(item, data)
    return out


BAD = [
    ("missing FMU", None, None, "resources/cart.fmu", r"component 'cart': FMU 'resources/cart.fmu' is not in the archive"),
    ("unknown connector", 'startElement="vdp" startConnector="x1"', 'startElement="vdp" startConnector="x9"', None,
     r"connection vdp.x9 -> cart.u: unknown connector vdp.x9"),
    ("causality mismatch", 'startElement="cart" startConnector="phi" endElement="vdp" endConnector="u"',
     'startElement="cart" startConnector="phi" endElement="vdp" endConnector="x2"', None,
     r"causality mismatch in connection cart.phi -> vdp.x2: the end vdp.x2 is an output, not an input"),
    ("unit mismatch", 'startElement="vdp" startConnector="x1" endElement="cart" endConnector="u"',
     'startElement="cart" startConnector="tip.p[1]" endElement="cart" endConnector="u"', None,
     r"unit mismatch in connection cart.tip.p\[1\] -> cart.u: 'm' -> 'N'"),
    ("declared unit", '<ssd:Connector name="u" kind="input"><ssc:Real unit="N"/>',
     '<ssd:Connector name="u" kind="input"><ssc:Real unit="kPa"/>', None, r"unit mismatch: connector cart.u is declared in 'kPa'"),
    ("malformed XML", "</ssd:Connections>", "</ssd:Connection>", None, "not well-formed XML"),
    ("entity", '<?xml version="1.0" encoding="UTF-8"?>',
     '<?xml version="1.0"?><!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/passwd">]>', None, "DTDs and entity declarations"),
    ("parameter", '<ssv:Parameter name="mu">', '<ssv:Parameter name="time">', None,
     r"parameter value for vdp.time: it is an independent"),
]


@pytest.mark.parametrize("case,old,new,drop,message", BAD, ids=[b[0] for b in BAD])
def test_bad_files_are_refused_in_one_line(system, tmp_path, case, old, new, drop, message, capsys):
    bad = _edit(system, tmp_path, old or "<ssd:System", new or "<ssd:System", drop=drop)
    with pytest.raises(SSPError, match=message) as exc:
        read_ssp(bad)
    assert "\n" not in str(exc.value) and str(bad) in str(exc.value)
    assert cli.main(["cosim", str(bad), "--out", str(tmp_path / "r.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("anchortools cosim: error:") and "\n" not in err


def test_not_an_archive(tmp_path):
    (tmp_path / "x.ssp").write_text("<ssd:SystemStructureDescription/>")
    with pytest.raises(SSPError, match="not a zip file"):
        read_ssp(tmp_path / "x.ssp")
