"""A sharper stability certificate for affine anchored predictors: contraction in a Lyapunov norm.

Prop. 1 (:meth:`AnchoredPredictor.certificate`) bounds the one-step map's Lipschitz constant by
``(1 - beta)(1 + L_R)`` in the Euclidean norm of the normalised state. For a lightly damped
plant that bound fails even for a model whose linear part is stable: the map's Jacobian has a
spectral radius below 1 but a Euclidean norm above it. Without saturations (``clip_x=None``
and ``residual.clip=None``), an anchored predictor with linear lifts is affine in the
normalised state, ``x+ = A x + c(u)`` (row vectors: ``x+ = x M + c(u)``, ``A = M^T``), and
whenever ``rho(A) < 1`` it is a contraction in the norm ``||x||_P = sqrt(x^T P x)`` of the
solution P of the Lyapunov equation ``(A/r)^T P (A/r) - P = -I`` for any ``rho(A) < r < 1``:

* contraction: ``||A||_P = ||L^T A L^-T||_2 <= r sqrt(1 - 1/lambda_max(P)) < r`` (``P = L L^T``);
* boundedness: ``||x_k||_P <= q^k ||x_0||_P + M_c (1 - q^k) / (1 - q)`` with ``q = ||A||_P`` and
  ``M_c >= max ||c(u)||_P`` over the input box.

``c`` is affine in ``u`` for an equilibrium anchor with a linear lift (or none), and ``M_c`` is
then its exact vertex maximum. A neural anchor keeps the map affine in the *state* (the
anchor reads ``u`` only) but makes ``c(u) = beta P(u) (I + J) + g(u)`` nonlinear in ``u``; ``M_c``
is then an upper bound: the interval enclosure of ``P`` over the box
(:meth:`~anchortools.models.anchors.NeuralPrior.output_box`) mapped through ``I + J``, plus the exact
per-output range of the affine ``g``, measured in the P-norm by ``|| |L^T| m ||_2`` with ``m``
the enclosure's largest magnitudes (``||c||_P = ||L^T c||_2`` for ``P = L L^T``).

:func:`lyapunov_certificate` computes these figures (``r = (1 + rho) / 2`` unless given);
state saturation is refused because a box clip is not non-expansive in a non-diagonal norm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from sklearn.utils.validation import check_is_fitted

from anchortools.core.threads import single_threaded
from anchortools.core.intervals import affine_box, box_vertices

__all__ = ["LyapunovCertificate", "lyapunov_certificate"]


@dataclass(frozen=True)
class LyapunovCertificate:
    """Contraction of an affine predictor in a Lyapunov norm (see the module docstring).

    Parameters
    ----------
    spectral_radius : float
        rho(A) of the map's state matrix (normalised coordinates).
    euclidean_norm : float
        ``||A||_2``, the exact Euclidean contraction factor (Prop. 1 bounds it from above).
    contraction_factor : float
        ``||A||_P`` (inf when ``rho(A) >= 1``).
    holds : bool
        Whether ``||A||_P < 1``: the rollout map is a contraction in the P-norm.
    rate : float
        The r the Lyapunov equation was solved for (NaN when ``rho(A) >= 1``).
    M_c : float
        ``max ||c(u)||_P`` over the input box (an upper bound when ``M_c_exact`` is False).
    bound : float
        Asymptotic bound ``M_c / (1 - ||A||_P)`` on ``||x_k||_P`` (inf when it does not hold).
    P : array (n_x, n_x)
        The Lyapunov weight (None when ``rho(A) >= 1``).
    M_c_exact : bool
        Whether ``M_c`` is the exact maximum (affine ``c``) or an enclosure bound (neural anchor).
    """

    spectral_radius: float
    euclidean_norm: float
    contraction_factor: float
    holds: bool
    rate: float
    M_c: float
    bound: float
    P: np.ndarray | None
    M_c_exact: bool = True

    def norm(self, xs) -> np.ndarray:
        """``||x||_P`` of normalised states ``xs`` (..., n_x).

        Parameters
        ----------
        xs : array (..., n_x)
            States in the predictor's normalised coordinates.

        Returns
        -------
        array (...)
        """
        xs = np.asarray(xs, dtype=float)
        return np.sqrt(np.einsum("...i,ij,...j->...", xs, self.P, xs))

    def bound_at(self, k, x0_norm) -> np.ndarray:
        """Bound on ``||x_k||_P`` for steps ``k`` from ``||x_0||_P = x0_norm``.

        Parameters
        ----------
        k : int or array of int
            Step indices (>= 0).
        x0_norm : float or array
            P-norm of the initial state; broadcasts with ``k``.

        Returns
        -------
        array
        """
        q = self.contraction_factor
        decay = q ** np.asarray(k, dtype=float)
        return decay * np.asarray(x0_norm, dtype=float) + self.M_c * (1.0 - decay) / (1.0 - q)

    def to_dict(self) -> dict:
        """JSON-ready summary (without P)."""
        return {
            "spectral_radius": self.spectral_radius,
            "euclidean_norm": self.euclidean_norm,
            "lyapunov_contraction_factor": self.contraction_factor,
            "lyapunov_holds": self.holds,
            "rate": self.rate,
            "M_c": self.M_c,
            "M_c_exact": self.M_c_exact,
            "bound_P": self.bound,
        }


def _state_matrix(predictor) -> np.ndarray:
    """M: the saturation-free normalised map on the (embedded) state is ``zs+ = zs M + c(u)``
    (:meth:`~anchortools.models.predictors.AnchoredPredictor.embedded_state_matrix`)."""
    try:
        return predictor.embedded_state_matrix()
    except ValueError as exc:
        raise ValueError(f"lyapunov_certificate: {exc}") from None


def _affine_offset(predictor) -> bool:
    """Whether ``c(u)`` is affine: no anchor, or an anchor with a linear lift."""
    anchor = predictor.anchor_
    return anchor is None or getattr(getattr(anchor, "lift_", None), "linear_map_", None) is not None


def _offset_box(predictor, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """An enclosure of ``c(u)`` over the input box (module docstring): on the newest state
    ``beta P(u) N + g(u)`` with ``N = I + J``, on the embedded input slot ``u`` itself, zero on
    the rest of the past; a model with its own ``offset_box(lo, hi)`` (the latent anchored
    predictor's joint state) gives it."""
    own = getattr(predictor, "offset_box", None)
    if callable(own):
        return own(lo, hi)
    beta, n_x, n_u = predictor.effective_beta, predictor.n_x_, predictor.n_u_
    n_z = predictor.n_z_
    p_lo, p_hi = predictor.anchor_.output_box(lo, hi)
    N = np.eye(n_x)
    vertices = box_vertices(lo, hi)
    g_lo = g_hi = np.zeros(n_x)
    if predictor.residual_ is not None:
        mask = np.zeros(n_x + (n_z - n_x) + n_u, bool)
        mask[:n_x] = True
        N = N + predictor.residual_.state_jacobian(mask)
        zeros = np.zeros((len(vertices), n_z))
        g = predictor.residual_.predict(predictor._regressor(zeros[:, :n_x], vertices, zeros))  # affine in u
        g_lo, g_hi = g.min(axis=0), g.max(axis=0)
    a_lo, a_hi = affine_box(N, np.zeros(n_x), beta * p_lo, beta * p_hi)
    c_lo, c_hi = np.zeros(n_z), np.zeros(n_z)
    c_lo[:n_x], c_hi[:n_x] = a_lo + g_lo, a_hi + g_hi
    if predictor.history > 0:
        slot = n_x * (predictor.history + 1)
        c_lo[slot: slot + n_u], c_hi[slot: slot + n_u] = lo, hi
    return c_lo, c_hi


@single_threaded
def lyapunov_certificate(predictor, rate: float | None = None) -> LyapunovCertificate:
    """Contraction of a fitted, saturation-free affine predictor in a Lyapunov norm.

    Parameters
    ----------
    predictor : AnchoredPredictor or LatentAnchoredPredictor
        Fitted, with an equilibrium anchor (linear lift, or neural) or none, ``clip_x=None`` and
        a residual (if any) with a linear lift and ``clip=None``; ``clip_u`` is allowed. With
        ``history`` > 0 the certificate is on the embedded (companion-form) state, for a
        latent anchored predictor on the joint state ``[z; s]``.
    rate : float in (rho(A), 1), optional
        The r of the Lyapunov equation; default ``(1 + rho(A)) / 2``.

    Returns
    -------
    LyapunovCertificate
    """
    check_is_fitted(predictor, "x_scaler_")
    A = _state_matrix(predictor).T
    rho = float(np.abs(np.linalg.eigvals(A)).max())
    norm2 = float(np.linalg.norm(A, 2))
    if rho >= 1.0:
        return LyapunovCertificate(rho, norm2, float("inf"), False, float("nan"), float("inf"), float("inf"), None)
    r = (1.0 + rho) / 2.0 if rate is None else float(rate)
    if not rho < r < 1.0:
        raise ValueError(f"lyapunov_certificate: rate must lie in (rho(A), 1) = ({rho:.6g}, 1), got {rate}")
    P = scipy.linalg.solve_discrete_lyapunov((A / r).T, np.eye(A.shape[0]))  # (A/r)^T P (A/r) - P + I = 0
    P = (P + P.T) / 2.0
    L = np.linalg.cholesky(P)
    q = float(np.linalg.norm(L.T @ A @ np.linalg.inv(L.T), 2))
    lo, hi = predictor.input_box_
    exact = _affine_offset(predictor)
    if exact:
        vertices = box_vertices(lo, hi)
        cs = predictor._update(np.zeros((len(vertices), A.shape[0])), vertices)
        M_c = float(np.sqrt(np.einsum("ni,ij,nj->n", cs, P, cs)).max())
    else:
        c_lo, c_hi = _offset_box(predictor, lo, hi)
        M_c = float(np.linalg.norm(np.abs(L.T) @ np.maximum(np.abs(c_lo), np.abs(c_hi))))
    holds = q < 1.0
    return LyapunovCertificate(rho, norm2, q, bool(holds), r, M_c, M_c / (1.0 - q) if holds else float("inf"), P,
                               exact)
