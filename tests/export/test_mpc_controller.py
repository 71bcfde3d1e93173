"""affine_form, the condensed-QP / SQP-RTI / ipopt MPController, offset-free tracking, bounds,
status and fallback -- closed loops on the true linear plant of tests/conftest.py."""

import copy
import dataclasses

import numpy as np
import pytest

from anchortools import HermiteLift, IdentityLift, make_predictor
from export import (
    ControllerConfig,
    DisturbanceEstimator,
    MPController,
    QPSolverConfig,
    TrackingWeights,
    affine_form,
    condense,
    is_affine,
)

U_STAR = np.array([0.3, -0.2])


@pytest.fixture(scope="module")
def exact_hybrid(linear_data):
    """HYBRID with a tiny ridge weight: exact on the linear plant."""
    equilibria, train = linear_data
    return make_predictor("hybrid", anchor__alpha=1e-10, residual__alpha=1e-10).fit(equilibria=equilibria, trajectories=train)


@pytest.fixture(scope="module")
def target(linear_plant):
    return (linear_plant.M @ U_STAR)[:2]  # outputs 0, 1 of the steady state under U_STAR: reachable


def nonlinear_prior(plant, A):
    """A one-step function ``A x + B u + 0.05 sin(x)``: a physics prior that is not affine."""
    import casadi as ca

    x, u = ca.SX.sym("x", plant.A.shape[0]), ca.SX.sym("u", plant.B.shape[1])
    return ca.Function("nonlinear_prior", [x, u], [ca.DM(A) @ x + ca.DM(plant.B) @ u + 0.05 * ca.sin(x)])


def closed_loop(ctl, plant, reference, steps=40, x0=None):
    x = np.zeros(plant.A.shape[0]) if x0 is None else x0
    results = []
    for _ in range(steps):
        res = ctl.solve(x, reference)
        results.append(res)
        x = plant.A @ x + plant.B @ res.u
    return x, results


# ---------------------------------------------------------------------------- affine_form
@pytest.mark.parametrize("name, params", [
    ("equilibrium_prior", {}),
    ("residual", {}),
    ("hybrid", {}),
    ("hybrid", {"clip_x": 50.0, "clip_u": 50.0, "residual__clip": 50.0, "beta": 0.3}),
    ("hybrid", {"residual__lift": IdentityLift(columns=[0, 1, 2, 6, 7])}),
])
def test_affine_form_equals_step(linear_data, name, params):
    equilibria, train = linear_data
    p = make_predictor(name, **params).fit(equilibria=equilibria, trajectories=train)
    A, B, c = affine_form(p)
    assert A.shape == (6, 6) and B.shape == (6, 2) and c.shape == (6,)
    x, u = train.x[:, 3], train.u[:, 3]
    assert np.abs(x @ A.T + u @ B.T + c - p.step(x, u)).max() <= 1e-10 * max(1.0, np.abs(x).max())


def test_affine_form_refuses_nonaffine(linear_plant, linear_data):
    equilibria, train = linear_data
    cases = [
        make_predictor("neural_hybrid", anchor__hidden_layer_sizes=(4,), anchor__max_iter=5),
        make_predictor("hybrid", residual__lift="quadratic"),
        make_predictor("hybrid", anchor__lift=HermiteLift(2)),
        make_predictor("physics_hybrid", anchor__function=nonlinear_prior(linear_plant, linear_plant.A)),
    ]
    for p in cases:
        p.fit(equilibria=equilibria, trajectories=train)
        assert not is_affine(p)
        with pytest.raises(ValueError, match="not affine"):
            affine_form(p)


