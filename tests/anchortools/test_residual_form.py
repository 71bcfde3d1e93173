"""Residual(form="increment" | "direct"): the paper's Eq. 13 against the authors' direct RESIDUAL.

Known answers: on an exactly linear plant both forms recover (A, B) as alpha -> 0; as alpha ->
infinity the increment form tends to the identity map and the direct form to the zero map
(the training mean in physical units); the CasADi export, save/load and the certificate
follow the form.
"""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
from sklearn.base import clone

from anchortools import load_predictor, make_predictor, save_predictor
from anchortools.core._validation import InvalidParameterError
from anchortools.models.features import QuadraticLift
from anchortools.models.residual import Residual
from export import affine_form, rollout_function

FORMS = ("increment", "direct")


@pytest.mark.parametrize("form", FORMS)
def test_both_forms_recover_a_linear_plant(form, linear_plant, linear_data):
    _, train = linear_data
    p = make_predictor("residual", residual__alpha=1e-10, residual__form=form).fit(train)
    A, B, c = affine_form(p)
    np.testing.assert_allclose(A, linear_plant.A, atol=1e-7)
    np.testing.assert_allclose(B, linear_plant.B, atol=1e-7)
    np.testing.assert_allclose(c, 0.0, atol=1e-7)


@pytest.mark.parametrize("form", FORMS)
def test_the_component_recovers_the_state_and_input_blocks(form):
    rng = np.random.default_rng(3)
    A, B = 0.3 * rng.standard_normal((5, 5)), rng.standard_normal((5, 2))
    X, U = rng.standard_normal((400, 5)), rng.standard_normal((400, 2))
    Z, target = np.hstack([X, U]), X @ A.T + U @ B.T - X  # the residual target x+ - x (Eq. 3)
    r = Residual(alpha=1e-10, form=form).fit(Z, target)
    state = np.r_[np.ones(5, bool), np.zeros(2, bool)]
    np.testing.assert_allclose(r.state_jacobian(state), A.T - np.eye(5), atol=1e-8)  # d(x+ - x)/dx
    np.testing.assert_allclose(r.state_jacobian(~state), B.T, atol=1e-8)
    np.testing.assert_allclose(r.predict(Z), target, atol=1e-8)
    expected = A.T - np.eye(5) if form == "increment" else A.T  # what the ridge regressed
    np.testing.assert_allclose(r.coef_[:5], expected, atol=1e-8)


@pytest.mark.parametrize("form", FORMS)
def test_large_alpha_shrinks_to_identity_or_to_zero(form, linear_data):
    """alpha -> inf, no intercept: coef_ = O(||Phi^T Y|| / alpha) -> 0, so x+ = x (increment)
    or x+ = 0 in normalised coordinates, i.e. the training mean (direct)."""
    _, train = linear_data
    p = make_predictor("residual", residual__alpha=1e12, residual__fit_intercept=False, residual__form=form).fit(train)
    x, u = train.x[:, 7], train.u[:, 7]
    limit = x if form == "increment" else np.broadcast_to(p.x_scaler_.mean_, x.shape)
    np.testing.assert_allclose(p.step(x, u), limit, atol=1e-6 * np.abs(x).max())
    assert np.abs(p.x_scaler_.mean_ - x).max() > 0.1  # the two limits are far apart on these states


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("preset", ["residual", "hybrid"])
def test_numpy_rollout_equals_the_casadi_function(form, preset, linear_data):
    """With every saturation active somewhere along the rollout."""
    equilibria, train = linear_data
    p = make_predictor(preset, residual__form=form, residual__clip=0.3, clip_x=1.5, clip_u=1.0).fit(train, equilibria)
    x0, u = train.x[:3, 0], 1.5 * train.u[:3, :-1]
    ours = p.rollout(x0, u)
    F = rollout_function(p, u.shape[1])
    for i in range(3):
        theirs = np.asarray(F(x0[i], u[i].T)).T
        np.testing.assert_allclose(ours[i, 1:], theirs, rtol=1e-12, atol=1e-12 * np.abs(theirs).max())
    x, v = ca.SX.sym("x", p.n_x_), ca.SX.sym("u", p.n_u_)
    step = ca.Function("step", [x, v], [p.casadi(x, v)])
    np.testing.assert_allclose(np.asarray(step(x0[0], u[0, 0])).ravel(), ours[0, 1], rtol=1e-12, atol=1e-12)


