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

pysindy (>= 2, tested 2.1.0 on numpy 2.4) is an optional dependency, imported when fitting:
``pip install "anchortools[baselines]"``. Prediction is a plain numpy product with the extracted
coefficients (pysindy's ``simulate`` is neither vectorised over trajectories nor needed).
"""

from __future__ import annotations

import warnings

import numpy as np

from anchortools.core.threads import single_threaded
from anchortools.core._validation import InstanceOf, Interval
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

    Attributes
    ----------
    A_ : array (n_y, n_y)
    B_ : array (n_y, n_u)
    c_ : array (n_y,)
        The identified map on the varying normalised state dimensions.
    coefficients_ : array (n_y, 1 + n_y + n_u)
        ``[c, A, B]`` as one matrix (pysindy's feature order ``[1, z, v]``).
    n_nonzero_ : int
        Non-zero coefficients.
    spectral_radius_ : float
        max |eig(A)|.
    x_scaler_, u_scaler_, varying_, n_x_, n_u_, dt_, layout_, state_std_
        See :class:`~anchortools.models.baselines._normalised.NormalisedStatePredictor`.
    """

    _fitted_attr = "coefficients_"
    _parameter_constraints = {
        "threshold": Interval(0, None, "left"),
        "ridge": Interval(0, None, "left"),
        "max_iter": Interval(1, None, "left", integer=True),
        "unbias": InstanceOf((bool, np.bool_), "True or False"),
    }

    def __init__(self, threshold=1e-3, ridge=0.05, max_iter=20, unbias=False):
        self.threshold = threshold
        self.ridge = ridge
        self.max_iter = max_iter
        self.unbias = unbias

    def _fit(self, sets, equilibria):
        owner = type(self).__name__
        threshold, ridge, max_iter = float(self.threshold), float(self.ridge), int(self.max_iter)
        ps = require_optional("pysindy", owner, "pysindy>=2")
        if not hasattr(ps, "DiscreteSINDy"):
            raise ImportError(f"{owner} needs pysindy >= 2 (DiscreteSINDy); found {getattr(ps, '__version__', '?')}")
        sets = self._fit_normalisation(sets)
        z0, v0, z1 = self._pairs(sets)
        n_y, n_u = z0.shape[1], v0.shape[1]
        model = ps.DiscreteSINDy(
            optimizer=ps.STLSQ(threshold=threshold, alpha=ridge, max_iter=max_iter, unbias=bool(self.unbias)),
            feature_library=ps.PolynomialLibrary(degree=1, include_bias=True),
        )
        names = [f"z{j}" for j in range(n_y)] + [f"v{j}" for j in range(n_u)]
        # STLSQ solves one small regression per state and iteration; multi-threaded BLAS only
        # adds overhead there (60 s instead of 2 s on the quick arm data on 2 busy cores).
        with warnings.catch_warnings(), single_threaded:
            # pysindy warns when the threshold removes every term of an equation; that is a
            # legitimate (if poor) model here, reported by n_nonzero_.
            warnings.simplefilter("ignore", UserWarning)
            model.fit(z0, t=self.dt_, x_next=z1, u=v0, feature_names=names)
        expected = ["1"] + [f"{name}[k]" for name in names]
        got = list(model.feature_library.get_feature_names([f"{name}[k]" for name in names]))
        if got != expected:  # pragma: no cover - guards against a library change
            raise RuntimeError(f"{owner}: unexpected pysindy feature order {got[:5]}...; expected [1, z, v]")
        coef = np.asarray(model.coefficients(), dtype=float)
        if coef.shape != (n_y, 1 + n_y + n_u):  # pragma: no cover - as above
            raise RuntimeError(f"{owner}: pysindy returned coefficients of shape {coef.shape}, "
                               f"expected {(n_y, 1 + n_y + n_u)}")
        self.c_, self.A_, self.B_ = coef[:, 0], coef[:, 1:1 + n_y], coef[:, 1 + n_y:]
        self.n_nonzero_ = int(np.count_nonzero(coef))
        self.spectral_radius_ = spectral_radius(self.A_)
        self.coefficients_ = coef

    def _step_normalised(self, z, v):
        return z @ self.A_.T + v @ self.B_.T + self.c_