def test_affinity_is_read_from_the_expressions_not_the_class(linear_plant, linear_data):
    """A physics prior whose one-step function is linear is affine (the QP), a nonlinear one is not."""
    equilibria, train = linear_data
    linear = make_predictor("physics_hybrid", anchor__function=linear_plant.one_step_function(0.8 * linear_plant.A))
    linear.fit(equilibria=equilibria, trajectories=train)
    assert is_affine(linear) and MPController(linear, [0, 1], -1, 1).method == "qp"
    A, B, c = affine_form(linear)
    x, u = train.x[:, 3], train.u[:, 3]
    assert np.abs(x @ A.T + u @ B.T + c - linear.step(x, u)).max() <= 1e-10 * max(1.0, np.abs(x).max())


def test_condense_matches_simulation(linear_plant):
    rng = np.random.default_rng(0)
    A, B, c = linear_plant.A, linear_plant.B, rng.normal(size=6)
    C = np.eye(6)[[0, 3]]
    Phi, Gamma, Psi = condense(A, B, c, C, 5)
    x0, U = rng.normal(size=6), rng.normal(size=(5, 2))
    x, Y = x0, []
    for u in U:
        x = A @ x + B @ u + c
        Y.append(C @ x)
    assert np.abs(Phi @ x0 + Gamma @ U.ravel() + Psi @ c - np.concatenate(Y)).max() < 1e-12


# ---------------------------------------------------------------------------- closed loop
def test_qp_and_sqp_rti_reach_the_target_and_agree(exact_hybrid, linear_plant, target):
    plans = {}
    for method in ("qp", "sqp_rti"):
        ctl = MPController(exact_hybrid, [0, 1], -1.0, 1.0, ControllerConfig(horizon=10, method=method))
        assert ctl.method == method
        x, results = closed_loop(ctl, linear_plant, target)
        assert np.abs(x[:2] - target).max() < 1e-8
        assert all(r.status.solved and not r.status.fallback for r in results)
        plans[method] = np.stack([r.plan for r in results])
    assert np.abs(plans["qp"] - plans["sqp_rti"]).max() < 1e-8
    assert MPController(exact_hybrid, [0], -1, 1).method == "qp"  # auto: affine -> QP


def test_qp_and_ipopt_agree_on_the_same_cost(exact_hybrid, target):
    cfg = dict(horizon=8, du_max=0.1, weights=TrackingWeights(q=1.0, r=1e-3, s=1e-2, q_terminal=5.0))
    x0 = np.array([0.5, -0.3, 0.2, 0.0, 0.1, -0.4])
    ref = np.linspace(0, 1, 8)[:, None] * target  # a ramp: reference preview (N, n_y)
    sols = {}
    for method in ("qp", "ipopt"):
        ctl = MPController(exact_hybrid, [0, 1], -1.0, 1.0, ControllerConfig(method=method, **cfg))
        sols[method] = (ctl, ctl.solve(x0, ref))
    (cq, rq), (ci, ri) = sols["qp"], sols["ipopt"]
    assert rq.status.solved and ri.status.solved
    assert np.abs(rq.plan - ri.plan).max() < 1e-6
    mid = np.zeros(2)
    jq = cq.cost_value(x0, ref, rq.plan, u_prev=mid)
    ji = ci.cost_value(x0, ref, ri.plan, u_prev=mid)
    assert abs(jq - ji) <= 1e-8 * max(1.0, abs(jq))
    assert np.abs(rq.outputs - ri.outputs).max() < 1e-6


# ---------------------------------------------------------------------------- offset-free
def biased(predictor, bias=0.05):
    """A copy whose affine offset c is wrong by a constant (residual intercept shifted)."""
    p = copy.deepcopy(predictor)
    p.residual_.intercept_ = p.residual_.intercept_ + bias
    return p


