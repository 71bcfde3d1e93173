"""The one Anchor interface: every anchor is fitted, saved, loaded and exported through it alone.

The known answer is the plant's own equilibrium map and one-step map: on a linear plant
``x+ = A x + B u`` the equilibria are ``x_eq = (I - A)^-1 B u``, which an equilibrium anchor fits
(exactly when linear), and a one-step anchor built from the plant is the plant itself.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from anchortools import (
    AnchoredPredictor,
    Equilibria,
    EquilibriumPrior,
    NeuralPrior,
    OneStepPrior,
    Residual,
    Trajectories,
    load_predictor,
    save_predictor,
)
from anchortools.models.anchors import ANCHORS, Anchor

A = np.array([[0.9, 0.2], [-0.1, 0.8]])
B = np.array([[0.5, 0.0], [0.1, 0.3]])


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(3)
    u_eq = rng.uniform(-1, 1, (200, 2))
    x_eq = np.linalg.solve(np.eye(2) - A, B @ u_eq.T).T
    u = rng.uniform(-1, 1, (6, 80, 2))
    x = np.zeros((6, 80, 2))
    for k in range(79):
        x[:, k + 1] = x[:, k] @ A.T + u[:, k] @ B.T
    return Equilibria(u=u_eq, x=x_eq), Trajectories(x=x, u=u, dt=0.1)


def _plant_function():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    return ca.Function("plant", [x, u], [ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u)])


ANCHOR_CASES = {
    "EquilibriumPrior": lambda: EquilibriumPrior(alpha=1e-12),
    "NeuralPrior": lambda: NeuralPrior(hidden_layer_sizes=(16,), max_iter=400, random_state=0),
    "NeuralPrior(identity)": lambda: NeuralPrior(hidden_layer_sizes=(16,), max_iter=400, random_state=0,
                                                 activation="identity"),
    "OneStepPrior": lambda: OneStepPrior(_plant_function()),
}


def test_every_anchor_class_is_registered_and_implements_the_interface():
    assert set(ANCHORS) == {name.split("(")[0] for name in ANCHOR_CASES}
    for cls in ANCHORS.values():
        assert issubclass(cls, Anchor)
        for name in ("set_coordinates", "fit_anchor", "prior_values", "pull", "pull_casadi", "output_box",
                     "norm_bound", "get_arrays", "set_arrays_for", "array_shapes"):
            assert callable(getattr(cls, name)), (cls.__name__, name)


@pytest.mark.parametrize("name", sorted(ANCHOR_CASES))
def test_each_anchor_fits_saves_loads_and_exports_through_the_interface(name, data, tmp_path):
    equilibria, train = data
    p = AnchoredPredictor(anchor=ANCHOR_CASES[name](), residual=None if name == "OneStepPrior" else Residual(alpha=1e-12),
                          beta=0.5).fit(train, equilibria)
    anchor = p.anchor_
    xs = p.x_scaler_.transform(train.x[:, 5])
    us = p.u_scaler_.transform(train.u[:, 5])
    x_bar = anchor.pull(xs, us, p.effective_beta)
    if anchor.needs_equilibria:  # the pull toward the fitted equilibrium map
        np.testing.assert_allclose(x_bar, 0.5 * xs + 0.5 * anchor.prior_values(us), rtol=0, atol=1e-14)
        P_eq = p.x_scaler_.inverse_transform(anchor.prior_values(p.u_scaler_.transform(equilibria.u)))
        if name == "EquilibriumPrior":  # linear: the equilibrium map exactly
            np.testing.assert_allclose(P_eq, equilibria.x, rtol=0, atol=1e-8)
        else:  # a small ReLU network: close in RMS (5 % of the equilibria's range)
            assert np.sqrt(np.mean((P_eq - equilibria.x) ** 2)) < 0.05 * np.ptp(equilibria.x)
        if name == "NeuralPrior(identity)":  # without its activation the network is affine in u
            u1, u2 = us[:3], us[3:6]
            np.testing.assert_allclose(anchor.prior_values((u1 + u2) / 2),
                                       (anchor.prior_values(u1) + anchor.prior_values(u2)) / 2, rtol=0, atol=1e-12)
    else:  # the one-step anchor is the plant's one-step map
        assert anchor.prior_values(us) is None
        np.testing.assert_allclose(p.x_scaler_.inverse_transform(x_bar), train.x[:, 6], rtol=0, atol=1e-12)
    # the CasADi form of the pull equals the numeric one
    xs_sym, us_sym = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    f = ca.Function("pull", [xs_sym, us_sym], [anchor.pull_casadi(xs_sym, us_sym, p.effective_beta)])
    np.testing.assert_allclose(np.array(f(xs[0], us[0])).ravel(), x_bar[0], rtol=0, atol=1e-12)
    # saved and loaded through get_arrays / array_shapes / set_arrays_for: the same rollouts
    save_predictor(p, tmp_path / f"{name}.npz")
    q = load_predictor(tmp_path / f"{name}.npz")
    assert type(q.anchor_) is type(anchor) and getattr(q.anchor_, "activation", None) == getattr(anchor, "activation", None)
    x0, U = train.x[:, 0], train.u[:, :-1]
    np.testing.assert_array_equal(q.rollout(x0, U), p.rollout(x0, U))
    # exported: the state-space form reproduces the rollout
    z, u = ca.MX.sym("z", q.n_z_), ca.MX.sym("u", 2)
    F = ca.Function("F", [z, u], [q.casadi_step(z, u)])
    zk, ys = q.encode(x0), [x0]
    for k in range(U.shape[1]):
        zk = np.array(F(zk.T, U[:, k].T)).T
        ys.append(zk)
    np.testing.assert_allclose(np.stack(ys, axis=1), q.rollout(x0, U), rtol=0, atol=1e-10 * np.abs(train.x).max())
    # the certificate needs an equilibrium anchor: the one-step anchor says so in one line
    if anchor.certifiable:
        assert np.isfinite(q.certificate().contraction_factor)
    else:
        with pytest.raises(ValueError, match="no certificate"):
            q.certificate()
