"""``anchortools fmu list|build`` and ``anchortools cosim`` end to end (ODE plant; the arm's CLI
path is the same code)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fmpy")

from anchortools.cli import main  # noqa: E402
from anchortools.data.dataset_files import read_trajectories_file  # noqa: E402


def test_fmu_list_prints_the_plants(capsys):
    assert main(["fmu", "list"]) == 0
    assert capsys.readouterr().out.split() == ["continuum_arm", "pendulum_cart", "soft_tail", "soft_tail_hardware",
                                                  "van_der_pol"]


def test_build_then_cosim_stores_a_trajectory_equal_to_the_native_run(tmp_path, capsys):
    from fmu_testing import native_ode

    assert main(["fmu", "build", "van_der_pol", "--out", str(tmp_path), "--fmi", "3", "--kind", "cs"]) == 0
    fmu = tmp_path / "van_der_pol_fmi3_cs.fmu"
    assert capsys.readouterr().out.strip() == str(fmu) and fmu.exists()
    csv = tmp_path / "in.csv"
    t = np.arange(101) * 0.02
    csv.write_text('"time","u"\n' + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(t, np.sin(3 * t))))
    out = tmp_path / "run" / "D1_fmu.h5"
    assert main(["cosim", str(fmu), "--input", str(csv), "--stop-time", "2.0", "--set", "mu=0.5", "--out", str(out)]) == 0
    x, u, dt, info = read_trajectories_file(out)
    assert x.shape == (1, 101, 2) and u.shape == (1, 101, 1) and dt == pytest.approx(0.02)
    assert info["attrs"]["plant"]["model_name"] == "van_der_pol" and info["attrs"]["plant"]["start_values"] == {"mu": 0.5}
    ref = native_ode("van_der_pol", {"mu": 0.5}).simulate(np.sin(3 * t)[:, None])
    assert np.abs(x[0] - ref.x).max() <= 1e-12 and np.allclose(u[0, :, 0], np.sin(3 * t), atol=1e-15)
    # a waveform input, and refusals with clear messages
    out2 = tmp_path / "wave.h5"
    assert main(["cosim", str(fmu), "--waveform", "0.5,0.3,0,2", "--stop-time", "1.0", "--out", str(out2)]) == 0
    assert read_trajectories_file(out2)[0].shape == (1, 51, 2)
    capsys.readouterr()
    assert main(["cosim", str(fmu), "--waveform", "1,1,0,1", "--waveform", "1,1,0,1", "--out", str(out2)]) == 2
    assert "one --waveform per input" in capsys.readouterr().err
    assert main(["cosim", str(fmu), "--set", "mu=-1", "--out", str(out2)]) == 2  # refused by the FMU
    assert main(["fmu", "build", "continuum_arm", "--out", str(tmp_path), "--fmi", "2", "--kind", "me"]) == 2
    assert "Model Exchange" in capsys.readouterr().err
    assert main(["fmu", "build", "nope", "--out", str(tmp_path)]) == 2


def _casadi_exported_vdp(tmp_path):
    """A foreign FMU: Van der Pol exported by CasADi's own DaeBuilder FMU exporter (FMI 3 ME, its
    own C wrapper), with the notes' patch (flat naming) so that it validates."""
    import casadi as ca

    from fmu_models.packaging.build import fmi_headers_dir

    cwd = Path.cwd()
    os.chdir(tmp_path)
    try:
        dae = ca.DaeBuilder("vdp_casadi")
        x1 = dae.add("x1", dict(start=1.0, initial="exact"))
        x2 = dae.add("x2", dict(start=0.0, initial="exact"))
        mu = dae.add("mu", "parameter", "tunable", dict(start=1.0))
        u = dae.add("u", "input", dict(start=0.0))
        dae.eq(dae.der(x1), x2)
        dae.eq(dae.der(x2), mu * (1 - x1**2) * x2 - x1 + u)
        files = dae.export_fmu({"no_warning": True})
        md = Path("modelDescription.xml")
        md.write_text(md.read_text().replace('variableNamingConvention="structured"', 'variableNamingConvention="flat"'))
        files = dae.compile_fmu(files, {"include_dirs": [str(fmi_headers_dir())]})
        return Path(dae.pack_fmu(files, {"path": str(tmp_path / "vdp_casadi.fmu")}))
    finally:
        os.chdir(cwd)