def test_offset_free_tracking_with_a_wrong_model_offset(exact_hybrid, linear_plant, target):
    wrong = biased(exact_hybrid)
    assert np.abs(affine_form(wrong)[2] - affine_form(exact_hybrid)[2]).max() > 1e-2
    errors = {}
    for model in ("state", None):
        for method in ("qp", "sqp_rti"):
            cfg = ControllerConfig(horizon=10, method=method, estimator=DisturbanceEstimator(model, gain=0.7))
            x, _ = closed_loop(MPController(wrong, [0, 1], -1.0, 1.0, cfg), linear_plant, target, steps=120)
            errors[model, method] = np.abs(x[:2] - target).max()
    assert errors["state", "qp"] < 1e-6 and errors["state", "sqp_rti"] < 1e-6
    assert errors[None, "qp"] > 1e-3 and errors[None, "sqp_rti"] > 1e-3


def test_output_disturbance_model_removes_most_of_the_offset(exact_hybrid, linear_plant, target):
    wrong = biased(exact_hybrid)
    cfg = ControllerConfig(horizon=10, estimator=DisturbanceEstimator("output"))
    ctl = MPController(wrong, [0, 1], -1.0, 1.0, cfg)
    x, results = closed_loop(ctl, linear_plant, target, steps=150)
    plain = MPController(wrong, [0, 1], -1.0, 1.0, ControllerConfig(horizon=10, estimator=DisturbanceEstimator(None)))
    x_plain, _ = closed_loop(plain, linear_plant, target, steps=150)
    assert results[-1].disturbance.shape == (2,)
    assert np.abs(x[:2] - target).max() < 0.2 * np.abs(x_plain[:2] - target).max()


def test_sqp_rti_on_a_nonlinear_model_is_offset_free(linear_data, linear_plant, target):
    equilibria, train = linear_data
    p = make_predictor("neural_hybrid", anchor__hidden_layer_sizes=(8,), anchor__max_iter=200,
                       residual__lift="quadratic").fit(equilibria=equilibria, trajectories=train)
    ctl = MPController(p, [0, 1], -1.0, 1.0, ControllerConfig(horizon=10, du_max=0.3))
    assert ctl.method == "sqp_rti"
    x, results = closed_loop(ctl, linear_plant, target, steps=150)
    assert all(r.status.solved for r in results)
    assert np.abs(x[:2] - target).max() < 1e-6


# ---------------------------------------------------------------------------- bounds, u_prev, status
@pytest.mark.parametrize("method", ["qp", "sqp_rti", "ipopt"])
def test_inputs_and_rates_exactly_within_bounds(exact_hybrid, linear_plant, target, method):
    lo, hi, du = np.array([-0.25, -1.0]), np.array([0.35, 0.15]), np.array([0.05, 0.02])
    cfg = ControllerConfig(horizon=8, method=method, du_max=du, weights=TrackingWeights(s=1e-6))
    ctl = MPController(exact_hybrid, [0, 1], lo, hi, cfg)
    x, results = closed_loop(ctl, linear_plant, 3 * target, steps=25)  # unreachable: bounds active
    prev = np.zeros(2)  # the middle of the box [lo, hi] is not 0, but reset sets u_prev = middle
    prev = (lo + hi) / 2
    active = False
    for r in results:
        assert r.plan.shape == (8, 2) and r.outputs.shape == (8, 2)
        assert np.all(r.plan >= lo) and np.all(r.plan <= hi)
        steps = np.diff(np.vstack([prev, r.plan]), axis=0)
        assert np.all(np.abs(steps) <= du + 1e-12)
        active |= bool(np.any(np.isclose(np.abs(steps[0]), du)) or np.any(np.isclose(r.u, lo)) or np.any(np.isclose(r.u, hi)))
        prev = r.u  # u_prev is the applied input
    assert active


def test_u_prev_override_and_reset(exact_hybrid, target):
    ctl = MPController(exact_hybrid, [0, 1], -1, 1, ControllerConfig(horizon=5, du_max=0.01))
    r1 = ctl.solve(np.zeros(6), target)
    assert np.all(np.abs(r1.u) <= 0.01 + 1e-12)  # u_prev = middle of the box = 0
    r2 = ctl.solve(np.zeros(6), target, u_prev=[0.5, 0.5])
    assert np.all(np.abs(r2.u - 0.5) <= 0.01 + 1e-12)
    ctl.reset(u_prev=[-0.5, 0.2])
    r3 = ctl.solve(np.zeros(6), target)
    assert np.all(np.abs(r3.u - [-0.5, 0.2]) <= 0.01 + 1e-12)


