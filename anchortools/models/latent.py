"""The latent-state anchored predictor: an equilibrium anchor plus a linear latent-state residual.

In the normalised coordinates of :class:`~anchortools.models.predictors.AnchoredPredictor`
(state ``z``, input ``v``), with the fitted anchor's prior ``p_k = P(v_k)`` and the pull
``zbar_k = (1 - beta) z_k + beta p_k``, the **anchored residual sequence** of the training
trajectories (D1) is ``r_k = z_{k+1} - zbar_k``. It is modelled as the output of a linear latent
system driven by the latent input ``w_k`` (the input itself, or the anchor's prior in principal
coordinates, ``latent_input``):

    s_{k+1} = A s_k + B w_k + c,        r_k = C s_k + D w_k + e,

identified by the toolkit's multi-experiment subspace routine (:mod:`anchortools.models.subspace`,
with feedthrough) on the per-trajectory sequences ``(w, r)``. The predictor's state is the joint
``[z; s]``:

    z_{k+1} = (1 - beta) z_k + beta P(v_k) + C s_k + D w_k + e,        s_{k+1} = A s_k + B w_k + c.

**Equilibrium consistency.** At a constant input the residual must vanish, so that the model's
equilibrium is exactly the anchor's ``P(v)``: the DC gain of the latent system is zero,
``C (I - A)^-1 B + D = 0`` and ``C (I - A)^-1 c + e = 0``. With ``s_ss(w) = (I - A)^-1 (B w + c)``
the latent steady state under ``w`` the output equation is therefore ``r_k = C (s_k - s_ss(w_k))``
-- the residual is a linear map of the latent state's deviation from its steady state -- and
``D = -C (I - A)^-1 B``, ``e = -C (I - A)^-1 c`` follow from ``C``. At rest under ``v`` the model
sits at ``z = P(v)``, ``s = s_ss(w(v))``.

**Output equation** (``output_fit``). ``[A B c]`` come from the subspace projection's state
sequence (its eigenvalues beyond the margin projected, see below). ``C`` is then a linear least
squares problem under the constraint above, fitted either

* ``"rollout"`` (default): to the **open-loop rollouts** of the training trajectories from rest
  at their first sample. With A, B, c fixed the latent states of a rollout are known, and the
  rollout ``z_k = b_k + C phi_k`` is affine in C (``b_{k+1} = (1 - beta) b_k + beta p_k`` from
  ``b_0 = z_0``, ``phi_{k+1} = (1 - beta) phi_k + s_k - s_ss(w_k)`` from 0), so the rollout
  error is minimised exactly (the criterion the predictors are judged on; C = 0, the anchor's
  pull alone, is one of the candidates, so the training rollouts are never worse than it);
* ``"projection"``: one step ahead on the projection's state sequence (classical N4SID).

On noise-free data of an LTI residual both give the exact model. ``output_rank`` lets the
projection see the residual's leading principal directions only (a rod's 144 correlated state
entries would otherwise swamp its regression); ``C`` is fitted on every varying dimension.

**Certificate.** The joint state matrix is block triangular, ``[[(1 - beta) I, C], [0, A]]``, so
the model is stable exactly when ``0 < beta <= 1`` and ``rho(A) < 1``. If the identified ``A`` is
not inside ``stability_margin``, its eigenvalues beyond the margin are scaled onto it (the
others are kept; a uniform scaling when the eigenvectors are ill-conditioned), ``B`` and ``c``
are refitted for that ``A``, and ``shrink_factor_ = margin / rho(A_fit)`` reports the change.
:meth:`LatentAnchoredPredictor.embedded_state_matrix` is the joint matrix for
:func:`~anchortools.analysis.lyapunov.lyapunov_certificate`.

**Initial latent state.** The open-loop protocol gives ``x0`` alone. The plant is then taken
to be at rest at ``x0`` before the first sample: under the input ``v*`` that holds ``x0`` at rest,
``v* = argmin_v ||P(v) - z_0||`` over the varying state dimensions (least squares, exact for an
affine anchor; Gauss-Newton with the anchor's exact Jacobian otherwise), the latent state is its steady state,
``s_0 = s_ss(w(v*))``. With a measured past (``rollout(x0, u, past=(x_past, u_past))``,
``encode(x, past)``) a steady-state Kalman filter runs from rest at the oldest past sample
through the past to ``x0``. Its gain comes from the discrete algebraic Riccati equation
(``scipy.linalg.solve_discrete_are``) with the identification's residual covariances: Q of the
state equation on the projection's state sequence; R of the output equation -- on that state
sequence, with the cross-covariance S, for ``output_fit="projection"``; along the training
rollouts, with S = 0, for ``"rollout"`` (whose C is fitted to the simulated latent states, not
to the projection's) -- each plus ``noise_floor`` times the
mean variance of the latent states (Q) or of the residuals (R), so that the filter is defined,
and converges, on noise-free data too (when the Schur method refuses a pencil with eigenvalues
near the unit circle, the Riccati difference iteration gives the same solution). The filter's correction, after the input ``u_k`` and
the new measurement ``x_{k+1}``, is

    s_{k+1} = A s_k + B w_k + c + K (z_{k+1} - zhat_{k+1}),    zhat_{k+1} from the measured z_k,

and the joint state takes the measured ``x_{k+1}`` (:meth:`LatentAnchoredPredictor.correct`,
:class:`LatentStateFilter` for closed loop).

**State-space form** (:class:`~anchortools.core.capabilities.CasadiForm`). The exported state is
``z_k = [y_k; s_k]`` (physical state, n_x entries, then the latent state; ``n_z = n_x + order``),
``casadi_output(z) = z[:n_x]`` and ``encode(x, past)`` the initialisation above.

Users pass and receive physical units; the state dimensions that do not vary on D1 (z-scored
spread at most :data:`~anchortools.models.baselines._normalised.CONSTANT_SPREAD`) get no latent
residual and follow the anchor's pull.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg
from sklearn.base import clone
from sklearn.utils.validation import check_is_fitted

from anchortools.core._validation import InstanceOf, Interval, Optional, Options
from anchortools.core.estimator import Predictor
from anchortools.core.intervals import affine_box
from anchortools.core.normalization import DEFAULT_EPS, ZScore, saved_scalers
from anchortools.core.rollouts import rollout_map
from anchortools.models.anchors import ANCHORS, Anchor
from anchortools.models.baselines._normalised import CONSTANT_SPREAD
from anchortools.models.subspace import choose_block_rows, fit_state_equation, lstsq, state_sequence

__all__ = ["EQUILIBRIUM_ANCHORS", "LatentAnchoredPredictor", "LatentStateFilter", "project_spectrum"]

#: The anchors a latent predictor takes: those with an equilibrium map P(u).
EQUILIBRIUM_ANCHORS = {name: cls for name, cls in ANCHORS.items() if cls.needs_equilibria}
#: Principal directions of the prior whose singular value is below this fraction of the largest
#: are left out of the latent input (``latent_input="prior"``, ``prior_rank=None``).
PRIOR_TOL = 1e-6
#: Eigenvector condition number above which the spectral projection scales A uniformly.
MAX_EIGVEC_COND = 1e8
#: Gauss-Newton iterations of the anchor's inverse (nonlinear anchors; exact Jacobians by CasADi).
INVERSE_ITERATIONS = 30

_positive = Interval(0, None, "neither")


def project_spectrum(A, margin: float) -> tuple[np.ndarray, float]:
    """``A`` with the eigenvalues beyond ``margin`` scaled onto it (module docstring).

    Parameters
    ----------
    A : array (n, n)
        Real state matrix.
    margin : float in (0, 1)
        The largest admitted spectral radius.

    Returns
    -------
    A : array (n, n)
        Real, with spectral radius at most ``margin`` (``A`` itself when it already is).
    shrink : float
        ``margin / rho(A)`` when projected, else 1.
    """
    A = np.asarray(A, dtype=float)
    lam, V = np.linalg.eig(A)
    rho = float(np.abs(lam).max())
    if rho <= margin:
        return A, 1.0
    shrink = float(margin) / rho
    if np.linalg.cond(V) < MAX_EIGVEC_COND:
        scaled = lam * np.minimum(1.0, float(margin) / np.abs(lam))  # conjugate pairs alike: a real result
        out = np.real((V * scaled) @ np.linalg.inv(V))
        if float(np.abs(np.linalg.eigvals(out)).max()) <= float(margin) * (1 + 1e-9):
            return out, shrink
    return A * shrink, shrink


def _riccati_iteration(A, C, Q, R, S, iterations: int = 20000, rtol: float = 1e-12) -> np.ndarray:
    """The filter Riccati equation's solution by its difference iteration from ``P = Q``: the
    fallback when the Schur method of ``solve_discrete_are`` refuses a pencil with eigenvalues
    near the unit circle (high orders, modes at the stability margin). With A stable and
    Q, R positive definite the iteration converges; ValueError if it does not."""
    P = Q.copy()
    for _ in range(iterations):
        G = A @ P @ C.T + S
        nxt = A @ P @ A.T + Q - G @ np.linalg.solve(C @ P @ C.T + R, G.T)
        nxt = (nxt + nxt.T) / 2.0
        if np.abs(nxt - P).max() <= rtol * max(np.abs(nxt).max(), np.finfo(float).tiny):
            return nxt
        P = nxt
    raise ValueError("LatentAnchoredPredictor: the Kalman filter's Riccati iteration did not converge")


class LatentAnchoredPredictor(Predictor):
    """An equilibrium anchor plus a linear latent-state residual (see the module docstring).

    Parameters
    ----------
    anchor : EquilibriumPrior or NeuralPrior
        The equilibrium anchor, fitted on D2 (required).
    beta : float in (0, 1], default=0.5
        Anchoring strength of the pull.
    anchor_time_constant : float > 0 or None, default=None
        The pull as a time constant tau (s): ``beta = 1 - exp(-dt / tau)``; None uses ``beta``.
    order : int >= 1, default=4
        Latent order ``n`` (at most ``block_rows`` times the varying state dimensions).
    block_rows : int >= 1 or None, default=None
        Block rows ``i`` of the subspace identification (past and future horizon, samples);
        None: the largest ``i <= 10`` with at least 5 Hankel windows per regressor
        (:func:`~anchortools.models.subspace.choose_block_rows`).
    latent_input : {"input", "prior"}, default="input"
        What drives the latent system: ``"input"`` the normalised input ``v``; ``"prior"`` the
        anchor's prior in its principal coordinates over D1, ``w = (P(v) - mean) Q`` (for a
        plant whose dynamics act on a nonlinear function of the input that the anchor's lift
        represents; with an affine anchor it spans the same inputs as ``"input"``).
    prior_rank : int >= 1 or None, default=None
        Principal directions of ``P`` kept by ``"prior"``; None: those above 1e-6 of the largest.
    clip_u : float > 0 or None, default=None
        Saturation of the normalised inputs.
    eps : float > 0, default=1e-8
        Added to the standard deviations of the normalisers.
    stability_margin : float in (0, 1), default=0.99
        The largest admitted spectral radius of ``A`` (module docstring, "Certificate").
    noise_floor : float > 0, default=1e-6
        Relative floor of the Kalman filter's noise covariances (module docstring).
    output_fit : {"rollout", "projection"}, default="rollout"
        How ``C`` is fitted (module docstring, "Output equation"): to the open-loop rollouts of
        the training trajectories (``"rollout"``), or to the subspace projection's state
        sequence, one step ahead (``"projection"``, classical N4SID).
    output_rank : int >= 1 or None, default=None
        The subspace projection sees the residual's top ``output_rank`` principal directions
        over D1 (None: every varying dimension): a rod's 144 correlated state entries would
        otherwise swamp its regression (``i (2 n_w + n_r)`` regressors) and force one block row.

    Attributes
    ----------
    anchor_ : fitted copy of ``anchor``
    A_, B_, c_ : arrays (n, n), (n, n_w), (n,)
        Latent dynamics ``s+ = A s + B w + c``.
    C_, D_, e_ : arrays (n_x, n), (n_x, n_w), (n_x,)
        Residual ``r = C s + D w + e`` (zero rows on the constant state dimensions), with zero
        DC gain.
    kalman_gain_ : array (n, n_x)
        Steady-state Kalman gain (zero columns on the constant dimensions).
    prior_mean_, prior_basis_ : arrays (n_x,), (n_x, n_w) or None
        The principal coordinates of the prior (``latent_input="prior"``).
    varying_ : bool array (n_x,)
        State dimensions with a latent residual.
    singular_values_ : array
        Singular values of the projection (for choosing ``order``).
    order_, block_rows_ : int
    spectral_radius_fit_ : float
        rho(A) as identified, before the projection.
    spectral_radius_ : float
        rho(A) of the model.
    shrink_factor_ : float
        ``stability_margin / spectral_radius_fit_`` when A was projected, else 1.
    x_scaler_, u_scaler_ : ZScore
    input_box_ : tuple (lo, hi)
        Normalised input box (D1 and D2) of the certificate.
    n_z_ : int
        ``n_x + order``.
    n_x_, n_u_, dt_, layout_, state_std_
        See :class:`~anchortools.core.estimator.Predictor`.
    """

    _parameter_constraints = {
        "anchor": Optional(InstanceOf((Anchor,))),
        "beta": Interval(0, 1, "right"),
        "anchor_time_constant": Optional(_positive),
        "order": Interval(1, None, "left", integer=True),
        "block_rows": Optional(Interval(1, None, "left", integer=True)),
        "latent_input": Options(("input", "prior")),
        "prior_rank": Optional(Interval(1, None, "left", integer=True)),
        "clip_u": Optional(_positive),
        "eps": _positive,
        "stability_margin": Interval(0, 1, "neither"),
        "noise_floor": _positive,
        "output_fit": Options(("rollout", "projection")),
        "output_rank": Optional(Interval(1, None, "left", integer=True)),
    }
    _fitted_attr = "kalman_gain_"
    #: The component parameters and the classes each may hold (by the name a saved file stores).
    _components = {"anchor": EQUILIBRIUM_ANCHORS}

    def __init__(self, anchor=None, *, beta=0.5, anchor_time_constant=None, order=4, block_rows=None,
                 latent_input="input", prior_rank=None, clip_u=None, eps=DEFAULT_EPS, stability_margin=0.99,
                 noise_floor=1e-6, output_fit="rollout", output_rank=None):
        self.anchor = anchor
        self.beta = beta
        self.anchor_time_constant = anchor_time_constant
        self.order = order
        self.block_rows = block_rows
        self.latent_input = latent_input
        self.prior_rank = prior_rank
        self.clip_u = clip_u
        self.eps = eps
        self.stability_margin = stability_margin
        self.noise_floor = noise_floor
        self.output_fit = output_fit
        self.output_rank = output_rank

    # ------------------------------------------------------------------ structure
    @property
    def requires_equilibria(self) -> bool:
        return True

    @property
    def has_memory(self) -> bool:
        """A latent state: ``rollout`` and ``encode`` accept a measured past."""
        return True

    @property
    def effective_beta(self) -> float:
        """beta (from ``anchor_time_constant`` and the data's dt when given)."""
        if self.anchor_time_constant is None:
            return float(self.beta)
        check_is_fitted(self, "dt_")
        return float(-np.expm1(-self.dt_ / float(self.anchor_time_constant)))

    def _validate_params(self) -> None:
        super()._validate_params()
        if self.anchor is None or not self.anchor.needs_equilibria:
            raise ValueError(f"{type(self).__name__} needs an equilibrium anchor (one of "
                             f"{sorted(EQUILIBRIUM_ANCHORS)}), got {type(self.anchor).__name__}")
        if self.prior_rank is not None and self.latent_input != "prior":
            raise ValueError(f"{type(self).__name__}: prior_rank={self.prior_rank} is for latent_input='prior'")

    # ------------------------------------------------------------------ fitting
    def _fit(self, sets, equilibria) -> None:
        owner = type(self).__name__
        x_all = np.concatenate([s.x.reshape(-1, s.n_x) for s in sets])
        u_all = np.concatenate([s.u.reshape(-1, s.n_u) for s in sets])
        self.x_scaler_ = ZScore(self.eps).fit(x_all)
        self.u_scaler_ = ZScore(self.eps).fit(u_all)
        self.state_std_ = self.x_scaler_.std_
        z_all = self.x_scaler_.transform(x_all)
        self.varying_ = (z_all.max(axis=0) - z_all.min(axis=0)) > CONSTANT_SPREAD
        if not self.varying_.any():
            raise ValueError(f"{owner}: every state dimension is constant on the training data")
        us_eq, xs_eq = self._norm_u(equilibria.u), self.x_scaler_.transform(equilibria.x)
        self.anchor_ = clone(self.anchor).set_coordinates(self.x_scaler_, self.u_scaler_).fit_anchor(us_eq, xs_eq)
        boxes = np.concatenate([self._norm_u(u_all), us_eq])
        self.input_box_ = (boxes.min(axis=0), boxes.max(axis=0))

        seqs = [self._normalised_sequences(s) for s in sets]  # (zs, vs, ps) per set
        self._fit_latent_input(np.concatenate([p.reshape(-1, p.shape[2]) for _, _, p in seqs]))
        beta, var = self.effective_beta, self.varying_
        seqs = [(zs, ps, self._latent_input(vs, ps)) for zs, vs, ps in seqs]
        records = []
        for zs, ps, ws in seqs:
            r = zs[:, 1:] - (1.0 - beta) * zs[:, :-1] - beta * ps[:, :-1]
            records.append((r[..., var], ws[:, :-1]))
        n_r, n_w = int(var.sum()), records[0][1].shape[2]
        output_map = self._output_map(records)
        n_q = n_r if output_map is None else output_map.shape[0]
        i = choose_block_rows(owner, records, n_q, n_w, None if self.block_rows is None else int(self.block_rows))
        try:
            seq = state_sequence(records, int(self.order), i, output_map)
        except ValueError as exc:
            raise ValueError(f"{owner}: {exc}") from None
        self._identify(seq, seqs)
        self.singular_values_, self.order_, self.block_rows_ = seq.singular_values, int(self.order), i

    def _normalised_sequences(self, s):
        """(zs, vs, ps): normalised states, inputs and priors P(vs) of a trajectory set, (n, T, .)."""
        zs = self.x_scaler_.transform(s.x)
        vs = self._norm_u(s.u.reshape(-1, s.n_u)).reshape(s.u.shape)
        ps = self.anchor_.prior_values(vs.reshape(-1, s.n_u)).reshape(s.x.shape)
        return zs, vs, ps

    def _output_map(self, records):
        """The residual's top ``output_rank`` principal directions (q, n_r), or None (all outputs)."""
        if self.output_rank is None:
            return None
        R = np.concatenate([r.reshape(-1, r.shape[2]) for r, _ in records])
        q = int(self.output_rank)
        if q > R.shape[1]:
            raise ValueError(f"{type(self).__name__}: output_rank={q} exceeds the {R.shape[1]} varying state "
                             "dimensions")
        return np.linalg.svd(R - R.mean(axis=0), full_matrices=False)[2][:q]

    def _fit_latent_input(self, priors) -> None:
        """The principal coordinates of the prior over D1 (``latent_input="prior"``)."""
        self.prior_mean_ = self.prior_basis_ = None
        if self.latent_input != "prior":
            return
        mean = priors.mean(axis=0)
        _, sv, Vt = np.linalg.svd(priors - mean, full_matrices=False)
        if sv.size == 0 or not sv[0] > 0:
            raise ValueError(f"{type(self).__name__}: latent_input='prior' needs an anchor that varies over the "
                             "training inputs; this one is constant")
        rank = int((sv > PRIOR_TOL * sv[0]).sum()) if self.prior_rank is None else int(self.prior_rank)
        if rank > sv.size:
            raise ValueError(f"{type(self).__name__}: prior_rank={rank} exceeds the {sv.size} principal directions "
                             "of the prior on the training data")
        self.prior_mean_, self.prior_basis_ = mean, Vt[:rank].T

    def _identify(self, seq, sequences) -> None:
        """A, B, c (projected into the margin), the zero-DC-gain C, D, e and the Kalman gain;
        ``sequences`` are (zs, ps, ws) per training set, for the rollout fit of C."""
        A, B, c = fit_state_equation(seq)
        self.spectral_radius_fit_ = float(np.abs(np.linalg.eigvals(A)).max())
        A_proj, self.shrink_factor_ = project_spectrum(A, float(self.stability_margin))
        if self.shrink_factor_ < 1.0:
            A, B, c = fit_state_equation(seq, A_proj)
        n, var = A.shape[0], self.varying_
        self.A_, self.B_, self.c_ = A, B, c
        self._derive_state()
        output_cov = None
        if self.output_fit == "projection":
            X, W = seq.states, seq.inputs
            C_v = lstsq(X - self._ss_B @ W - self._ss_c[:, None], seq.outputs)  # on s - s_ss(w)
        else:
            C_v, output_cov = self._rollout_fit(sequences)
        D_v, e_v = -C_v @ self._ss_B, -C_v @ self._ss_c
        self.C_, self.D_, self.e_ = (np.zeros((self.n_x_, n)), np.zeros((self.n_x_, B.shape[1])), np.zeros(self.n_x_))
        self.C_[var], self.D_[var], self.e_[var] = C_v, D_v, e_v
        gain = self._kalman_gain(seq, A, B, c, C_v, D_v, e_v, output_cov)
        self.kalman_gain_ = np.zeros((n, self.n_x_))
        self.kalman_gain_[:, var] = gain
        self._derive()

    def _rollout_fit(self, sequences) -> tuple[np.ndarray, np.ndarray]:
        """C (n_r, n) minimising the open-loop rollout error of the training trajectories from
        rest at their first sample: with A, B, c fixed the latent states are known, and the
        rollout ``z_k = b_k + C phi_k`` is affine in C (``b_{k+1} = (1 - beta) b_k + beta p_k``
        from ``b_0 = z_0``, ``phi_{k+1} = (1 - beta) phi_k + s_k - s_ss(w_k)`` from 0). Also the
        covariance (n_r, n_r) of the residual's error ``r_k - C (s_k - s_ss(w_k))`` along those
        rollouts, the Kalman filter's output noise."""
        beta, var = self.effective_beta, self.varying_
        rows, targets, devs, residuals = [], [], [], []
        for zs, ps, ws in sequences:
            s = self._rest_latent(zs[:, 0])
            b, phi = zs[:, 0], np.zeros_like(s)
            for k in range(zs.shape[1] - 1):
                dev = s - ws[:, k] @ self._ss_B.T - self._ss_c
                b, phi = (1.0 - beta) * b + beta * ps[:, k], (1.0 - beta) * phi + dev
                s = s @ self.A_.T + ws[:, k] @ self.B_.T + self.c_
                rows.append(phi)
                targets.append((zs[:, k + 1] - b)[:, var])
                devs.append(dev)
                residuals.append((zs[:, k + 1] - (1.0 - beta) * zs[:, k] - beta * ps[:, k])[:, var])
        C = lstsq(np.concatenate(rows).T, np.concatenate(targets).T)
        error = np.concatenate(residuals) - np.concatenate(devs) @ C.T
        return C, error.T @ error / len(error)

    def _kalman_gain(self, seq, A, B, c, C, D, e, output_cov=None) -> np.ndarray:
        """Steady-state predictor gain K (n, n_r) from the residual covariances (module docstring);
        ``output_cov`` replaces the output equation's covariance (and the cross-covariance is
        then 0) when C was not fitted on the projection's state sequence."""
        X, W, R = seq.states, seq.inputs, seq.outputs
        k = np.flatnonzero(seq.consecutive)
        w_res = X[:, k + 1] - A @ X[:, k] - B @ W[:, k] - c[:, None]
        N = max(k.size, 1)
        Q = w_res @ w_res.T / N
        if output_cov is None:
            v_res = R[:, k] - C @ X[:, k] - D @ W[:, k] - e[:, None]
            Rn, S = v_res @ v_res.T / N, w_res @ v_res.T / N
        else:
            Rn, S = output_cov, np.zeros((A.shape[0], R.shape[0]))
        floor = float(self.noise_floor)
        q0 = floor * max(float(np.var(X, axis=1).mean()), np.finfo(float).tiny)
        r0 = floor * max(float(np.var(R, axis=1).mean()), np.finfo(float).tiny)
        Q, Rn = Q + q0 * np.eye(Q.shape[0]), Rn + r0 * np.eye(Rn.shape[0])
        try:
            P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, Rn, s=S)
        except (np.linalg.LinAlgError, ValueError):
            P = _riccati_iteration(A, C, Q, Rn, S)
        return np.linalg.solve(C @ P @ C.T + Rn, (A @ P @ C.T + S).T).T

    def _derive_state(self) -> None:
        """The steady-state maps of the latent system and the anchor's inverse (module docstring)."""
        n = self.A_.shape[0]
        I_A = np.eye(n) - self.A_
        self._ss_B, self._ss_c = np.linalg.solve(I_A, self.B_), np.linalg.solve(I_A, self.c_)
        self._anchor_affine = None
        if getattr(getattr(self.anchor_, "lift_", None), "linear_map_", None) is not None:
            zero = np.zeros((1, self.n_u_))
            b = self.anchor_.predict(zero)[0]
            M = self.anchor_.predict(np.eye(self.n_u_)) - b  # P(v) = v M + b
            self._anchor_affine = (M, b, np.linalg.pinv(M[:, self.varying_]))
        else:  # P and its exact Jacobian for Gauss-Newton, evaluated column by column
            v = ca.MX.sym("v", self.n_u_)
            p = self.anchor_.casadi(v)
            self._anchor_jacobian = ca.Function("anchor_jacobian", [v], [p, ca.jacobian(p, v)])

    def _derive(self) -> None:
        """Quantities computed from the fit (after fit and set_arrays)."""
        self._derive_state()
        self.spectral_radius_ = float(np.abs(np.linalg.eigvals(self.A_)).max())

    # ------------------------------------------------------------------ normalised maps
    def _norm_u(self, u):
        us = self.u_scaler_.transform(u)
        return us if self.clip_u is None else np.clip(us, -self.clip_u, self.clip_u)

    def _latent_input(self, vs, ps):
        """w of normalised inputs vs (..., n_u) and their priors ps (..., n_x)."""
        if self.latent_input == "input":
            return vs
        return (ps - self.prior_mean_) @ self.prior_basis_

    def _anchor_inverse(self, zs) -> np.ndarray:
        """v* (m, n_u) minimising ||P(v) - zs|| over the varying dimensions (module docstring)."""
        var = self.varying_
        if self._anchor_affine is not None:
            M, b, pinv = self._anchor_affine
            return (zs - b)[:, var] @ pinv
        m, n_u = zs.shape[0], self.n_u_
        v = np.zeros((m, n_u))
        target = zs[:, var]
        evaluate = self._anchor_jacobian.map(m)
        for _ in range(INVERSE_ITERATIONS):
            P, J = (np.asarray(a, dtype=float) for a in evaluate(v.T))
            J = J.reshape(-1, m, n_u).transpose(1, 0, 2)[:, var]  # (m, n_r, n_u)
            res = (target - P.T[:, var])[..., None]
            Jt = J.transpose(0, 2, 1)
            JtJ = Jt @ J
            damping = 1e-12 * np.trace(JtJ, axis1=1, axis2=2)[:, None, None] * np.eye(n_u) + np.finfo(float).tiny
            dv = np.linalg.solve(JtJ + damping, Jt @ res)[..., 0]
            v = v + dv
            if np.abs(dv).max(initial=0.0) < 1e-13:
                break
        return v

    def _rest_latent(self, zs) -> np.ndarray:
        """s_ss(w(v*)) of normalised states zs (m, n_x): at rest at zs before the first sample."""
        v = self._anchor_inverse(zs)
        if self.clip_u is not None:  # an input of the model: saturated as every input is
            v = np.clip(v, -self.clip_u, self.clip_u)
        w = self._latent_input(v, self.anchor_.prior_values(v) if self.latent_input == "prior" else None)
        return w @ self._ss_B.T + self._ss_c

    def _predict_z(self, zs, s, ps, ws):
        """zhat_{k+1} of normalised zs_k, latent s_k, priors and latent inputs (rows)."""
        beta = self.effective_beta
        return (1.0 - beta) * zs + beta * ps + s @ self.C_.T + ws @ self.D_.T + self.e_

    def _update(self, js, vs, ps=None, ws=None):
        """The normalised joint state [zs; s] one step on under normalised inputs vs (rows)."""
        n_x = self.n_x_
        zs, s = js[:, :n_x], js[:, n_x:]
        if ps is None:
            ps = self.anchor_.prior_values(vs)
        if ws is None:
            ws = self._latent_input(vs, ps)
        return np.concatenate([self._predict_z(zs, s, ps, ws), s @ self.A_.T + ws @ self.B_.T + self.c_], axis=1)

    def _filter(self, js, vs, zs_next):
        """The Kalman correction: the joint state after inputs vs and the measurement zs_next."""
        n_x = self.n_x_
        ps = self.anchor_.prior_values(vs)
        ws = self._latent_input(vs, ps)
        pred = self._update(js, vs, ps, ws)
        s_next = pred[:, n_x:] + (zs_next - pred[:, :n_x]) @ self.kalman_gain_.T
        return np.concatenate([zs_next, s_next], axis=1)

    def _encode_normalised(self, x, past=None):
        """Normalised joint states of measurements x (m, n_x) and their past (module docstring)."""
        zs = self.x_scaler_.transform(x)
        if past is None:
            return np.concatenate([zs, self._rest_latent(zs)], axis=1)
        x_past, u_past = past
        h = x_past.shape[1]
        seq = [self.x_scaler_.transform(x_past[:, j]) for j in range(h)] + [zs]
        js = np.concatenate([seq[0], self._rest_latent(seq[0])], axis=1)
        for j in range(h):
            js = self._filter(js, self._norm_u(u_past[:, j]), seq[j + 1])
        return js

    def _check_past(self, x, past):
        try:
            x_past, u_past = (np.asarray(a, dtype=float) for a in past)
        except (TypeError, ValueError):
            raise ValueError("past must be a pair (x_past, u_past) of arrays") from None
        m = x.shape[0]
        if (x_past.ndim != 3 or u_past.ndim != 3 or x_past.shape[0] != m or u_past.shape[0] != m
                or x_past.shape[2] != self.n_x_ or u_past.shape[2] != self.n_u_ or x_past.shape[1] != u_past.shape[1]
                or x_past.shape[1] < 1):
            raise ValueError(f"past must be x_past ({m}, h, {self.n_x_}) and u_past ({m}, h, {self.n_u_}) with the same "
                             f"h >= 1, got {x_past.shape} and {u_past.shape}")
        if not (np.isfinite(x_past).all() and np.isfinite(u_past).all()):
            raise ValueError("past must be finite")
        return x_past, u_past

    # ------------------------------------------------------------------ physical-unit maps
    def _step(self, x, u):
        """One step from x at rest (the latent state of :meth:`encode` without a past)."""
        js = self._encode_normalised(x)
        return self.x_scaler_.inverse_transform(self._update(js, self._norm_u(u))[:, : self.n_x_])

    def _rollout(self, x0, u, past=None):
        n, T, n_u = u.shape
        vs = self._norm_u(u.reshape(-1, n_u))
        ps = self.anchor_.prior_values(vs)
        ws = self._latent_input(vs, ps)
        aux = np.concatenate([vs, ps, ws], axis=1).reshape(n, T, -1)
        n_x = self.n_x_
        js0 = self._encode_normalised(x0, None if past is None else self._check_past(x0, past))
        js = rollout_map(lambda j, a: self._update(j, a[:, :n_u], a[:, n_u:n_u + n_x], a[:, n_u + n_x:]), js0, aux)
        out = self.x_scaler_.inverse_transform(js[:, :, :n_x])
        out[:, 0] = x0
        return out

    def correct(self, z, u, x) -> np.ndarray:
        """The Kalman filter's step in the exported state: ``z = [y_k; s_k]`` (its ``y`` part the
        measured ``x_k``), the input ``u_k`` applied, the new measurement ``x_{k+1}`` ->
        ``[x_{k+1}; s_{k+1}]`` (module docstring).

        Parameters
        ----------
        z : array (m, n_z)
            Joint states, physical units.
        u : array (m, n_u)
            Inputs applied since, physical units.
        x : array (m, n_x)
            New measurements, physical units.

        Returns
        -------
        array (m, n_z)
        """
        check_is_fitted(self, self._fitted_attr)
        z, u, x = (np.array(a, dtype=float, ndmin=2) for a in (z, u, x))
        n_x = self.n_x_
        js = np.concatenate([self.x_scaler_.transform(z[:, :n_x]), z[:, n_x:]], axis=1)
        out = self._filter(js, self._norm_u(u), self.x_scaler_.transform(x))
        return np.concatenate([x, out[:, n_x:]], axis=1)

    def one_step_predictions(self, trajectories) -> np.ndarray:
        """Predictions of ``x[:, k + 1]`` from each measured ``x[:, k]`` and the latent state the
        Kalman filter estimates from the measurements up to it (from rest at ``x[:, 0]``).

        Parameters
        ----------
        trajectories : Trajectories
            (n, T, n_x) states and inputs, physical units.

        Returns
        -------
        array (n, T - 1, n_x)
        """
        check_is_fitted(self, self._fitted_attr)
        xs, us = trajectories.x, trajectories.u
        n, T = xs.shape[:2]
        zs = self.x_scaler_.transform(xs)
        js = np.concatenate([zs[:, 0], self._rest_latent(zs[:, 0])], axis=1)
        out = np.empty((n, T - 1, self.n_x_))
        with np.errstate(all="ignore"):
            for k in range(T - 1):
                vs = self._norm_u(us[:, k])
                out[:, k] = self._update(js, vs)[:, : self.n_x_]
                js = self._filter(js, vs, zs[:, k + 1])
        return self.x_scaler_.inverse_transform(out)

    # ------------------------------------------------------------------ state-space form (CasadiForm)
    @property
    def n_z_(self) -> int:
        """Size of the exported state ``[y; s]``: ``n_x + order``."""
        check_is_fitted(self, self._fitted_attr)
        return self.n_x_ + self.A_.shape[0]

    def casadi_step(self, z, u):
        """``z_{k+1}`` of the exported state ``[y_k; s_k]`` (physical y), equal to one step of
        :meth:`rollout` to round-off.

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_z x 1)
            Joint state: physical state, then latent state.
        u : casadi.SX or casadi.MX (n_u x 1)
            Input, physical units.

        Returns
        -------
        casadi expression (n_z x 1)
        """
        check_is_fitted(self, self._fitted_attr)
        n_x = self.n_x_
        xm, xsd, um, usd = (ca.DM(a) for a in (self.x_scaler_.mean_, self.x_scaler_.scale_, self.u_scaler_.mean_,
                                               self.u_scaler_.scale_))
        vs = (u - um) / usd
        if self.clip_u is not None:
            vs = ca.fmin(ca.fmax(vs, -float(self.clip_u)), float(self.clip_u))
        zs, s = (z[:n_x] - xm) / xsd, z[n_x:]
        p = self.anchor_.casadi(vs)
        w = vs if self.latent_input == "input" else ca.mtimes(ca.DM(self.prior_basis_).T, p - ca.DM(self.prior_mean_))
        beta = self.effective_beta
        z_next = ((1.0 - beta) * zs + beta * p + ca.mtimes(ca.DM(self.C_), s) + ca.mtimes(ca.DM(self.D_), w)
                  + ca.DM(self.e_))
        s_next = ca.mtimes(ca.DM(self.A_), s) + ca.mtimes(ca.DM(self.B_), w) + ca.DM(self.c_)
        return ca.vertcat(z_next * xsd + xm, s_next)

    def casadi_output(self, z):
        """The output of an exported state: its physical part ``z[:n_x]``.

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_z x 1)
            Joint state.

        Returns
        -------
        casadi expression (n_x x 1)
        """
        return z[: self.n_x_]

    def encode(self, x, past=None) -> np.ndarray:
        """The exported state ``[x; s]`` of measured states: the latent state at rest at ``x``,
        or the Kalman filter's estimate over a measured past (module docstring).

        Parameters
        ----------
        x : array (m, n_x)
            Newest measured states, physical units.
        past : tuple (x_past (m, h, n_x), u_past (m, h, n_u)) or None
            The h >= 1 samples before ``x``, oldest first (``u_past[:, -1]`` applied just before
            ``x``); None: the plant at rest at ``x``.

        Returns
        -------
        array (m, n_z)
        """
        check_is_fitted(self, self._fitted_attr)
        x = np.array(x, dtype=float, ndmin=2)
        js = self._encode_normalised(x, None if past is None else self._check_past(x, past))
        return np.concatenate([x, js[:, self.n_x_:]], axis=1)

    # ------------------------------------------------------------------ certificate
    def embedded_state_matrix(self) -> np.ndarray:
        """The joint map's matrix on the normalised joint state (row vectors: ``js+ = js M +
        c(u)``), the transpose of ``[[(1 - beta) I, C], [0, A]]``.

        Returns
        -------
        array (n_z, n_z)
            The state enters affinely (an input saturation acts on the input only).
        """
        check_is_fitted(self, self._fitted_attr)
        n_x, n = self.n_x_, self.A_.shape[0]
        M = np.zeros((n_x + n, n_x + n))
        M[:n_x, :n_x] = (1.0 - self.effective_beta) * np.eye(n_x)
        M[:n_x, n_x:] = self.C_
        M[n_x:, n_x:] = self.A_
        return M.T

    def offset_box(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """An enclosure of the joint map's offset ``c(v) = [beta P + D w + e; B w + c]`` over the
        normalised input box (for :func:`~anchortools.analysis.lyapunov.lyapunov_certificate`).

        Parameters
        ----------
        lo, hi : arrays (n_u,)
            Input box, normalised.

        Returns
        -------
        lo, hi : arrays (n_z,)
        """
        check_is_fitted(self, self._fitted_attr)
        beta, n_x = self.effective_beta, self.n_x_
        p_lo, p_hi = self.anchor_.output_box(lo, hi)
        if self.latent_input == "prior":  # affine in P
            Q, mu = self.prior_basis_, self.prior_mean_
            W = np.hstack([beta * np.eye(n_x) + Q @ self.D_.T, Q @ self.B_.T])
            b = np.concatenate([self.e_ - mu @ Q @ self.D_.T, self.c_ - mu @ Q @ self.B_.T])
            return affine_box(W, b, p_lo, p_hi)
        z_lo, z_hi = affine_box(self.D_.T, self.e_, lo, hi)
        s_lo, s_hi = affine_box(self.B_.T, self.c_, lo, hi)
        return np.concatenate([beta * p_lo + z_lo, s_lo]), np.concatenate([beta * p_hi + z_hi, s_hi])

    def certificate(self):
        """Prop. 1 covers memoryless predictors only; refused (ValueError) with the pointer to the
        Lyapunov certificate of the joint state."""
        raise ValueError(f"{type(self).__name__}: Prop. 1 covers memoryless predictors; use "
                         "anchortools.analysis.lyapunov.lyapunov_certificate (the joint state's contraction)")

    # ------------------------------------------------------------------ saved arrays (SavesArrays)
    def get_arrays(self) -> dict:
        """The fit as named arrays: scalers, the varying mask, the input box, the latent model
        ``latent/*`` (with the Kalman gain and, for ``latent_input="prior"``, the prior's
        principal coordinates), the identification figures ``fit/*`` and the anchor's arrays."""
        check_is_fitted(self, self._fitted_attr)
        arrays = {
            "x_scaler/mean": self.x_scaler_.mean_, "x_scaler/std": self.x_scaler_.std_,
            "u_scaler/mean": self.u_scaler_.mean_, "u_scaler/std": self.u_scaler_.std_,
            "state/varying": self.varying_.astype(np.int64),
            "boxes/input_lo": self.input_box_[0], "boxes/input_hi": self.input_box_[1],
            "latent/A": self.A_, "latent/B": self.B_, "latent/c": self.c_, "latent/C": self.C_, "latent/D": self.D_,
            "latent/e": self.e_, "latent/gain": self.kalman_gain_,
            "fit/singular_values": self.singular_values_, "fit/block_rows": np.array(self.block_rows_),
            "fit/spectral_radius": np.array(self.spectral_radius_fit_), "fit/shrink_factor": np.array(self.shrink_factor_),
        }
        if self.latent_input == "prior":
            arrays.update({"latent/prior_mean": self.prior_mean_, "latent/prior_basis": self.prior_basis_})
        arrays.update({f"anchor/{k}": np.asarray(v) for k, v in self.anchor_.get_arrays().items()})
        return arrays

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """Shapes of :meth:`get_arrays`, from the JSON parameters alone.

        Parameters
        ----------
        params : dict
            JSON parameters (``anchor`` as ``{"type", "params"}``).
        n_x, n_u : int
            State and input sizes.

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``; ValueError for parameters that do not describe a model.
        """
        order, kind = params.get("order", 4), params.get("latent_input", "input")
        if not (isinstance(order, int) and not isinstance(order, bool) and order >= 1):
            raise ValueError(f"{cls.__name__}: order must be an integer >= 1, got {order!r}")
        if kind not in ("input", "prior"):
            raise ValueError(f"{cls.__name__}: latent_input must be 'input' or 'prior', got {kind!r}")
        anchor = params.get("anchor")
        if not isinstance(anchor, dict) or anchor.get("type") not in EQUILIBRIUM_ANCHORS:
            raise ValueError(f"{cls.__name__}: needs an equilibrium anchor, got {anchor!r}")
        n = order
        n_w = n_u if kind == "input" else params.get("prior_rank")  # None: free, shared by latent/*
        out = {"x_scaler/mean": (n_x, "f"), "x_scaler/std": (n_x, "f"), "u_scaler/mean": (n_u, "f"),
               "u_scaler/std": (n_u, "f"), "state/varying": (n_x, "i"), "boxes/input_lo": (n_u, "f"),
               "boxes/input_hi": (n_u, "f"), "latent/A": (n, n, "f"), "latent/B": (n, n_w, "f"), "latent/c": (n, "f"),
               "latent/C": (n_x, n, "f"), "latent/D": (n_x, n_w, "f"), "latent/e": (n_x, "f"),
               "latent/gain": (n, n_x, "f"), "fit/singular_values": (None, "f"), "fit/block_rows": ("i",),
               "fit/spectral_radius": ("f",), "fit/shrink_factor": ("f",)}
        if kind == "prior":
            out.update({"latent/prior_mean": (n_x, "f"), "latent/prior_basis": (n_x, n_w, "f")})
        shapes = EQUILIBRIUM_ANCHORS[anchor["type"]].array_shapes(anchor["params"], n_x, n_u)
        out.update({f"anchor/{k}": v for k, v in shapes.items()})
        return out

    def set_arrays(self, arrays: dict, n_x: int, n_u: int):
        """Restore a fit from :meth:`get_arrays` output on this (unfitted) predictor, whose
        ``anchor`` becomes the fitted anchor. Returns self.

        Parameters
        ----------
        arrays : dict
            Output of :meth:`get_arrays`.
        n_x, n_u : int
            State and input sizes.

        Raises
        ------
        ValueError
            Naming the array that does not fit.
        """
        self.x_scaler_, self.u_scaler_ = saved_scalers(arrays, self.eps)
        self.state_std_ = self.x_scaler_.std_
        varying = np.asarray(arrays["state/varying"])
        if not np.isin(varying, (0, 1)).all() or not varying.any():
            raise ValueError("array 'state/varying': a 0/1 mask with at least one varying dimension expected")
        self.varying_ = varying.astype(bool)
        lo, hi = arrays["boxes/input_lo"], arrays["boxes/input_hi"]
        if (hi < lo).any():
            raise ValueError("arrays 'boxes/input_lo', 'boxes/input_hi': the input box must be intervals lo <= hi")
        self.input_box_ = (lo, hi)
        own = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith("anchor/")}
        self.anchor.set_coordinates(self.x_scaler_, self.u_scaler_)
        try:
            self.anchor.set_arrays_for(own, n_x, n_u)
        except ValueError as exc:
            raise ValueError(f"arrays 'anchor/*': {exc}") from None
        self.anchor_ = self.anchor
        self.A_, self.B_, self.c_, self.C_, self.D_, self.e_, self.kalman_gain_ = (
            np.asarray(arrays[f"latent/{k}"], dtype=float) for k in ("A", "B", "c", "C", "D", "e", "gain"))
        self.prior_mean_ = self.prior_basis_ = None
        if self.latent_input == "prior":
            self.prior_mean_, self.prior_basis_ = arrays["latent/prior_mean"], arrays["latent/prior_basis"]
        if (self.C_[~self.varying_] != 0).any() or (self.kalman_gain_[:, ~self.varying_] != 0).any():
            raise ValueError("arrays 'latent/C', 'latent/gain': nonzero entries on constant state dimensions")
        if np.abs(np.linalg.eigvals(self.A_)).max() >= 1.0:
            raise ValueError("array 'latent/A': spectral radius >= 1 (a fitted model is inside its stability margin)")
        self.singular_values_ = np.asarray(arrays["fit/singular_values"], dtype=float)
        self.order_, self.block_rows_ = self.A_.shape[0], int(arrays["fit/block_rows"])
        self.spectral_radius_fit_ = float(arrays["fit/spectral_radius"])
        self.shrink_factor_ = float(arrays["fit/shrink_factor"])
        if not 0 < self.shrink_factor_ <= 1:
            raise ValueError(f"array 'fit/shrink_factor': must be in (0, 1], got {self.shrink_factor_!r}")
        self._derive()
        return self


