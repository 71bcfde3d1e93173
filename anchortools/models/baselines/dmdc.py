"""DMDc / identity EDMDc: ``x_{k+1} = A x_k + B u_k`` by plain least squares.

``[A B] = X1 [X0; U]^+`` (optionally ridge-regularised, or with the regressor truncated to its
leading ``rank`` singular directions as in Proctor et al.'s DMDc). With ``rank=None`` and
``ridge=0`` this is identity-lift EDMDc.

Memoryless (its internal state is the state; the CasADi form comes from
:class:`~anchortools.models.baselines.lifted.LiftedLinearPredictor`). Saved arrays:
``operator/koopman`` (``[[A, B], [0, I]]``), ``fit/n_pairs`` and ``state/std``.
"""

from __future__ import annotations

import numpy as np

from anchortools.core._validation import Interval, Optional
from anchortools.models.features import IdentityLift
from anchortools.models.baselines.koopman import edmd_operator
from anchortools.models.baselines.lifted import LiftedLinearPredictor, spectral_radius
from anchortools.models.baselines.snapshots import snapshot_pairs

__all__ = ["DMDc"]


class DMDc(LiftedLinearPredictor):
    """Linear state-space model fitted by least squares on snapshot pairs.

    Parameters
    ----------
    rank : int, optional
        Truncation rank of the SVD of the stacked regressor ``[X0; U]`` (``<= n_x + n_u``). None:
        no truncation (identity EDMDc).
    ridge : float, default 0.0
        Ridge penalty (on max-abs-scaled regressors); 0 is plain least squares. Only with rank=None.

    Attributes
    ----------
    A_ : array (n_x, n_x)
    B_ : array (n_x, n_u)
    koopman_ : array (n_x + n_u, n_x + n_u)
        ``[[A, B], [0, I]]``.
    spectral_radius_ : float
        max |eig(A)|.
    n_pairs_ : int
        Snapshot pairs used.
    n_x_, n_u_, dt_, layout_, state_std_
        See :class:`anchortools.core.estimator.Predictor`.
    """

    _parameter_constraints = {
        "rank": Optional(Interval(1, None, "left", integer=True)),
        "ridge": Interval(0, None, "left"),
    }

    def __init__(self, rank=None, ridge=0.0):
        self.rank = rank
        self.ridge = ridge

    def _fit(self, sets, equilibria):
        owner = type(self).__name__
        x0, u0, x1, _ = snapshot_pairs(sets)
        n_x, n_u = self.n_x_, self.n_u_
        omega = np.hstack([x0, u0])
        if self.rank is None:
            AB = edmd_operator(omega, x1, float(self.ridge))
        else:
            if self.rank > n_x + n_u:
                raise ValueError(f"{owner}: rank must be an integer in [1, {n_x + n_u}] or None, got {self.rank!r}")
            if self.ridge != 0:
                raise ValueError(f"{owner}: use either rank truncation or ridge, not both")
            U, s, Vt = np.linalg.svd(omega, full_matrices=False)
            r = int(self.rank)
            AB = (Vt[:r].T @ ((U[:, :r].T @ x1) / s[:r, None])).T
        self.A_, self.B_ = AB[:, :n_x], AB[:, n_x:]
        K = np.zeros((n_x + n_u, n_x + n_u))
        K[:n_x] = AB
        K[n_x:, n_x:] = np.eye(n_u)
        self.lift_ = IdentityLift().fit_width(n_x)
        self.n_pairs_ = x0.shape[0]
        self.spectral_radius_ = spectral_radius(self.A_)
        self.koopman_ = K

    # ------------------------------------------------------------------ saved arrays (SavesArrays)
    def get_arrays(self) -> dict:
        """The fit as named arrays: ``operator/koopman`` (n_x + n_u, n_x + n_u), ``fit/n_pairs``
        and the training deviations ``state/std``."""
        return self._operator_arrays()

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """Shapes of :meth:`get_arrays`.

        Parameters
        ----------
        params : dict
            JSON parameters (unused: the sizes follow from n_x and n_u).
        n_x, n_u : int
            State and input sizes.

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``.
        """
        return cls._operator_shapes(n_x + n_u, n_x)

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
        K = np.asarray(arrays["operator/koopman"], dtype=float)
        if K.shape == (n_x + n_u,) * 2 and not np.array_equal(K[n_x:], np.hstack([np.zeros((n_u, n_x)), np.eye(n_u)])):
            raise ValueError("array 'operator/koopman': its input rows must be [0, I]")
        self.A_, self.B_ = K[:n_x, :n_x], K[:n_x, n_x:]
        self._set_operator_arrays(arrays, IdentityLift().fit_width(n_x), n_x, n_u)
        return self