def test_solver_failure_is_reported_and_the_fallback_used(exact_hybrid, target):
    ctl = MPController(exact_hybrid, [0, 1], -1, 1, ControllerConfig(horizon=6, du_max=0.1))
    ok = ctl.solve(np.zeros(6), target)
    assert ok.status.solved and not ok.status.fallback
    # u_prev far outside the box with a rate bound: the QP is infeasible
    bad = ctl.solve(np.zeros(6), target, u_prev=[5.0, 5.0])
    assert not bad.status.solved and bad.status.fallback and bad.status.status
    assert np.array_equal(bad.plan[:-1], np.clip(ok.plan[1:], -1, 1))  # the shifted previous plan
    assert np.all(bad.u >= -1) and np.all(bad.u <= 1)
    again = ctl.solve(np.zeros(6), target, u_prev=bad.u)  # recovers
    assert again.status.solved and not again.status.fallback


@pytest.mark.parametrize("plugin", ["qpoases", "osqp"])
def test_other_qp_plugins_agree(exact_hybrid, target, plugin):
    x0 = np.array([0.5, -0.3, 0.2, 0.0, 0.1, -0.4])
    base = MPController(exact_hybrid, [0, 1], -1, 1, ControllerConfig(horizon=8, du_max=0.1)).solve(x0, target)
    other = MPController(exact_hybrid, [0, 1], -1, 1,
                         ControllerConfig(horizon=8, du_max=0.1, qp=QPSolverConfig(plugin))).solve(x0, target)
    assert other.status.solved
    assert np.abs(base.plan - other.plan).max() < 1e-5


def test_quiet_solvers(exact_hybrid, target, capfd):
    for method in ("qp", "ipopt", "sqp_rti"):
        MPController(exact_hybrid, [0, 1], -1, 1, ControllerConfig(horizon=5, method=method)).solve(np.zeros(6), target)
    # (qpOASES prints its licence banner once per process and OSQP a "Polishing not needed"
    # line whatever their print options: not covered here)
    out = capfd.readouterr()
    assert out.out == "" and out.err == ""


def test_controller_errors(exact_hybrid, linear_data):
    equilibria, train = linear_data
    nonaffine = make_predictor("hybrid", residual__lift="quadratic").fit(equilibria=equilibria, trajectories=train)
    with pytest.raises(ValueError, match="affine"):
        MPController(nonaffine, [0], -1, 1, ControllerConfig(method="qp"))
    with pytest.raises(ValueError, match="outputs"):
        MPController(exact_hybrid, [6], -1, 1)
    with pytest.raises(ValueError, match="u_min < u_max"):
        MPController(exact_hybrid, [0], 1, -1)
    with pytest.raises(ValueError, match="method"):
        ControllerConfig(method="magic")
    with pytest.raises(ValueError, match="r or s"):
        TrackingWeights(r=0.0, s=0.0)
    ctl = MPController(exact_hybrid, [0, 1], -1, 1, ControllerConfig(horizon=4))
    with pytest.raises(ValueError, match="reference"):
        ctl.solve(np.zeros(6), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="state x"):
        ctl.solve(np.zeros(5), np.zeros(2))


