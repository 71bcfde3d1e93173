"""MLP direct-dynamics baseline: a ReLU network of ``[x_k; u_k]`` predicts the next state.

The authors' artifact evaluates one (two hidden layers of 512) that the paper does not report.
On z-scored coordinates (varying state dimensions ``z``, input ``v``; see
:mod:`anchortools.models.baselines._normalised`) the default is the **direct form**

    z_{k+1} = f([z_k; v_k]),

every output already of unit scale. ``residual=True`` learns the increment instead,
``z_{k+1} = z_k + s_d f([z_k; v_k]) + m_d`` with the increments z-scored by their training mean
``m_d`` and deviation ``s_d``. The choice was made on a validation split of the paper-preset arm
training data (24/6 trajectories, 512 x 512, seed 0): direct state RMSE 0.93 (backbone 1.3 cm),
increment form 6.4 (8.2 cm); on the OOD test sets the increment form diverged to ~1e3 (not
analysed further).

The network is trained by :class:`anchortools.models.anchors.NeuralPrior`, i.e. scikit-learn's
``MLPRegressor`` (Adam, early stopping on a random validation fraction of the transitions,
seeded), and predicts by a plain numpy forward pass of its stored weights (no pickle).
scikit-learn is a core dependency, so this baseline needs no extra.
"""

from __future__ import annotations

import numpy as np

from anchortools.core._validation import InstanceOf, Interval, Sequence
from anchortools.models.anchors import NeuralPrior
from anchortools.core.normalization import DEFAULT_EPS, ZScore
from anchortools.models.baselines._normalised import NormalisedStatePredictor

__all__ = ["MLPDynamics"]


class MLPDynamics(NormalisedStatePredictor):
    """MLP one-step model ``x_{k+1} = F(x_k, u_k)`` (see the module docstring).

    Parameters
    ----------
    hidden_layer_sizes : tuple of int, default (512, 512)
        As in the authors' artifact.
    residual : bool, default False
        True: learn the (normalised) increment ``z_{k+1} - z_k``; False: ``z_{k+1}`` directly.
    alpha : float, default 1e-4
        L2 weight penalty (>= 0).
    learning_rate_init : float, default 1e-3
    max_iter : int, default 200
        Maximum epochs.
    batch_size : int, default 128
    validation_fraction : float, default 0.1
        Fraction of the transitions held out for early stopping.
    n_iter_no_change : int, default 10
        Early-stopping patience (epochs).
    random_state : int, default 0

    Attributes
    ----------
    network_ : NeuralPrior
        The fitted network (``coefs_``, ``intercepts_``, ``n_iter_``, ``validation_score_``):
        input ``[z; v]`` (n_y + n_u), output the normalised target (n_y).
    target_scaler_ : ZScore or None
        Normalisation of the increments (``residual=True``).
    n_iter_ : int
        Epochs run.
    validation_score_ : float
        Best validation R^2 (on the normalised targets).
    x_scaler_, u_scaler_, varying_, n_x_, n_u_, dt_, layout_, state_std_
        See :class:`~anchortools.models.baselines._normalised.NormalisedStatePredictor`.
    """

    _fitted_attr = "network_"
    _parameter_constraints = {
        **NeuralPrior._parameter_constraints,
        "hidden_layer_sizes": Sequence(Interval(1, None, "left", integer=True)),
        "residual": InstanceOf((bool, np.bool_), "True or False"),
    }

    def __init__(self, hidden_layer_sizes=(512, 512), residual=False, alpha=1e-4, learning_rate_init=1e-3,
                 max_iter=200, batch_size=128, validation_fraction=0.1, n_iter_no_change=10, random_state=0):
        self.hidden_layer_sizes = hidden_layer_sizes
        self.residual = residual
        self.alpha = alpha
        self.learning_rate_init = learning_rate_init
        self.max_iter = max_iter
        self.batch_size = batch_size
        self.validation_fraction = validation_fraction
        self.n_iter_no_change = n_iter_no_change
        self.random_state = random_state

    def _fit(self, sets, equilibria):
        network = NeuralPrior(hidden_layer_sizes=tuple(self.hidden_layer_sizes), alpha=self.alpha,
                              learning_rate_init=self.learning_rate_init, max_iter=self.max_iter,
                              batch_size=self.batch_size, validation_fraction=self.validation_fraction,
                              n_iter_no_change=self.n_iter_no_change, random_state=self.random_state)
        sets = self._fit_normalisation(sets)
        z0, v0, z1 = self._pairs(sets)
        if self.residual:
            self.target_scaler_ = ZScore(DEFAULT_EPS).fit(z1 - z0)
            target = self.target_scaler_.transform(z1 - z0)
        else:
            self.target_scaler_ = None
            target = z1
        network.fit(np.hstack([z0, v0]), target)
        self.n_iter_, self.validation_score_ = network.n_iter_, network.validation_score_
        self.network_ = network

    def _step_normalised(self, z, v):
        out = self.network_.predict(np.hstack([z, v]))
        if self.target_scaler_ is None:
            return out
        return z + self.target_scaler_.inverse_transform(out)
