"""Every ``--data`` command checks the data set against what it needs, in one line, before it
does any work or writes anything (issue 26, item 5: ``reproduce continuum --data`` on a
soft-tail data set was a 44-line ``KeyError`` traceback, exit 1, with stage files left behind)."""

from __future__ import annotations

import numpy as np
import pytest

from anchortools import make_predictor, save_predictor
from anchortools.cli import main
from anchortools.data.dataset_files import FILE_D2, FILE_TEST, FILE_TRAIN
from anchortools.studies.softtail_protocol import SwitchingProtocol, generate_softtail_dataset
from anchortools.studies.synthetic import make_synthetic_dataset
from fmu_models.dataset_writers import write_equilibria_file, write_trajectories_file

TINY = SwitchingProtocol("tiny", levels=(0.6, 1.0), train_runs=2, test_runs=1, in_distribution_runs=1, train_s=8.0,
                         test_s=4.0, d2_levels=6, d2_repeats=1)


@pytest.fixture(scope="module")
def tail(tmp_path_factory):
    return generate_softtail_dataset(tmp_path_factory.mktemp("tail") / "data", TINY, seed=3)


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    """A 144-state arm data set (the continuum arm's layout) and a predictor fitted on it."""
    equilibria, train, test = make_synthetic_dataset(n_equilibria=40, n_train=3, n_test=2, n_steps=12, seed=1)
    data = tmp_path_factory.mktemp("arm") / "data"
    data.mkdir()
    attrs = {"layout": test.layout.to_dict()}
    write_equilibria_file(data / FILE_D2, equilibria.u, equilibria.x, attrs)
    write_trajectories_file(data / FILE_TRAIN, train.x, train.u, train.dt, attrs)
    write_trajectories_file(data / FILE_TEST, test.x, test.u, test.dt, attrs)
    model = data.parent / "hybrid.npz"
    save_predictor(make_predictor("hybrid").fit(train, equilibria), model)
    return data, model


def _refused(capsys, argv, command):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"anchortools {command}: error: "), err
    return err[0]


def test_the_continuum_study_refuses_a_soft_tail_data_set(tail, tmp_path, capsys):
    out = tmp_path / "run"
    line = _refused(capsys, ["reproduce", "continuum", "--data", str(tail), "--out", str(out), "--quiet"],
                    "reproduce continuum")
    assert line == (f"anchortools reproduce continuum: error: {tail}: the continuum study needs backbone positions "
                    "in the state (a layout with the field 'p', as the continuum arm's); this data set has 1 "
                    "state(s) (theta) with fields none and 2 input(s); for the soft tail use `anchortools "
                    "reproduce softtail --data`")
    assert not out.exists()


def test_the_soft_tail_study_refuses_an_arm_data_set(arm, tmp_path, capsys):
    data, _ = arm
    out = tmp_path / "run"
    line = _refused(capsys, ["reproduce", "softtail", "--data", str(data), "--out", str(out), "--quiet"],
                    "reproduce softtail")
    assert line == (f"anchortools reproduce softtail: error: {data}: the soft-tail study needs one state (the "
                    "measured angle) and two pump inputs, got n_x = 144, n_u = 3; for the continuum arm use "
                    "`anchortools reproduce continuum --data`")
    assert not out.exists()


def test_record_refuses_a_predictor_of_another_plant(arm, tail, tmp_path, capsys):
    _, model = arm
    out = tmp_path / "rrd"
    line = _refused(capsys, ["record", "--data", str(tail), "--model", str(model), "--out", str(out)], "record")
    assert line.endswith("was fitted for n_x=144, n_u=3 but the data set has n_x=1, n_u=2")
    assert not out.exists()
