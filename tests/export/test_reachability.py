"""The steady-state tracking floor (export.reachability, export.arm_control.point_floor) against
known answers: a map whose reachable set is a plane, an input box that cuts the target off, and
(slow) the rod arm, whose rest tip under a command is reachable exactly."""

import numpy as np
import pytest

from anchortools.studies.regimes import ARMS
from export.arm_control import Disturbance, point_floor
from export.reachability import box_starts, static_floor


def test_an_output_off_the_reachable_plane_has_its_distance_as_floor():
    """y(u) = (u1, u2, 0) with the target (0.3, -0.2, 0.4): the floor is the distance 0.4 to
    the plane, reached at u = (0.3, -0.2), from every start."""
    f = static_floor(lambda u: np.array([u[0], u[1], 0.0]), [0.3, -0.2, 0.4], [-1, -1], [1, 1],
                     box_starts([-1, -1], [1, 1]))
    assert abs(f.error - 0.4) < 1e-9
    np.testing.assert_allclose(f.u, [0.3, -0.2], atol=1e-7)
    np.testing.assert_allclose(f.per_start, 0.4, atol=1e-9)
    assert f.evaluations > len(f.per_start)


def test_the_input_box_cuts_a_target_off():
    """y(u) = (2 u1 + u2, u2) in the box [-1, 1]^2 with the target (3, 0.5): the unconstrained
    solution u = (1.25, 0.5) is outside; inside, the closest output is found at u1 = 1."""
    target = np.array([3.0, 0.5])
    f = static_floor(lambda u: np.array([2 * u[0] + u[1], u[1]]), target, [-1, -1], [1, 1], box_starts([-1, -1], [1, 1]))
    # with u1 = 1: minimise (2 + u2 - 3)^2 + (u2 - 0.5)^2 -> u2 = 0.75, error sqrt(2) * 0.25
    np.testing.assert_allclose(f.u, [1.0, 0.75], atol=1e-7)
    assert abs(f.error - np.sqrt(2) * 0.25) < 1e-9


def test_box_starts():
    s = box_starts([0, -2], [2, 2], fraction=0.5, extra=[[1.5, 0.0]])
    np.testing.assert_array_equal(s[:2], [[1.5, 0.0], [1.0, 0.0]])
    assert s.shape == (6, 2) and np.all(np.abs(s[2:] - [1.0, 0.0]) == [0.5, 1.0])


@pytest.mark.slow
def test_the_rod_arm_reaches_its_own_rest_tip_and_not_under_a_tip_load():
    """Without a disturbance the point target is the rest tip of POINT_COMMAND: floor 0 (to the
    equilibrium solver's accuracy). A 0.1 N sideways tip load leaves no admissible input within
    the 0.2 cm recovery band of issue 24 (the tendons steer two bending directions; the height
    error the load causes needs the nearly rigid common mode)."""
    params = ARMS["stiff"].plant().params
    assert point_floor(params, Disturbance()).error < 1e-8
    loaded = point_floor(params, Disturbance.parse("tip-load:0.1,0,0@100"))
    assert loaded.error > 0.002
    assert np.all(loaded.u >= -0.025 - 1e-12) and np.all(loaded.u <= 0.025 + 1e-12)