def test_cosim_runs_a_foreign_model_exchange_fmu(tmp_path, capsys):
    from scipy.integrate import solve_ivp

    fmu = _casadi_exported_vdp(tmp_path)
    out = tmp_path / "foreign.h5"
    assert main(["cosim", str(fmu), "--stop-time", "3.0", "--output-interval", "0.05", "--set", "mu=0.7",
                 "--set", "u=0.2", "--out", str(out)]) == 0
    x, u, dt, info = read_trajectories_file(out)
    assert x.shape == (1, 61, 2) and dt == pytest.approx(0.05)
    assert info["attrs"]["plant"]["state_names"] == ["x1", "x2"] and info["attrs"]["plant"]["kind"] == "me"
    ref = solve_ivp(lambda t, s: [s[1], 0.7 * (1 - s[0] ** 2) * s[1] - s[0] + 0.2], (0, 3), [1.0, 0.0],
                    t_eval=np.arange(61) * 0.05, rtol=1e-11, atol=1e-11)
    assert np.abs(x[0] - ref.y.T).max() < 1e-3  # FMPy's default CVode tolerance (1e-5)


def test_any_ode_plant_packages_without_extra_metadata(tmp_path):
    """A later ODE plant (here a damped linear oscillator defined in the test) builds, validates
    and simulates as natively, with default variable descriptions and no bounds."""
    from dataclasses import dataclass

    import casadi as ca
    import fmpy
    from fmpy.validation import validate_fmu

    from fmu_models.ode import ODEPlant
    from fmu_models.packaging import build_fmu_from_spec, fmu_spec

    @dataclass(frozen=True)
    class OscParams:
        k: float = 4.0
        d: float = 0.3

    class Oscillator(ODEPlant):
        name = "oscillator"
        n_x, n_u = 2, 1
        state_names = ("q", "v")
        params_type = OscParams
        default_x0 = (1.0, 0.0)

        @staticmethod
        def rhs_expr(x, u, p):
            return ca.vertcat(x[1], -p[0] * x[0] - p[1] * x[1] + u[0])

    plant = Oscillator()
    for version, kind in ((2, "cs"), (3, "me")):
        fmu = build_fmu_from_spec(fmu_spec(plant), plant, tmp_path, fmi_version=version, kind=kind)
        assert validate_fmu(str(fmu)) == []
    res = fmpy.simulate_fmu(str(tmp_path / "oscillator_fmi2_cs.fmu"), stop_time=1.0, start_values={"k": 9.0},
                            output=["q", "v"])
    ref = Oscillator(OscParams(k=9.0)).simulate(np.zeros((51, 1))).x
    assert np.abs(np.column_stack([res["q"], res["v"]]) - ref).max() <= 1e-12


def test_one_plant_naming_everywhere(tmp_path, capsys):
    """The catalogue's names are the only plant names: generate and fmu build share them and
    refuse the old hyphenated spelling in one line that names the plants."""
    from anchortools.data.generation import PLANTS, plant_factory_from_name
    from fmu_models.catalog import PLANTS as CATALOGUE
    from fmu_models.catalog import make_plant

    assert sorted(PLANTS) == sorted(CATALOGUE)
    for name in CATALOGUE:
        assert plant_factory_from_name(name)().name == make_plant(name).name == name
    with pytest.raises(ValueError, match=r"unknown plant 'continuum-arm' \(plant names use underscores: "
                                         r"'continuum_arm'\); known plants: continuum_arm, pendulum_cart, soft_tail, "
                                         r"soft_tail_hardware, van_der_pol"):
        plant_factory_from_name("continuum-arm")
    assert main(["generate", "--plant", "continuum-arm", "--out", str(tmp_path / "d"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "known plants: continuum_arm" in err
    assert main(["fmu", "build", "continuum-arm", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "'continuum_arm'" in err


@pytest.mark.parametrize("plant,version,kind", [("pendulum_cart", 3, "me"), ("pendulum_cart", 2, "cs"),
                                                ("continuum_arm", 3, "cs")])
def test_model_description_uses_the_spec_value_references(plant, version, kind):
    """One source of value references: the XML rows are FMUSpec.value_references(kind)."""
    import xml.etree.ElementTree as ET

    from fmu_models.catalog import make_plant
    from fmu_models.packaging import fmu_spec
    from fmu_models.packaging.model_description import model_description_xml

    spec = fmu_spec(make_plant(plant))
    root = ET.fromstring(model_description_xml(spec, version, kind, "{0}").encode())
    tag = "ScalarVariable" if version == 2 else "Float64"
    got = {v.get("name"): int(v.get("valueReference")) for v in root.iter(tag)}
    assert got == spec.value_references(kind)
    assert list(got.values()) == list(range(len(got)))
