"""Predictors with memory (``history=h``): known answers on an exactly recoverable plant.

The plant is a two-mass spring chain (4 states) observed through its two positions only, with a
force on the second mass, sampled with the exact zero-order hold. Its observability index is 2,
so the next positions are an exact linear function of ``[y_k, y_{k-1}, u_k, u_{k-1}]`` (an ARX
model of order 1 in the delays): the delay-embedded HYBRID with ``history=1`` recovers the
input-output map to round-off, while no memoryless map of the positions can.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from anchortools import Equilibria, Trajectories, load_predictor, make_predictor, save_predictor
from anchortools.analysis.lyapunov import lyapunov_certificate
from anchortools.analysis.selection import one_step_rmse
from export import ControllerConfig, MPController

from _spring_chain import DT, chain, inputs, simulate  # the positions-only chain (tests/anchortools)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    A, B, C = chain()
    u_eq = rng.uniform(-1.5, 1.5, size=(40, 1))
    x_eq = np.linalg.solve(np.eye(4) - A, B @ u_eq.T).T  # at rest: x = A x + B u
    equilibria = Equilibria(u=u_eq, x=x_eq @ C.T)
    u_train, u_test = inputs(rng, 12, 200), inputs(rng, 5, 200)
    train = Trajectories(x=simulate(u_train), u=u_train, dt=DT)
    test = Trajectories(x=simulate(u_test), u=u_test, dt=DT)
    return equilibria, train, test


def _hybrid(history, **extra):
    return make_predictor("hybrid", history=history, anchor__alpha=1e-12, residual__alpha=1e-12, **extra)


def _relative_rollout_error(p, test):
    pred = p.rollout(test.x[:, 0], test.u[:, :-1])
    return float(np.abs(pred - test.x).max() / np.abs(test.x).max())


def test_embedded_hybrid_recovers_the_input_output_map_and_memoryless_cannot(data):
    equilibria, train, test = data
    with_memory = _hybrid(1).fit(train, equilibria)
    memoryless = _hybrid(0).fit(train, equilibria)
    assert _relative_rollout_error(with_memory, test) < 1e-8
    assert _relative_rollout_error(memoryless, test) > 1e-2
    assert one_step_rmse(with_memory, test) < 1e-8 < 1e-3 < one_step_rmse(memoryless, test)


def test_embedded_residual_alone_recovers_it_too(data):
    _, train, test = data
    p = make_predictor("residual", history=1, residual__alpha=1e-12).fit(train)
    assert _relative_rollout_error(p, test) < 1e-8


def test_a_measured_past_starts_the_rollout_mid_motion(data):
    equilibria, train, test = data
    p = _hybrid(1).fit(train, equilibria)
    k = 60
    past = (test.x[:, k - 1:k], test.u[:, k - 1:k])
    pred = p.rollout(test.x[:, k], test.u[:, k:-1], past=past)
    assert np.abs(pred - test.x[:, k:]).max() / np.abs(test.x).max() < 1e-8
    # from rest instead, the same start is wrong: the past matters
    assert np.abs(p.rollout(test.x[:, k], test.u[:, k:-1]) - test.x[:, k:]).max() / np.abs(test.x).max() > 1e-2
    with pytest.raises(ValueError, match="history=1"):
        p.rollout(test.x[:, k], test.u[:, k:-1], past=(test.x[:, k - 2:k], test.u[:, k - 2:k]))


def test_the_exported_embedded_state_reproduces_the_rollout(data):
    equilibria, train, test = data
    # h = 1 is the plant's minimal embedding: h = 2 would add a cancelling mode (|lambda| 1.21 on
    # these data) that no data excite but round-off does
    p = _hybrid(1, clip_x=8.0, clip_u=8.0, residual__clip=2.0).fit(train, equilibria)
    assert p.n_z_ == 2 * 2 + 1 * 1
    z, u = ca.MX.sym("z", p.n_z_), ca.MX.sym("u", 1)
    F = ca.Function("F", [z, u], [p.casadi_step(z, u)])
    H = ca.Function("H", [z], [p.casadi_output(z)])
    x0, U = test.x[:2, 0], test.u[:2, :-1]
    zk = p.encode(x0)
    np.testing.assert_array_equal(zk, np.hstack([x0, x0, np.zeros((2, 1))]))  # at rest with zero input
    ys = [x0]
    for k in range(U.shape[1]):
        zk = np.array(F(zk.T, U[:, k].T)).T
        ys.append(np.array(H(zk.T)).T)
    np.testing.assert_allclose(np.stack(ys, axis=1), p.rollout(x0, U), rtol=0, atol=1e-10 * np.abs(test.x).max())
    # the state convention: z = [y_k; y_{k-1}; y_{k-2}; u_{k-1}; u_{k-2}]
    q = _hybrid(2).fit(train, equilibria)
    past = (test.x[:1, 3:5], test.u[:1, 3:5])
    np.testing.assert_array_equal(q.encode(test.x[:1, 5], past),
                                  np.hstack([test.x[:1, 5], test.x[:1, 4], test.x[:1, 3], test.u[:1, 4], test.u[:1, 3]]))


def test_save_and_load_keep_the_memory(data, tmp_path):
    equilibria, train, test = data
    p = _hybrid(3).fit(train, equilibria)
    save_predictor(p, tmp_path / "memory.npz")
    q = load_predictor(tmp_path / "memory.npz")
    assert q.history == 3
    x0, U = test.x[:, 0], test.u[:, :-1]
    np.testing.assert_array_equal(q.rollout(x0, U), p.rollout(x0, U))


def test_the_lyapunov_certificate_is_on_the_companion_state(data):
    equilibria, train, _ = data
    p = _hybrid(1).fit(train, equilibria)
    M = p.embedded_state_matrix()
    assert M.shape == (p.n_z_, p.n_z_)
    # the recovered model's modes are the plant's four plus one zero from the input delay slot
    plant = np.sort(np.abs(np.linalg.eigvals(chain()[0])))
    model = np.sort(np.abs(np.linalg.eigvals(M)))
    np.testing.assert_allclose(model[-4:], plant, atol=1e-7)
    assert model[0] < 1e-7
    cert = lyapunov_certificate(p)
    assert cert.holds and cert.spectral_radius == pytest.approx(plant.max(), abs=1e-7)
    # the bound holds along a rollout of the normalised embedded state
    zs = p._encode_normalised(train.x[:, 0])
    us = p._norm_u(train.u.reshape(-1, 1)).reshape(train.u.shape)
    norms = [cert.norm(zs)]
    for k in range(train.u.shape[1] - 1):
        zs = p._update(zs, us[:, k])
        norms.append(cert.norm(zs))
    assert np.all(np.array(norms).T <= cert.bound_at(np.arange(len(norms)), norms[0][:, None]) + 1e-9)
    with pytest.raises(ValueError, match="Prop. 1 covers memoryless"):
        p.certificate()


def test_memory_needs_a_residual_and_an_affine_map_to_enforce_stability(data):
    equilibria, train, _ = data
    with pytest.raises(ValueError, match="needs a residual"):
        make_predictor("equilibrium_prior", history=1).fit(train, equilibria)
    with pytest.raises(ValueError, match="enforce_stability"):
        _hybrid(1, enforce_stability=True, clip_x=8.0).fit(train, equilibria)


def test_enforced_stability_projects_a_spurious_mode_into_the_certified_set(data):
    """h = 2 over-parameterises the chain: the minimum-norm fit has a cancelling mode at
    |lambda| = 1.21. Enforcing stability scales the residual's state coefficients to the largest
    factor with spectral radius <= 0.99; the Lyapunov certificate then holds."""
    equilibria, train, _ = data
    free = _hybrid(2).fit(train, equilibria)
    assert np.abs(np.linalg.eigvals(free.embedded_state_matrix())).max() > 1.2
    assert not lyapunov_certificate(free).holds
    p = _hybrid(2, enforce_stability=True).fit(train, equilibria)
    rho = np.abs(np.linalg.eigvals(p.embedded_state_matrix())).max()
    assert 0.99 - 1e-9 < rho <= 0.99 and 0 < p.shrink_factor_ < 1  # the largest factor: on the margin
    assert lyapunov_certificate(p).holds


def test_beta_as_a_time_constant_does_not_depend_on_the_sample_period(data):
    equilibria, train, _ = data
    tau = 0.2
    p = make_predictor("hybrid", anchor_time_constant=tau).fit(train, equilibria)
    assert p.effective_beta == pytest.approx(1 - np.exp(-DT / tau), rel=1e-15)
    # the same lag sampled twice as often: half the sample period, two steps = one step at DT
    fine = Trajectories(x=train.x, u=train.u, dt=DT / 2)
    q = make_predictor("hybrid", anchor_time_constant=tau).fit(fine, equilibria)
    assert (1 - q.effective_beta) ** 2 == pytest.approx(1 - p.effective_beta, rel=1e-12)


def test_the_controller_applies_the_embedded_state_matrix_as_a_sparse_one(data):
    """A delay-embedded model's state matrix is mostly shift blocks: the MPC's model step goes
    through a CSR matrix there, equal to the dense product to round-off (the memoryless
    model's dense matrix stays dense)."""
    equilibria, train, _ = data
    p = _hybrid(3).fit(train, equilibria)
    ctl = MPController(p, [0, 1], -2.0, 2.0, ControllerConfig(horizon=5))
    A, B, c = ctl._affine[:3]
    assert np.count_nonzero(A) < 0.3 * A.size
    assert type(ctl._A_times.__self__).__name__ == "csr_array"
    z, u = np.random.default_rng(1).normal(size=(2, p.n_z_))[0], np.array([0.4])
    np.testing.assert_allclose(ctl.predict_next(z, u), A @ z + B @ u + c, rtol=0, atol=1e-13)
    dense = MPController(_hybrid(0).fit(train, equilibria), [0, 1], -2.0, 2.0, ControllerConfig(horizon=5))
    assert isinstance(dense._A_times.__self__, np.ndarray)
