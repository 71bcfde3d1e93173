import numpy as np
import pytest

from anchortools.analysis.study import StudyConfig, format_table, run_study
from anchortools.studies.synthetic import make_synthetic_dataset


def test_study_selects_on_validation_only_and_scores_everything(monkeypatch):
    eq, train, test = make_synthetic_dataset(n_equilibria=200, n_train=10, n_test=4, n_steps=40, seed=3)
    seen = []
    import anchortools.analysis.study as study

    real = study.select_hyperparameters

    def spy(name, grid, *, equilibria, train, validation, fixed, extra):
        seen.append((train.x.shape[0], validation.x.shape[0]))
        assert not any(np.array_equal(v, t) for v in validation.x for t in test.x)
        return real(name, grid, equilibria=equilibria, train=train, validation=validation, fixed=fixed, extra=extra)

    monkeypatch.setattr(study, "select_hyperparameters", spy)
    config = StudyConfig(predictors=("equilibrium_prior", "residual", "hybrid"))
    result = run_study(eq, train, test, config)
    assert seen == [(8, 2)] * 3  # 80/20 split of the 10 training trajectories
    s = result.summary
    assert set(s["table1"]) == {"equilibrium_prior", "residual", "hybrid"}
    assert s["dataset"]["train"] == {"used": 10, "total": 10}
    for name, row in s["table1"].items():
        assert all(np.isfinite(v) for v in row.values()), name
        assert result.predictions[name].shape == test.x.shape
    assert s["certificates"]["equilibrium_prior"]["condition_11_holds"]
    assert "hybrid" in format_table(s["table1"])


def test_config_errors():
    with pytest.raises(ValueError, match="unknown predictors"):
        StudyConfig(predictors=("lstm",))
    with pytest.raises(ValueError, match="validation_fraction"):
        StudyConfig(validation_fraction=1.0)
