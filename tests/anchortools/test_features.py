from math import comb

import numpy as np
import pytest
from numpy.polynomial import hermite as H

from anchortools.features import ConcatLift, HermiteLift, IdentityLift, QuadraticLift, lift_from_spec, make_lift

rng = np.random.default_rng(0)


def test_identity_and_columns():
    Z = rng.normal(size=(5, 4))
    assert np.array_equal(IdentityLift().fit(Z).transform(Z), Z)
    assert np.array_equal(IdentityLift(columns=[2, 0]).fit(Z).transform(Z), Z[:, [2, 0]])
    with pytest.raises(ValueError, match="distinct indices"):
        IdentityLift(columns=[4]).fit(Z)
    with pytest.raises(ValueError, match="expected 4 input columns"):
        IdentityLift().fit(Z).transform(Z[:, :3])


def test_quadratic_monomials_by_hand():
    Z = np.array([[2.0, 3.0]])
    out = QuadraticLift().fit(Z).transform(Z)
    # [z1, z2, z1^2, z1 z2, z2^2]
    assert out.tolist() == [[2.0, 3.0, 4.0, 6.0, 9.0]]


def test_hermite_products_match_numpy_hermite():
    Z = rng.uniform(-2, 2, size=(7, 2))
    lift = HermiteLift(3).fit(Z)
    out = lift.transform(Z)
    assert out.shape == (7, comb(2 + 3, 3) - 1) == (7, 9)
    assert np.allclose(out[:, :2], Z)  # H_1(z) / 2 = z, degree-1 terms first
    h = lambda n, z: H.hermval(z, [0] * n + [1])  # noqa: E731
    # feature order: degree 1: (0), (1); degree 2: (0,0), (0,1), (1,1); degree 3: (0,0,0), ...
    expect_00 = h(2, Z[:, 0]) / 2
    expect_01 = h(1, Z[:, 0]) * h(1, Z[:, 1]) / 2
    expect_011 = h(1, Z[:, 0]) * h(2, Z[:, 1]) / 2
    assert np.allclose(out[:, 2], expect_00)
    assert np.allclose(out[:, 3], expect_01)
    assert np.allclose(out[:, 7], expect_011)


def test_concat_and_koopman_style_lift():
    Z = rng.normal(size=(4, 3))
    lift = (HermiteLift(2, columns=[0, 1]) + IdentityLift(columns=[2])).fit(Z)
    out = lift.transform(Z)
    assert out.shape == (4, 5 + 1)
    assert np.allclose(out[:, -1], Z[:, 2])
    assert isinstance(lift, ConcatLift) and lift.linear_map_ is None
    lin = (IdentityLift() + IdentityLift(columns=[1])).fit(Z)
    assert np.allclose(Z @ lin.linear_map_, lin.transform(Z))


@pytest.mark.parametrize("lift", [QuadraticLift(), HermiteLift(3), HermiteLift(2) + IdentityLift()])
def test_bounds_enclose_sampled_values_and_gradients(lift):
    lo, hi = np.array([-1.5, -0.3, 0.2]), np.array([0.7, 1.1, 2.0])
    lift.fit(np.zeros((1, 3)))
    Z = rng.uniform(lo, hi, size=(4000, 3))
    F = lift.transform(Z)
    flo, fhi = lift.feature_box(lo, hi)
    assert np.all(F >= flo - 1e-12) and np.all(F <= fhi + 1e-12)
    # interval of a product is attained for separable boxes: the sampled range nearly fills it
    assert np.all(F.max(axis=0) > fhi - 0.1 * (fhi - flo + 1e-9))
    mask = np.array([True, False, True])
    g = lift.gradient_bounds(lo, hi, mask)
    h, eye = 1e-6, np.eye(3)
    grads = np.stack(
        [(lift.transform(Z + h * eye[c]) - lift.transform(Z - h * eye[c])) / (2 * h) for c in np.flatnonzero(mask)],
        axis=-1,
    )
    assert np.all(np.linalg.norm(grads, axis=-1) <= g + 1e-6)


def test_specs_round_trip_and_errors():
    for lift in (IdentityLift(columns=[1]), HermiteLift(4, columns=[0, 2]), QuadraticLift() + IdentityLift()):
        rebuilt = lift_from_spec(lift.to_spec())
        Z = rng.normal(size=(3, 3))
        assert np.array_equal(rebuilt.fit(Z).transform(Z), make_lift(lift).fit(Z).transform(Z))
    with pytest.raises(ValueError, match="unknown lift 'cubic'"):
        make_lift("cubic")
    with pytest.raises(ValueError, match="degree must be an integer"):
        HermiteLift(0).fit(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="features"):
        HermiteLift(3).fit(np.zeros((1, 147)))