# ---------------------------------------------------------------------------- SQP-RTI linearisation
@pytest.mark.parametrize("name, params", [
    ("neural_hybrid", {"anchor__hidden_layer_sizes": (8, 8), "anchor__max_iter": 50}),
    ("neural_hybrid", {"anchor__hidden_layer_sizes": (8,), "anchor__max_iter": 50, "clip_u": 1.2}),
    ("hybrid", {"clip_u": 1.0}),
    ("neural_prior", {"anchor__hidden_layer_sizes": (6,), "anchor__max_iter": 50}),
    ("residual", {}),
])
def test_stage_linearisation_equals_the_rollout_jacobian(linear_data, name, params):
    from export.linearise import StageLinearisation, state_affine
    from export import to_casadi

    equilibria, train = linear_data
    p = make_predictor(name, **params).fit(equilibria=equilibria, trajectories=train)
    assert state_affine(p)
    rng = np.random.default_rng(1)
    U0 = rng.uniform(-1.3, 1.3, size=(7, 2))
    x0 = train.x[0, 4]
    lin = {}
    for how, backend in [("stage", "numpy"), ("stage", "casadi"), ("rollout", "auto")]:
        cfg = ControllerConfig(horizon=7, method="sqp_rti", linearisation=how, linearisation_backend=backend)
        ctl = MPController(p, [0, 2, 5], -2, 2, cfg)
        assert ctl.linearisation == how
        if how == "stage":
            assert ctl.backend.stage.backend == backend
        lin[how, backend] = ctl.backend.linearise(x0, U0, np.zeros(6))
    # the numpy route's h(u) equals the exported Function, its Jacobian CasADi's AD
    S = StageLinearisation(p, to_casadi(p), 7, "numpy")
    H, dH = S(U0)
    F = to_casadi(p)
    assert np.abs(H - np.stack([np.asarray(F(S.x_bar, u)).ravel() for u in U0])).max() < 1e-12
    ref_Y, ref_J = lin["rollout", "auto"]
    for key in [("stage", "numpy"), ("stage", "casadi")]:
        Y, J = lin[key]
        assert np.abs(Y - ref_Y).max() < 1e-10 * max(1, np.abs(ref_Y).max())
        assert np.abs(J - ref_J).max() < 1e-10 * max(1, np.abs(ref_J).max())


def test_rollout_linearisation_for_non_state_affine_models(linear_plant, linear_data, target):
    equilibria, train = linear_data
    p = make_predictor("physics_hybrid", anchor__function=nonlinear_prior(linear_plant, 0.8 * linear_plant.A))
    p.fit(equilibria=equilibria, trajectories=train)
    ctl = MPController(p, [0, 1], -1.0, 1.0, ControllerConfig(horizon=10))
    assert ctl.method == "sqp_rti" and ctl.linearisation == "rollout"
    x, results = closed_loop(ctl, linear_plant, target, steps=80)
    assert all(r.status.solved for r in results)
    assert np.abs(x[:2] - target).max() < 1e-6  # offset-free despite the model error


# ---------------------------------------------------------------------------- parallel model, target, terminal
PARALLEL_CASES = [
    ("qp", None, None),
    ("sqp_rti", None, None),
    ("qp", "steady_state", "lyapunov"),
    ("sqp_rti", "steady_state", "lyapunov"),
]


@pytest.mark.parametrize("method, tgt, terminal", PARALLEL_CASES)
def test_parallel_model_removes_a_constant_model_offset(exact_hybrid, linear_plant, target, method, tgt, terminal):
    """A linear plant and a model whose constant c is deliberately wrong: the parallel model
    (L = 0) with the output disturbance d = y - C x_hat leaves no steady-state error."""
    wrong = biased(exact_hybrid)
    weights = TrackingWeights(r=1e-2 if tgt else 0.0)
    cfg = ControllerConfig(horizon=10, method=method, weights=weights, target=tgt, terminal=terminal,
                           estimator=DisturbanceEstimator("parallel", gain=0.5))
    ctl = MPController(wrong, [0, 1], -1.0, 1.0, cfg)
    x, results = closed_loop(ctl, linear_plant, target, steps=150)
    assert all(r.status.solved for r in results)
    assert np.abs(x[:2] - target).max() < 1e-6
    assert ctl.model_state.shape == (6,) and results[-1].disturbance.shape == (2,)
    assert (results[-1].u_target is None) == (tgt is None)
    plain = MPController(wrong, [0, 1], -1.0, 1.0, ControllerConfig(horizon=10, method=method,
                                                                      estimator=DisturbanceEstimator(None)))
    assert np.abs(closed_loop(plain, linear_plant, target, steps=150)[0][:2] - target).max() > 1e-3


