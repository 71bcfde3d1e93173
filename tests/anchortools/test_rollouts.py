import numpy as np

from anchortools.core.rollouts import first_failure, rollout_map


def test_rollout_map_marks_failure_from_first_non_finite_step(recwarn):
    def step(x, u):
        return x * u  # overflows to inf for the trajectory driven by 1e200

    x0 = np.ones((2, 1))
    u = np.stack([np.full((6, 1), 1e200), np.full((6, 1), 2.0)])
    out = rollout_map(step, x0, u)
    assert out.shape == (2, 7, 1)
    assert out[0, :2, 0].tolist() == [1.0, 1e200] and np.isnan(out[0, 2:]).all()
    assert first_failure(out).tolist() == [2, 7]
    assert out[1, :, 0].tolist() == [2.0**k for k in range(7)]
    assert not recwarn.list


def test_first_failure_of_finite_rollouts_is_the_horizon():
    assert first_failure(np.zeros((3, 5, 2))).tolist() == [5, 5, 5]