def test_direct_and_increment_differ_at_finite_alpha(linear_data):
    _, train = linear_data
    fits = [make_predictor("residual", residual__alpha=10.0, residual__form=f).fit(train) for f in FORMS]
    a, b = (f.rollout(train.x[:, 0], train.u[:, :-1]) for f in fits)
    assert np.abs(a - b).max() > 1e-3


def test_form_is_a_nested_parameter_checked_in_fit(linear_data):
    _, train = linear_data
    p = make_predictor("residual", residual__form="direct")
    assert p.get_params()["residual__form"] == "direct" and clone(p).residual.form == "direct"
    assert p.set_params(residual__form="increment").residual.form == "increment"
    with pytest.raises(InvalidParameterError, match="'form' parameter of Residual"):
        make_predictor("residual", residual__form="state").fit(train)


def test_save_load_round_trips_the_form_and_old_files_load_as_increment(linear_data, tmp_path):
    equilibria, train = linear_data
    x0, u = train.x[:, 0], train.u[:, :-1]
    direct = make_predictor("hybrid", residual__form="direct", residual__clip=0.5).fit(train, equilibria)
    save_predictor(direct, tmp_path / "direct.npz")
    again = load_predictor(tmp_path / "direct.npz")
    assert again.residual_.form == "direct"
    np.testing.assert_array_equal(again.rollout(x0, u), direct.rollout(x0, u))

    increment = make_predictor("hybrid", residual__clip=0.5).fit(train, equilibria)
    save_predictor(increment, tmp_path / "new.npz")
    with np.load(tmp_path / "new.npz") as data:  # as written before `form` existed
        contents = {k: data[k] for k in data.files}
    header = json.loads(contents.pop("__header__").tobytes().decode())
    del header["params"]["residual"]["params"]["form"]
    header["format_version"] = 2  # the version before `form` (and before the file digest)
    del header["sha256"], header["model"]  # and with the components at the top of the header
    header["anchor"], header["residual"] = header["params"].pop("anchor"), header["params"].pop("residual")
    np.savez(tmp_path / "old.npz", __header__=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **contents)
    old = load_predictor(tmp_path / "old.npz", allow_legacy=True)
    assert old.residual_.form == "increment"
    np.testing.assert_array_equal(old.rollout(x0, u), increment.rollout(x0, u))


def test_certificate_describes_the_step_in_both_forms(linear_data):
    """Fitted to the same map (alpha -> 0), both forms certify the same L_R and M_R."""
    equilibria, train = linear_data
    certs = [make_predictor("hybrid", residual__alpha=1e-10, residual__form=f, clip_x=3.0).fit(train, equilibria)
             .certificate() for f in FORMS]
    assert certs[0].lipschitz_exact and certs[1].lipschitz_exact
    np.testing.assert_allclose(certs[1].lipschitz, certs[0].lipschitz, rtol=1e-7)
    np.testing.assert_allclose(certs[1].M_R, certs[0].M_R, rtol=1e-7)


def test_enforced_stability_in_the_direct_form(linear_data):
    equilibria, train = linear_data
    p = make_predictor("hybrid", beta=0.5, residual__form="direct", residual__alpha=1e-6, enforce_stability=True,
                       clip_x=3.0).fit(train, equilibria)
    cert = p.certificate()
    assert p.shrink_factor_ < 1 and cert.condition_holds
    assert cert.lipschitz <= 0.99 * 1.0 + 1e-9  # margin * beta / (1 - beta)
    with pytest.raises(ValueError, match="must copy every state entry"):
        make_predictor("hybrid", residual__form="direct", residual__lift=QuadraticLift(), enforce_stability=True,
                       clip_x=3.0).fit(train, equilibria)