def test_steady_state_target_solves_the_model_equations(exact_hybrid, target):
    cfg = ControllerConfig(horizon=5, target="steady_state", estimator=DisturbanceEstimator("parallel"))
    ctl = MPController(exact_hybrid, [0, 1], -1.0, 1.0, cfg)
    A, B, c = affine_form(exact_hybrid)
    d = np.array([0.01, -0.02])
    u_s, x_s = ctl.steady_state(target, d_out=d)
    assert np.abs(A @ x_s + B @ u_s + c - x_s).max() < 1e-10
    assert np.abs(x_s[:2] + d - target).max() < 1e-8  # square and reachable: exact up to the tiny Tikhonov term
    np.testing.assert_allclose(ctl.target.gain @ (u_s - U_STAR), -d, atol=1e-7)  # target = y_ss(U_STAR) of the exact model
    # the state-affine (stage SQP-RTI) route agrees
    rti = MPController(exact_hybrid, [0, 1], -1.0, 1.0, ControllerConfig(horizon=5, method="sqp_rti", target="steady_state"))
    u2, x2 = rti.steady_state(target, d_out=d)
    assert np.abs(u2 - u_s).max() < 1e-7 and np.abs(x2 - x_s).max() < 1e-7


def test_lyapunov_terminal_cost_is_the_tail_of_the_output_cost(exact_hybrid):
    cfg = ControllerConfig(horizon=4, target="steady_state", terminal="lyapunov")
    ctl = MPController(exact_hybrid, [0, 1], -1.0, 1.0, cfg)
    A = affine_form(exact_hybrid)[0]
    dx = np.random.default_rng(3).normal(size=6)
    tail, e = 0.0, dx
    for _ in range(400):  # outputs k = N+1, N+2, ... with the input held at u_s
        e = A @ e
        tail += (ctl.C @ e) @ (ctl.cost.wy[:2] * (ctl.C @ e))
    assert abs(dx @ ctl.backend.horizon.Pt @ dx - tail) < 1e-9 * max(1.0, tail)


