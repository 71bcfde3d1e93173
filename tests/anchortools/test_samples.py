import numpy as np
import pytest

from anchortools import Equilibria, StateLayout, Trajectories


def test_non_finite_trajectories_are_excluded_and_counted():
    x = np.zeros((30, 5, 4))
    u = np.zeros((30, 5, 2))
    x[3, 2, 1] = np.nan
    u[17, 0, 0] = np.inf
    traj = Trajectories(x, u, 0.03)
    assert traj.n_traj == 28 and traj.n_total == 30
    assert traj.excluded == (3, 17) and traj.count_text() == "28/30"
    assert traj.time[-1] == pytest.approx(0.12)


def test_transitions_pair_consecutive_samples():
    x = np.arange(2 * 4 * 1, dtype=float).reshape(2, 4, 1)
    u = -x
    x0, u0, x1 = Trajectories(x, u, 1.0).transitions()
    assert x0.ravel().tolist() == [0, 1, 2, 4, 5, 6]
    assert x1.ravel().tolist() == [1, 2, 3, 5, 6, 7]
    assert np.array_equal(u0, -x0)


def test_split_is_seeded_and_disjoint():
    x = np.arange(10, dtype=float)[:, None, None] * np.ones((10, 3, 1))
    traj = Trajectories(x, np.zeros((10, 3, 1)), 1.0)
    a, b = traj.split([0.7, 0.3], seed=1)
    a2, _ = traj.split([0.7, 0.3], seed=1)
    ids_a, ids_b = set(a.x[:, 0, 0]), set(b.x[:, 0, 0])
    assert len(ids_a) == 7 and len(ids_b) == 3 and not ids_a & ids_b
    assert np.array_equal(a.x, a2.x)


def test_equilibria_exclusion_and_subsample():
    u = np.random.default_rng(0).normal(size=(20, 3))
    x = np.ones((20, 5))
    x[4] = np.nan
    eq = Equilibria(u, x)
    assert eq.count_text() == "19/20" and eq.excluded == (4,)
    sub = eq.subsample(0.25, seed=0)
    assert len(sub) == 10  # at least `minimum` = 10 samples
    assert len(set(map(tuple, sub.u))) == 10


@pytest.mark.parametrize(
    "x, u, dt, match",
    [
        (np.zeros((2, 5, 3)), np.zeros((2, 4, 1)), 0.1, "must match"),
        (np.zeros((5, 3)), np.zeros((5, 3)), 0.1, "3 dimensions"),
        (np.zeros((2, 5, 3)), np.zeros((2, 5, 1)), -1.0, "positive"),
        (np.zeros((2, 1, 3)), np.zeros((2, 1, 1)), 0.1, "T >= 2"),
        (np.full((2, 5, 3), np.nan), np.zeros((2, 5, 1)), 0.1, "all 2 trajectories"),
    ],
)
def test_trajectories_reject_bad_input(x, u, dt, match):
    with pytest.raises(ValueError, match=match):
        Trajectories(x, u, dt)


def test_layout_must_match_state_size():
    with pytest.raises(ValueError, match="layout has n_x=144"):
        Trajectories(np.zeros((1, 3, 4)), np.zeros((1, 3, 1)), 0.1, StateLayout.cosserat())
    with pytest.raises(ValueError, match="samples but x"):
        Equilibria(np.zeros((3, 1)), np.zeros((4, 2)))
