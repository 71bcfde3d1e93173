from math import comb

import numpy as np
import pytest
from numpy.polynomial import hermite as H

from anchortools.models.features import (
    ConcatLift,
    HermiteLift,
    IdentityLift,
    PrincipalLift,
    QuadraticLift,
    lift_from_spec,
    make_lift,
)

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


# ---------------------------------------------------------------- PrincipalLift
def _subspace_data(n=400, n_x=10, k=2, n_u=3, seed=1):
    """Z = [S; U] with the state S = mean + C B^T in a k-dim subspace (B orthonormal (n_x, k))."""
    r = np.random.default_rng(seed)
    B = np.linalg.qr(r.normal(size=(n_x, k)))[0]
    G = r.normal(size=(n, k))
    Q = np.linalg.qr(G - G.mean(axis=0))[0]  # centred, orthonormal columns
    C = Q * np.sqrt(n) * np.arange(k, 0, -1) * 2.0  # uncorrelated, distinct variances: principal axes = B
    S = 0.5 + C @ B.T
    return np.hstack([S, r.normal(size=(n, n_u))]), B, C


def test_principal_lift_recovers_a_k_dim_state_subspace():
    Z, B, C = _subspace_data()
    lift = PrincipalLift(2, degree=2, columns=range(10)).fit(Z)
    V = lift.projection_ / np.linalg.norm(lift.projection_, axis=0)
    assert np.allclose(V @ V.T, B @ B.T, atol=1e-10)  # the span of the directions is the subspace
    P = (Z[:, :10] - lift.mean_) @ lift.projection_
    assert np.allclose(P.mean(axis=0), 0, atol=1e-12) and np.allclose(P.T @ P / len(P), np.eye(2), atol=1e-10)
    # features: every input, then the degree-2 Hermite terms of the 2 coordinates (no degree-1 copies)
    F = lift.transform(Z)
    assert F.shape == (400, 13 + 3) and np.array_equal(F[:, :13], Z)
    assert np.allclose(F[:, 13:], HermiteLift(2).fit_width(2).transform(P)[:, 2:])
    assert lift.linear_map_ is None
    idx, J = lift.linear_features()
    assert np.array_equal(idx, np.arange(13)) and np.array_equal(J, np.eye(13))
    with pytest.raises(ValueError, match="fewer than rank=3"):
        PrincipalLift(3, columns=range(10)).fit(Z)


def test_principal_lift_fits_a_quadratic_in_the_leading_coordinate_exactly():
    from anchortools.models.ridge import ridge_regression

    Z, B, C = _subspace_data(k=3)
    y = 1.0 + 0.3 * C[:, 0] + 2.0 * C[:, 0] ** 2  # quadratic in the leading coordinate
    for basis in ("hermite", "monomial"):
        F = PrincipalLift(1, degree=2, columns=range(10), basis=basis).fit(Z).transform(Z)
        W, b = ridge_regression(F, y[:, None], 0.0, fit_intercept=True)
        assert np.allclose(F @ W + b, y[:, None], atol=1e-8)
        # and the identity lift cannot
        W, b = ridge_regression(Z, y[:, None], 0.0, fit_intercept=True)
        assert np.abs(Z @ W + b - y[:, None]).max() > 1.0


@pytest.mark.parametrize("degree,basis", [(2, "hermite"), (3, "hermite"), (3, "monomial")])
def test_principal_lift_casadi_bounds_and_spec(degree, basis):
    import casadi as ca

    Z, _, _ = _subspace_data(k=4)
    Z = Z + 0.05 * rng.normal(size=Z.shape)
    lift = PrincipalLift(3, degree=degree, columns=range(10), basis=basis).fit(Z)
    z = ca.SX.sym("z", 13)
    f = ca.Function("f", [z], [lift.casadi(z)])
    out = np.stack([np.asarray(f(row)).ravel() for row in Z[:50]])
    assert np.abs(out - lift.transform(Z[:50])).max() <= 1e-12 * max(1.0, np.abs(out).max())
    lo, hi = Z.min(axis=0) * 0.5, Z.max(axis=0) * 0.5
    S = rng.uniform(lo, hi, size=(3000, 13))
    F = lift.transform(S)
    flo, fhi = lift.feature_box(lo, hi)
    assert np.all(F >= flo - 1e-9) and np.all(F <= fhi + 1e-9)
    mask = np.zeros(13, dtype=bool)
    mask[:10] = True
    g = lift.gradient_bounds(lo, hi, mask)
    h, eye = 1e-6, np.eye(13)
    grads = np.stack([(lift.transform(S + h * eye[c]) - lift.transform(S - h * eye[c])) / (2 * h) for c in range(10)],
                     axis=-1)
    assert np.all(np.linalg.norm(grads, axis=-1) <= g + 1e-5)
    # spec + fitted arrays rebuild the same lift
    rebuilt = lift_from_spec(lift.to_spec()).fit_width(13).set_arrays(lift.get_arrays())
    assert np.array_equal(rebuilt.transform(Z), lift.transform(Z))
    with pytest.raises(ValueError, match="expected the arrays"):
        lift_from_spec(lift.to_spec()).fit_width(13).set_arrays({})
    with pytest.raises(ValueError, match="learns from data"):
        (PrincipalLift(2) + IdentityLift()).fit(Z)
    with pytest.raises(ValueError, match="degree must be an integer >= 2"):
        PrincipalLift(2, degree=1).fit(Z)