class LatentStateFilter:
    """The closed-loop state estimator of a fitted :class:`LatentAnchoredPredictor`: the
    steady-state Kalman filter of its latent state, updated from each new measurement.

    Parameters
    ----------
    model : LatentAnchoredPredictor
        Fitted.

    Attributes
    ----------
    state : array (m, n_z) or None
        The current exported state ``[x_k; s_k]`` (None before :meth:`reset`).
    """

    def __init__(self, model):
        if not isinstance(model, LatentAnchoredPredictor):
            raise ValueError(f"LatentStateFilter needs a fitted LatentAnchoredPredictor, got {type(model).__name__}")
        check_is_fitted(model, model._fitted_attr)
        self.model = model
        self.state = None

    def reset(self, x, past=None, latent=None) -> np.ndarray:
        """Start from measurements ``x``: at rest (or after ``past``), or with a given latent state.

        Parameters
        ----------
        x : array (m, n_x) or (n_x,)
            Measured states, physical units.
        past : tuple, optional
            Measured past, as in :meth:`LatentAnchoredPredictor.encode`.
        latent : array (m, order) or (order,), optional
            The latent state to start from instead (e.g. a deliberately wrong guess).

        Returns
        -------
        array (m, n_z)
        """
        x = np.array(x, dtype=float, ndmin=2)
        z = self.model.encode(x, past)
        if latent is not None:
            z[:, self.model.n_x_:] = np.array(latent, dtype=float, ndmin=2)
        self.state = z
        return z.copy()

    def update(self, u, x) -> np.ndarray:
        """One filter step: the input ``u`` applied since the last measurement, the new ``x``.

        Parameters
        ----------
        u : array (m, n_u) or (n_u,)
            Applied inputs, physical units.
        x : array (m, n_x) or (n_x,)
            New measurements, physical units.

        Returns
        -------
        array (m, n_z)
            The new state estimate ``[x; s]``.
        """
        if self.state is None:
            raise ValueError("LatentStateFilter.update before reset: call reset(x) with the first measurement")
        self.state = self.model.correct(self.state, u, x)
        return self.state.copy()

    @property
    def latent(self) -> np.ndarray:
        """The latent part ``s`` of :attr:`state` (m, order)."""
        if self.state is None:
            raise ValueError("LatentStateFilter: no state before reset")
        return self.state[:, self.model.n_x_:].copy()
