"""The stability certificate of Prop. 1 (paper Sec. II-C) for a fitted anchored predictor.

For the normalised rollout ``x_bar = (1 - beta) x + beta P(u)``, ``x+ = x_bar + R([x_bar; u])``:

* boundedness (9): ``||x_k|| <= (1-beta)^k ||x_0|| + (beta M_P + M_R) / beta (1 - (1-beta)^k)``
  with ``M_P >= sup ||P(u)||`` and ``M_R >= sup ||R||`` over the input box U and state set S;
* contraction (11): ``(1 - beta)(1 + L_R) < 1`` with L_R the Lipschitz constant of R in its
  state argument.

All norms are Euclidean in the predictor's normalised coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Certificate", "check_rollout_bound"]


@dataclass(frozen=True)
class Certificate:
    """Prop. 1 figures of one fitted predictor.

    Parameters
    ----------
    beta : float
        Anchoring strength (0 for a predictor without anchor, where Prop. 1 does not apply).
    lipschitz : float
        L_R (0 without residual).
    lipschitz_exact : bool
        True when L_R is the exact constant (linear lift), False when it is an upper bound
        valid over ``state_box`` x ``input_box``.
    contraction_factor : float
        (1 - beta)(1 + L_R).
    condition_holds : bool
        Whether (11) holds, i.e. the one-step map is a contraction.
    M_P, M_R : float
        Bounds of ||P|| over the input box and ||R|| over state box x input box.
    M_P_exact : bool
        True when M_P is the exact supremum.
    bound : float
        Asymptotic state bound M_P + M_R / beta of (9) (inf when beta = 0).
    input_box, state_box : tuple of arrays
        (lo, hi) of U (normalised inputs) and S (normalised anchored states).
    state_set : str
        How S was obtained: ``"clip"`` (the state clipping bound, so it provably contains every
        anchored rollout state) or ``"training"`` (the range of anchored training states; the
        bounds then hold while a rollout stays inside it).
    """

    beta: float
    lipschitz: float
    lipschitz_exact: bool
    contraction_factor: float
    condition_holds: bool
    M_P: float
    M_P_exact: bool
    M_R: float
    bound: float
    input_box: tuple
    state_box: tuple
    state_set: str

    def bound_at(self, k, x0_norm) -> np.ndarray:
        """Bound (9) on ||x_k|| for steps ``k`` (int or array) from ``||x_0|| = x0_norm``.

        Parameters
        ----------
        k : int or array of int
            Step indices (>= 0).
        x0_norm : float or array
            Euclidean norm of the initial state, normalised coordinates; broadcasts with ``k``.

        Returns
        -------
        array
            Bound on ``||x_k||``, shape of ``k`` broadcast with ``x0_norm``.
        """
        k = np.asarray(k, dtype=float)
        x0_norm = np.asarray(x0_norm, dtype=float)
        if self.beta == 0:
            return x0_norm + k * self.M_R
        decay = (1.0 - self.beta) ** k
        return decay * x0_norm + (self.beta * self.M_P + self.M_R) / self.beta * (1.0 - decay)

    def to_dict(self) -> dict:
        """JSON-ready summary (boxes reduced to their extreme values)."""
        return {
            "beta": self.beta,
            "L_R": self.lipschitz,
            "L_R_exact": self.lipschitz_exact,
            "contraction_factor": self.contraction_factor,
            "condition_11_holds": self.condition_holds,
            "M_P": self.M_P,
            "M_P_exact": self.M_P_exact,
            "M_R": self.M_R,
            "bound_9": self.bound,
            "input_box": [float(np.min(self.input_box[0])), float(np.max(self.input_box[1]))],
            "state_set": self.state_set,
        }


def check_rollout_bound(certificate: Certificate, xs_pred, rtol: float = 1e-9) -> dict:
    """Check bound (9) on normalised rollouts ``xs_pred`` (n, T + 1, n_x).

    Returns the largest ratio ``||x_k|| / bound_k`` over finite samples and whether it is at
    most ``1 + rtol``.

    Parameters
    ----------
    certificate : Certificate
        The certificate of the predictor that produced the rollouts.
    xs_pred : array (n, T + 1, n_x)
        Predicted rollouts in the predictor's normalised coordinates, ``xs_pred[:, 0]`` the
        initial states.
    rtol : float, default=1e-9
        Relative tolerance on the bound.

    Returns
    -------
    dict
        ``{"max_ratio": float, "holds": bool}``; ``max_ratio`` is NaN without finite samples.
    """
    xs_pred = np.asarray(xs_pred, dtype=float)
    norms = np.linalg.norm(xs_pred, axis=2)
    k = np.arange(xs_pred.shape[1])
    bounds = certificate.bound_at(k[None, :], norms[:, :1])
    finite = np.isfinite(norms)
    ratio = float(np.max(norms[finite] / np.maximum(bounds[finite], 1e-300))) if finite.any() else float("nan")
    return {"max_ratio": ratio, "holds": bool(ratio <= 1 + rtol)}
