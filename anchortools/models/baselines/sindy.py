"""Linear SINDYc (Brunton, Proctor & Kutz, IFAC 2016), discrete time, via pysindy.

The model is ``z_{k+1} = Xi [1; z_k; v_k]`` on z-scored coordinates (varying state dimensions
``z``, input ``v``; see :mod:`anchortools.models.baselines._normalised`): a degree-1 polynomial library
with a constant term, which an affine map needs because z-scoring moves the means, and sparsity
by sequentially thresholded least squares (STLSQ): coefficients below ``threshold`` (in
normalised units) are zeroed and the rest refitted with the ridge penalty, until the support
settles (sequentially thresholded ridge regression, pysindy's ``STLSQ`` with ``unbias=False``).

pysindy's default final step, an unregularised refit on the support (``unbias=True``), makes
the kept coefficients plain least squares, hence exact on noise-free linear data, but on the arm
it diverged for every threshold > 0: the 130 regressors are nearly collinear (condition number
~5e9 on the quick data), and the refit on a thresholded support produced spectral radii of
140-430. On a validation split of the paper-preset training data (24/6 trajectories) the ridge
solution was stable for every threshold tried (state RMSE 0.81 for thresholds 0, 1e-4, 1e-3;
0.89 for 1e-2), the unbiased one only at threshold 0 (0.80). Hence ``unbias=False`` by default.

With ``history=h`` > 0 the model is the sparse ARX map ``z_{k+1} = A zeta_k + B v_k + c`` of the
normalised embedded state ``zeta_k = [z_k; ...; z_{k-h}; v_{k-1}; ...; v_{k-h}]``
(:mod:`anchortools.models.baselines._normalised`): pysindy regresses ``z_{k+1}`` on ``z_k`` with
the past passed beside ``v_k`` as further (exogenous) inputs, so the library is still
``[1, z, v, past]`` of degree 1 and the cost grows with the regressors only. ``spectral_radius_``
is that of the companion matrix of the embedding. Its CasADi form
(:class:`~anchortools.core.capabilities.CasadiForm`) is the same affine map; it has no saved form.

pysindy (>= 2, tested 2.1.0 on numpy 2.4) is an optional dependency, imported when fitting:
``pip install "anchortools[baselines]"``. Prediction is a plain numpy product with the extracted
coefficients (pysindy's ``simulate`` is neither vectorised over trajectories nor needed).
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np

from anchortools.core.threads import single_threaded
from anchortools.core._validation import InstanceOf, Interval
from anchortools.models.baselines._embedding import HISTORY_CONSTRAINT, companion_operator
from anchortools.models.baselines._normalised import NormalisedStatePredictor, require_optional
from anchortools.models.baselines.lifted import spectral_radius

__all__ = ["SINDYc"]


class SINDYc(NormalisedStatePredictor):
    """Sparse linear discrete-time model with control, ``z+ = A z + B v + c`` (normalised).

    Parameters
    ----------
    threshold : float, default 1e-3
        STLSQ threshold (>= 0) on coefficient magnitudes, normalised units; 0 gives plain
        (ridge) least squares.
    ridge : float, default 0.05
        STLSQ ridge penalty ``alpha`` (>= 0), pysindy's default.
    max_iter : int, default 20
        Maximum STLSQ iterations.
    unbias : bool, default False
        True: refit the kept coefficients by unregularised least squares (pysindy's default;
        exact on noise-free linear data, diverged on the arm, see above); False: keep the ridge
        solution on the support.
    history : int, default 0
        Past samples h in the regressor (0: memoryless).

    Attributes
    ----------
    A_ : array (n_y, n_zeta)
        On the normalised embedded state, ``n_zeta = n_y (h + 1) + n_u h`` (``n_y`` when memoryless).
    B_ : array (n_y, n_u)
    c_ : array (n_y,)
        The identified map on the varying normalised state dimensions.
    coefficients_ : array (n_y, 1 + n_zeta + n_u)
        As one matrix in pysindy's feature order ``[1, z, v, past]``: ``[c, A, B]`` when
        memoryless, the past's columns ``A_[:, n_y:]`` last.
    n_nonzero_ : int
        Non-zero coefficients.
    spectral_radius_ : float
        max |eig| of A (of the companion matrix of the embedding with a history).
    x_scaler_, u_scaler_, varying_, n_x_, n_u_, dt_, layout_, state_std_
        See :class:`~anchortools.models.baselines._normalised.NormalisedStatePredictor`.
    """

    _fitted_attr = "coefficients_"
    _parameter_constraints = {
        "threshold": Interval(0, None, "left"),
        "ridge": Interval(0, None, "left"),
        "max_iter": Interval(1, None, "left", integer=True),
        "unbias": InstanceOf((bool, np.bool_), "True or False"),
        "history": HISTORY_CONSTRAINT,
    }

    def __init__(self, threshold=1e-3, ridge=0.05, max_iter=20, unbias=False, history=0):
        self.threshold = threshold
        self.ridge = ridge
        self.max_iter = max_iter
        self.unbias = unbias
        self.history = history

    def _fit(self, sets, equilibria):
        owner = type(self).__name__
        threshold, ridge, max_iter = float(self.threshold), float(self.ridge), int(self.max_iter)
        ps = require_optional("pysindy", owner, "pysindy>=2")
        if not hasattr(ps, "DiscreteSINDy"):
            raise ImportError(f"{owner} needs pysindy >= 2 (DiscreteSINDy); found {getattr(ps, '__version__', '?')}")
        sets = self._fit_normalisation(sets)
        zeta0, v0, z1 = self._pairs(sets)
        n_y, n_u, n_past = z1.shape[1], v0.shape[1], zeta0.shape[1] - z1.shape[1]
        z0 = zeta0[:, :n_y]
        exogenous = v0 if n_past == 0 else np.hstack([v0, zeta0[:, n_y:]])  # the past beside the input
        model = ps.DiscreteSINDy(
            optimizer=ps.STLSQ(threshold=threshold, alpha=ridge, max_iter=max_iter, unbias=bool(self.unbias)),
            feature_library=ps.PolynomialLibrary(degree=1, include_bias=True),
        )
        names = [f"z{j}" for j in range(n_y)] + [f"v{j}" for j in range(n_u)] + [f"p{j}" for j in range(n_past)]
        # STLSQ solves one small regression per state and iteration; multi-threaded BLAS only
        # adds overhead there (60 s instead of 2 s on the quick arm data on 2 busy cores).
        with warnings.catch_warnings(), single_threaded:
            # pysindy warns when the threshold removes every term of an equation; that is a
            # legitimate (if poor) model here, reported by n_nonzero_.
            warnings.simplefilter("ignore", UserWarning)
            model.fit(z0, t=self.dt_, x_next=z1, u=exogenous, feature_names=names)
        expected = ["1"] + [f"{name}[k]" for name in names]
        got = list(model.feature_library.get_feature_names([f"{name}[k]" for name in names]))
        if got != expected:  # pragma: no cover - guards against a library change
            raise RuntimeError(f"{owner}: unexpected pysindy feature order {got[:5]}...; expected [1, z, v]")
        coef = np.asarray(model.coefficients(), dtype=float)
        if coef.shape != (n_y, 1 + n_y + n_u + n_past):  # pragma: no cover - as above
            raise RuntimeError(f"{owner}: pysindy returned coefficients of shape {coef.shape}, "
                               f"expected {(n_y, 1 + n_y + n_u + n_past)}")
        if n_past == 0:
            self.c_, self.A_, self.B_ = coef[:, 0], coef[:, 1:1 + n_y], coef[:, 1 + n_y:]
            self.spectral_radius_ = spectral_radius(self.A_)
        else:
            self.c_, self.B_ = coef[:, 0], coef[:, 1 + n_y:1 + n_y + n_u]
            self.A_ = np.hstack([coef[:, 1:1 + n_y], coef[:, 1 + n_y + n_u:]])
            K = companion_operator(np.hstack([self.A_, self.B_]), n_y, n_u, self._history)
            self.spectral_radius_ = spectral_radius(K[: self.A_.shape[1], : self.A_.shape[1]])
        self.n_nonzero_ = int(np.count_nonzero(coef))
        self.coefficients_ = coef

    def _step_normalised(self, z, v):
        return z @ self.A_.T + v @ self.B_.T + self.c_

    def _casadi_step_normalised(self, zeta, v):
        """The affine map of :meth:`_step_normalised` on CasADi columns."""
        return ca.mtimes(ca.DM(self.A_), zeta) + ca.mtimes(ca.DM(self.B_), v) + ca.DM(self.c_)