def test_a_new_input_map_condenses_as_a_fresh_build(exact_hybrid):
    """set_input_map (online adaptation: B and c change, A does not) reuses what depends on A
    alone; its condensed QP equals one built from scratch with the new (B, c), and Gamma's
    blocks are C A^(k-j) B."""
    cfg = ControllerConfig(horizon=5, target="steady_state", terminal="lyapunov", du_max=0.2)
    ctl = MPController(exact_hybrid, [0, 1], -1.0, 1.0, cfg)
    A, B, c, C, e = ctl.backend.horizon.affine
    rng = np.random.default_rng(4)
    B2, c2 = B + 0.1 * rng.normal(size=B.shape), c + 0.1 * rng.normal(size=c.shape)
    ctl.backend.set_input_map(B2, c2)
    fresh = type(ctl.backend)(dataclasses.replace(ctl.backend.horizon, affine=(A, B2, c2, C, e)), QPSolverConfig())
    Phi, G, Psi = condense(A, B2, c2, C, 5)
    np.testing.assert_allclose(ctl.backend._G, G, rtol=0, atol=1e-13)
    np.testing.assert_allclose(ctl.backend._Phi, Phi, rtol=0, atol=1e-13)
    for name in ("_H", "_L", "_GzPt", "_GzPt_AN", "_GzPt_SN"):
        np.testing.assert_allclose(getattr(ctl.backend, name), getattr(fresh, name), rtol=1e-12, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(G[2 * 2:3 * 2, 0:2], C @ A @ A @ B2, atol=1e-13)  # block (2, 0)
    # the terminal terms from their definition: z_N's sensitivity to u_j is A^(N-1-j) B
    mp = np.linalg.matrix_power
    GzN = np.hstack([mp(A, 4 - j) @ B2 for j in range(5)])
    Pt = ctl.backend.horizon.Pt
    np.testing.assert_allclose(ctl.backend._GzPt_AN, 2 * GzN.T @ Pt @ mp(A, 5), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ctl.backend._GzPt_SN, 2 * GzN.T @ Pt @ sum(mp(A, m) for m in range(5)), rtol=1e-12,
                               atol=1e-12)


def test_qp_sqp_rti_and_ipopt_agree_with_target_and_terminal(exact_hybrid, target):
    cfg = dict(horizon=8, du_max=0.1, weights=TrackingWeights(q=1.0, r=1e-2, s=1e-2), target="steady_state",
               terminal="lyapunov", estimator=DisturbanceEstimator("parallel"))
    x0 = np.array([0.5, -0.3, 0.2, 0.0, 0.1, -0.4])
    plans = {}
    for method in ("qp", "sqp_rti", "ipopt"):
        ctl = MPController(exact_hybrid, [0, 1], -1.0, 1.0, ControllerConfig(method=method, **cfg))
        res = ctl.solve(x0, target)
        assert res.status.solved
        plans[method] = res.plan
    assert np.abs(plans["qp"] - plans["ipopt"]).max() < 1e-6
    assert np.abs(plans["qp"] - plans["sqp_rti"]).max() < 1e-8


def test_target_and_terminal_errors(exact_hybrid, linear_data):
    with pytest.raises(ValueError, match="needs target"):
        ControllerConfig(terminal="lyapunov")
    with pytest.raises(ValueError, match="target must be"):
        ControllerConfig(target="x")
    with pytest.raises(ValueError, match="observer_gain"):
        DisturbanceEstimator("parallel", observer_gain=2.0)
    equilibria, train = linear_data
    p = make_predictor("hybrid", residual__lift="quadratic").fit(equilibria=equilibria, trajectories=train)
    with pytest.raises(ValueError, match="target='steady_state' needs"):
        MPController(p, [0, 1], -1.0, 1.0, ControllerConfig(horizon=4, target="steady_state"))
    with pytest.raises(ValueError, match="needs ControllerConfig"):
        MPController(exact_hybrid, [0, 1], -1.0, 1.0, ControllerConfig(horizon=4)).steady_state([0.0, 0.0])


@pytest.mark.parametrize("preset, params", [
    ("hybrid", {}),
    ("neural_hybrid", {"anchor__hidden_layer_sizes": (16,), "anchor__max_iter": 200}),
])
def test_the_certified_configuration_is_a_qp_and_reaches_the_target(linear_data, linear_plant, target, preset, params):
    """Issue 16's certified family (multi-step training, no state or residual saturation) plugs
    into the MPC unchanged: the linear anchor keeps it affine (the QP), the neural anchor makes it
    nonlinear in u (SQP-RTI); both reach the target on the true plant, the linear one exactly."""
    equilibria, train = linear_data
    p = make_predictor(preset, clip_x=None, residual__clip=None, residual__alpha=1e-10, multistep_iterations=2,
                       multistep_horizon=10, **params).fit(equilibria=equilibria, trajectories=train)
    ctl = MPController(p, [0, 1], -1.0, 1.0, ControllerConfig(horizon=10, estimator=DisturbanceEstimator("state")))
    assert ctl.method == ("qp" if preset == "hybrid" else "sqp_rti")
    x, results = closed_loop(ctl, linear_plant, target, steps=60)
    assert all(r.status.solved for r in results)
    assert np.abs(x[:2] - target).max() < (1e-8 if preset == "hybrid" else 1e-3)
