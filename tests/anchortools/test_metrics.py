"""Metrics against hand-computed values."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from anchortools import StateLayout
from anchortools import metrics as M

LAYOUT = StateLayout.cosserat(6, 0.4)


def _states(n=2, T=4):
    """Straight-rod states: identity rotations, points along z."""
    R = np.broadcast_to(np.eye(3), (n, T, 6, 3, 3))
    p = np.zeros((n, T, 6, 3))
    p[..., 2] = np.asarray(LAYOUT.arc_length)
    zero = np.zeros((n, T, 6, 3))
    return LAYOUT.pack(p=p, R=R, n=zero, m=zero, q=zero, omega=zero)


def test_position_errors_by_hand():
    x = _states()
    y = x.copy()
    tip = LAYOUT.field_index("p", 5)
    y[..., tip[0]] += 0.03  # tip off by 3 cm in x everywhere
    # backbone: one of 6 points has squared error 0.03^2 in one of 3 coordinates
    assert M.backbone_rmse(x, y, LAYOUT) == pytest.approx(100 * np.sqrt(0.03**2 / 18))
    assert M.tip_rmse(x, y, LAYOUT) == pytest.approx(100 * np.sqrt(0.03**2 / 3))
    e = M.backbone_error_over_time(x, y, LAYOUT)
    assert e.shape == (2, 4) and np.allclose(e, 100 * np.sqrt(0.03**2 / 18))
    arc = M.error_along_arc(x, y, LAYOUT)
    assert np.allclose(arc[:5], 0) and arc[5] == pytest.approx(100 * 0.03 / np.sqrt(3))
    assert np.allclose(M.time_averaged_error(e), e[:, 0])


def test_tip_orientation_error_of_a_known_rotation():
    x = _states()
    y = x.copy()
    R_err = Rotation.from_rotvec(np.deg2rad(12.0) * np.array([1.0, 2.0, 2.0]) / 3).as_matrix()
    idx = LAYOUT.field_index("R", 5)
    y[..., idx] = (R_err.flatten(order="F") * 1.3)  # a scaled matrix: projected onto SO(3) first
    assert M.tip_orientation_rmse_deg(x, y, LAYOUT) == pytest.approx(12.0, rel=1e-9)
    assert np.degrees(M.rotation_angle(np.eye(3), Rotation.from_rotvec([0, 0, 1e-7]).as_matrix())) == pytest.approx(
        np.degrees(1e-7), rel=1e-6
    )
    Q = M.project_to_so3(np.diag([1.0, 1.0, -1.0]))  # a reflection maps to a proper rotation
    assert np.linalg.det(Q) == pytest.approx(1.0)


def test_state_rmse_uses_sigma_plus_eps_and_raw():
    x = np.zeros((1, 2, 3))
    y = np.ones((1, 2, 3)) * np.array([1.0, 2.0, 0.0])
    std = np.array([1.0, 4.0, 0.0])
    eps = 1e-8
    expected = np.sqrt(np.mean([(1 / (1 + eps)) ** 2, (2 / (4 + eps)) ** 2, 0.0]))
    assert M.state_rmse(x, y, std, eps) == pytest.approx(expected)
    assert M.state_rmse_raw(x, y) == pytest.approx(np.sqrt(5 / 3))


def test_failed_trajectories_are_excluded_and_counted():
    x = np.zeros((3, 5, 1))
    y = np.ones((3, 5, 1))
    y[1, 3:] = np.nan
    assert M.completion_rate(y) == pytest.approx(2 / 3)
    assert M.state_rmse_raw(x, y) == pytest.approx(1.0)  # over the two completed trajectories
    y[:] = np.nan
    assert np.isnan(M.state_rmse_raw(x, y))


def test_median_band():
    e = np.array([[1.0, 1.0], [2.0, np.nan], [3.0, 5.0], [4.0, 7.0], [5.0, np.nan]])
    med, q25, q75 = M.median_band(e)
    assert med.tolist() == [3.0, 5.0] and q25.tolist() == [2.0, 3.0] and q75.tolist() == [4.0, 6.0]


def test_shared_prefix_catastrophic_win_and_stable_subset():
    T = 10
    x = np.zeros((3, T, 1))
    a = np.full((3, T, 1), 1.0)  # method a: error 1 everywhere, always completes
    b = np.full((3, T, 1), 2.0)  # method b: error 2, fails at step 4 on trajectory 0
    b[0, 4:] = np.nan
    b[2] = 0.5  # and beats a on trajectory 2
    rmse, k_common = M.shared_prefix_rmse(x, [a, b])
    assert k_common.tolist() == [4, T, T]
    assert rmse[0].tolist() == [1.0, 1.0, 1.0] and rmse[1].tolist() == [2.0, 2.0, 0.5]
    completed_b = np.array([False, True, True])
    assert M.catastrophic_rate(rmse[1], completed_b, threshold=100) == pytest.approx(1 / 3)
    assert M.catastrophic_rate(rmse[1], np.ones(3, bool), threshold=1.5) == pytest.approx(2 / 3)
    assert M.win_rate(rmse[0], rmse[1]) == pytest.approx(2 / 3)
    means, n = M.stable_subset_rmse(x, [a, b])
    assert n == 2 and means.tolist() == [1.0, 1.25]


def test_score_rollouts_keys_and_shape_errors():
    x = _states()
    scores = M.score_rollouts(x, x, LAYOUT, np.ones(144))
    assert set(scores) == {"state_rmse", "state_rmse_raw", "backbone_rmse_cm", "tip_rmse_cm", "tip_orientation_rmse_deg", "completion_rate"}
    assert scores["tip_orientation_rmse_deg"] == 0 and scores["completion_rate"] == 1
    assert set(M.score_rollouts(np.zeros((1, 3, 2)), np.zeros((1, 3, 2)), StateLayout.flat(2), np.ones(2))) == {
        "state_rmse", "state_rmse_raw", "completion_rate"}
    with pytest.raises(ValueError, match="equal shape"):
        M.state_rmse_raw(np.zeros((1, 3, 2)), np.zeros((1, 4, 2)))


def test_tip_lag_of_a_delayed_copy():
    T, dt, delay = 200, 0.03, 7
    t = np.arange(T + delay) * dt
    x = _states(n=1, T=T + delay)
    tip = LAYOUT.field_index("p", 5)
    x[0, :, tip[0]] = np.sin(2 * np.pi * 0.9 * t) + 0.3 * np.sin(2 * np.pi * 2.1 * t)
    truth, pred = x[:, delay:], x[:, :T]  # the prediction shows the same motion 7 samples later
    assert M.tip_lag(truth, pred, LAYOUT, dt)[0] == pytest.approx(delay * dt)
    assert M.tip_lag(truth, truth, LAYOUT, dt)[0] == 0.0
