import numpy as np
import pytest

from anchortools import Trajectories, make_predictor
from anchortools.analysis.selection import one_step_rmse, rollout_rmse, select_hyperparameters


def test_one_step_rmse_is_zero_for_an_exact_model(linear_data):
    equilibria, train = linear_data
    p = make_predictor("hybrid", anchor__alpha=1e-10, residual__alpha=1e-10).fit(equilibria=equilibria, trajectories=train)
    assert one_step_rmse(p, train) < 1e-9


def test_selection_prefers_the_unbiased_penalty_and_ignores_test_data(linear_data):
    equilibria, train = linear_data
    fit, val = train.split([0.75, 0.25], seed=0)
    result = select_hyperparameters(
        "hybrid", {"residual__alpha": [1e-8, 1e3]}, equilibria=equilibria, train=fit, validation=val, fixed={"beta": 0.5}
    )
    assert result.best_params == {"beta": 0.5, "residual__alpha": 1e-8}
    assert [row[0]["residual__alpha"] for row in result.table] == [1e-8, 1e3]
    assert result.table[0][1] < result.table[1][1]
    assert result.to_dict()["best_params"]["residual__alpha"] == 1e-8


def test_selection_summary_is_json_even_with_a_physics_prior(linear_plant, linear_data):
    import json

    _, train = linear_data
    fit, val = train.split([0.75, 0.25], seed=0)
    result = select_hyperparameters(
        "physics_hybrid", {"residual__alpha": [1e-6, 1.0]}, equilibria=None, train=fit, validation=val,
        fixed={"anchor__function": linear_plant.one_step_function()},
    )
    assert "Function" in json.loads(json.dumps(result.to_dict()))["best_params"]["anchor__function"]


def test_selection_errors(linear_data):
    equilibria, train = linear_data
    with pytest.raises(ValueError, match="grid is empty"):
        select_hyperparameters("hybrid", {}, equilibria=equilibria, train=train, validation=train)
    with pytest.raises(ValueError, match="no parameter"):
        select_hyperparameters("hybrid", {"gamma": [1]}, equilibria=equilibria, train=train, validation=train)


def test_rollout_rmse_is_zero_for_an_exact_model_and_inf_for_a_divergent_one(linear_data):
    equilibria, train = linear_data
    exact = make_predictor("hybrid", anchor__alpha=1e-10, residual__alpha=1e-10).fit(equilibria=equilibria, trajectories=train)
    assert rollout_rmse(exact, train) < 1e-8
    diverging = make_predictor("residual", residual__alpha=1e-10).fit(train)
    diverging.residual_.coef_ = diverging.residual_.coef_ * 1e3  # a map that blows up in a few steps
    assert rollout_rmse(diverging, train) == float("inf")


def test_rollout_criterion_scores_every_grid_point_by_its_rollout(linear_data):
    equilibria, train = linear_data
    fit, val = train.split([0.75, 0.25], seed=0)
    grid = {"residual__alpha": [1e-8, 10.0, 1e3]}
    result = select_hyperparameters("hybrid", grid, equilibria=equilibria, train=fit, validation=val, criterion="rollout")
    for params, score in result.table:
        refit = make_predictor("hybrid", **params).fit(equilibria=equilibria, trajectories=fit)
        assert score == pytest.approx(rollout_rmse(refit, val), rel=1e-12)
    assert result.best_params["residual__alpha"] == 1e-8
    assert result.to_dict()["criterion"] == "rollout" and "rollout_rmse" in result.to_dict()["table"][0]
    with pytest.raises(ValueError, match="unknown criterion"):
        select_hyperparameters("hybrid", grid, equilibria=equilibria, train=fit, validation=val, criterion="bogus")
