"""DMDc / identity EDMDc: ``x_{k+1} = A x_k + B u_k`` by plain least squares.

``[A B] = X1 [X0; U]^+`` (optionally ridge-regularised, or with the regressor truncated to its
leading ``rank`` singular directions as in Proctor et al.'s DMDc). With ``rank=None`` and
``ridge=0`` this is identity-lift EDMDc.

With ``history=h`` > 0 the regressor is the delay-embedded state
``z_k = [x_k; ...; x_{k-h}; u_{k-1}; ...; u_{k-h}]`` (an ARX model of order h + 1,
:mod:`anchortools.models.baselines._embedding`): ``x_{k+1} = A z_k + B u_k`` with ``A`` (n_x, n_z),
whose companion form ``[z_{k+1}; u_k] = [[M, N], [0, I]] [z_k; u_k]`` (the delay rows the exact
shift) is the saved operator; ``spectral_radius_`` is that of the companion matrix ``M``. A
linear plant observed through part of its state is recovered exactly once h + 1 reaches its
observability index.

The CasADi form comes from :class:`~anchortools.models.baselines.lifted.LiftedLinearPredictor`
(internal state ``x``, or ``z`` with a history). Saved arrays: ``operator/koopman``
(``[[M, N], [0, I]]``, ``[[A, B], [0, I]]`` when memoryless), ``fit/n_pairs`` and ``state/std``.
"""

from __future__ import annotations

import numpy as np

from anchortools.core._validation import Interval, Optional
from anchortools.models.features import IdentityLift
from anchortools.models.baselines._embedding import (HISTORY_CONSTRAINT, companion_operator, embedded_size,
                                                     embedded_size_of, set_delay_rows)
from anchortools.models.baselines.koopman import edmd_operator
from anchortools.models.baselines.lifted import LiftedLinearPredictor, spectral_radius

__all__ = ["DMDc"]


class DMDc(LiftedLinearPredictor):
    """Linear state-space model fitted by least squares on snapshot pairs.

    Parameters
    ----------
    rank : int, optional
        Truncation rank of the SVD of the stacked regressor ``[X0; U]`` (``<= n_z + n_u``). None:
        no truncation (identity EDMDc).
    ridge : float, default 0.0
        Ridge penalty (on max-abs-scaled regressors); 0 is plain least squares. Only with rank=None.
    history : int, default 0
        Past samples h in the regressor (delay embedding; 0: memoryless, ``z = x``).

    Attributes
    ----------
    A_ : array (n_x, n_z)
        ``n_z = n_x (h + 1) + n_u h`` (``n_x`` when memoryless).
    B_ : array (n_x, n_u)
    koopman_ : array (n_z + n_u, n_z + n_u)
        ``[[M, N], [0, I]]``: the companion form (``[[A, B], [0, I]]`` when memoryless).
    spectral_radius_ : float
        max |eig(M)| of the companion matrix (max |eig(A)| when memoryless).
    n_pairs_ : int
        Snapshot pairs used.
    n_x_, n_u_, dt_, layout_, state_std_
        See :class:`anchortools.core.estimator.Predictor`.
    """

    _parameter_constraints = {
        "rank": Optional(Interval(1, None, "left", integer=True)),
        "ridge": Interval(0, None, "left"),
        "history": HISTORY_CONSTRAINT,
    }

    def __init__(self, rank=None, ridge=0.0, history=0):
        self.rank = rank
        self.ridge = ridge
        self.history = history

    def _fit(self, sets, equilibria):
        owner = type(self).__name__
        z0, u0, x1, _ = self._embedded_pairs(sets)
        n_x, n_u, h = self.n_x_, self.n_u_, self._history
        n_z = z0.shape[1]
        omega = np.hstack([z0, u0])
        if self.rank is None:
            AB = edmd_operator(omega, x1, float(self.ridge))
        else:
            if self.rank > n_z + n_u:
                raise ValueError(f"{owner}: rank must be an integer in [1, {n_z + n_u}] or None, got {self.rank!r}")
            if self.ridge != 0:
                raise ValueError(f"{owner}: use either rank truncation or ridge, not both")
            U, s, Vt = np.linalg.svd(omega, full_matrices=False)
            r = int(self.rank)
            AB = (Vt[:r].T @ ((U[:, :r].T @ x1) / s[:r, None])).T
        self.A_, self.B_ = AB[:, :n_z], AB[:, n_z:]
        K = companion_operator(AB, n_x, n_u, h)
        self.lift_ = IdentityLift().fit_width(n_z)
        self.n_pairs_ = z0.shape[0]
        self.spectral_radius_ = spectral_radius(self.A_ if h == 0 else K[:n_z, :n_z])
        self.koopman_ = K

    # ------------------------------------------------------------------ saved arrays (SavesArrays)
    def get_arrays(self) -> dict:
        """The fit as named arrays: ``operator/koopman`` (n_z + n_u, n_z + n_u), ``fit/n_pairs``
        and the training deviations ``state/std``."""
        return self._operator_arrays()

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """Shapes of :meth:`get_arrays`.

        Parameters
        ----------
        params : dict
            JSON parameters (``history``; the sizes follow from it, n_x and n_u).
        n_x, n_u : int
            State and input sizes.

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``.
        """
        return cls._operator_shapes(embedded_size_of(params, n_x, n_u) + n_u, n_x)

    def set_arrays(self, arrays: dict, n_x: int, n_u: int):
        """Restore a fit from :meth:`get_arrays` output. Returns self.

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
        h = self._history
        n_z = embedded_size(n_x, n_u, h)
        K = np.asarray(arrays["operator/koopman"], dtype=float)
        if K.shape == (n_z + n_u,) * 2:
            if not np.array_equal(K[n_z:], np.hstack([np.zeros((n_u, n_z)), np.eye(n_u)])):
                raise ValueError("array 'operator/koopman': its input rows must be [0, I]")
            if h and not np.array_equal(K[n_x:n_z], set_delay_rows(K.copy(), n_x, n_u, h, n_z)[n_x:n_z]):
                raise ValueError(f"array 'operator/koopman': its delay rows {n_x}..{n_z} must shift the past "
                                 f"(history={h})")
        self.A_, self.B_ = K[:n_x, :n_z], K[:n_x, n_z:]
        self._set_operator_arrays(arrays, IdentityLift().fit_width(n_z), n_x, n_u)
        self.spectral_radius_ = spectral_radius(self.A_ if h == 0 else K[:n_z, :n_z])  # the fit's figure
        return self
