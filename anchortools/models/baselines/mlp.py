"""MLP direct-dynamics baseline: a network (ReLU by default) of ``[x_k; u_k]`` predicts the next state.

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

With ``history=h`` > 0 the network reads the normalised delay-embedded state instead of
``z_k`` (:mod:`anchortools.models.baselines._normalised`),

    z_{k+1} = f([z_k; z_{k-1}; ...; z_{k-h}; v_{k-1}; ...; v_{k-h}; v_k]),

(the increment form adds ``z_k``), and its internal state is
``[x_k; ...; x_{k-h}; u_{k-1}; ...; u_{k-h}]`` (:mod:`anchortools.models.baselines._embedding`).

By default the model is memoryless: its internal state
(:class:`~anchortools.core.capabilities.CasadiForm`) is the state itself, and
:meth:`MLPDynamics.casadi_step` is the same network in CasADi. Its saved arrays are the
normalisation, the layers ``network/W<i>``, ``network/b<i>`` (the first layer's weights split
into the rows ``network/W0_state`` reading the newest state and ``network/W0_input`` reading the
input ``v_k``, and with a history ``network/W0_past_state`` (h, n_y, width), the rows reading
``z_{k-1} .. z_{k-h}``, and ``network/W0_past_input`` (h, n_u, width), those reading
``v_{k-1} .. v_{k-h}``, so that every free size is the number of varying state dimensions) and,
with ``residual=True``, the increment scaler ``target_scaler/*``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from sklearn.utils.validation import check_is_fitted

from anchortools.core._validation import InstanceOf, Interval, Sequence
from anchortools.models.anchors import NeuralPrior
from anchortools.core.normalization import DEFAULT_EPS, ZScore
from anchortools.models.baselines._embedding import HISTORY_CONSTRAINT, embedded_size_of
from anchortools.models.baselines._normalised import NormalisedStatePredictor

__all__ = ["MLPDynamics"]


class MLPDynamics(NormalisedStatePredictor):
    """MLP one-step model ``x_{k+1} = F(x_k, u_k)``, or ``F(z_k, u_k)`` of the embedded state
    with a history (see the module docstring).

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
    history : int, default 0
        Past samples h the network reads (0: memoryless).
    activation : {"relu", "identity"}, default "relu"
        Hidden-layer activation (``"identity"``: an affine model trained the same way).

    Attributes
    ----------
    network_ : NeuralPrior
        The fitted network (``coefs_``, ``intercepts_``, ``n_iter_``, ``validation_score_``):
        input ``[zeta; v]`` (n_y (h + 1) + n_u (h + 1); ``[z; v]`` when memoryless), output the
        normalised target (n_y).
    target_scaler_ : ZScore or None
        Normalisation of the increments (``residual=True``).
    n_iter_ : int
        Epochs run.
    validation_score_ : float
        Best validation R^2 (on the normalised targets).
    n_z_ : int
        Size of the internal state: ``n_x (h + 1) + n_u h`` (``n_x_`` when memoryless).
    x_scaler_, u_scaler_, varying_, n_x_, n_u_, dt_, layout_, state_std_
        See :class:`~anchortools.models.baselines._normalised.NormalisedStatePredictor`.
    """

    _fitted_attr = "network_"
    _parameter_constraints = {
        **NeuralPrior._parameter_constraints,
        "hidden_layer_sizes": Sequence(Interval(1, None, "left", integer=True)),
        "residual": InstanceOf((bool, np.bool_), "True or False"),
        "history": HISTORY_CONSTRAINT,
    }

    def __init__(self, hidden_layer_sizes=(512, 512), residual=False, alpha=1e-4, learning_rate_init=1e-3,
                 max_iter=200, batch_size=128, validation_fraction=0.1, n_iter_no_change=10, random_state=0,
                 history=0, activation="relu"):
        self.hidden_layer_sizes = hidden_layer_sizes
        self.residual = residual
        self.alpha = alpha
        self.learning_rate_init = learning_rate_init
        self.max_iter = max_iter
        self.batch_size = batch_size
        self.validation_fraction = validation_fraction
        self.n_iter_no_change = n_iter_no_change
        self.random_state = random_state
        self.history = history
        self.activation = activation

    def _fit(self, sets, equilibria):
        network = NeuralPrior(hidden_layer_sizes=tuple(self.hidden_layer_sizes), alpha=self.alpha,
                              learning_rate_init=self.learning_rate_init, max_iter=self.max_iter,
                              batch_size=self.batch_size, validation_fraction=self.validation_fraction,
                              n_iter_no_change=self.n_iter_no_change, random_state=self.random_state,
                              activation=self.activation)
        sets = self._fit_normalisation(sets)
        z0, v0, z1 = self._pairs(sets)  # z0: the normalised embedded state, its newest z first
        if self.residual:
            increment = z1 - z0[:, : z1.shape[1]]
            self.target_scaler_ = ZScore(DEFAULT_EPS).fit(increment)
            target = self.target_scaler_.transform(increment)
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
        return z[:, : out.shape[1]] + self.target_scaler_.inverse_transform(out)

    def _casadi_step_normalised(self, zeta, v):
        """The network of :meth:`_step_normalised` on CasADi columns."""
        out = self.network_.casadi(ca.vertcat(zeta, v))
        if self.target_scaler_ is not None:
            newest = zeta if self._history == 0 else zeta[: out.shape[0]]
            out = newest + (out * ca.DM(self.target_scaler_.scale_) + ca.DM(self.target_scaler_.mean_))
        return out

    # ------------------------------------------------------------------ saved arrays (SavesArrays)
    def get_arrays(self) -> dict:
        """The fit as named arrays (see the module docstring)."""
        check_is_fitted(self, self._fitted_attr)
        net = self.network_
        n_y, n_u, h = int(self.varying_.sum()), self.n_u_, self._history
        arrays = self._normalisation_arrays()
        for i, (W, b) in enumerate(zip(net.coefs_, net.intercepts_)):
            arrays[f"network/W{i}"], arrays[f"network/b{i}"] = W, b
        W0 = arrays.pop("network/W0")  # rows: z_k, z_{k-1} .. z_{k-h}, v_{k-1} .. v_{k-h}, v_k
        arrays["network/W0_state"], arrays["network/W0_input"] = W0[:n_y], W0[W0.shape[0] - n_u:]
        if h:
            width = W0.shape[1]
            arrays["network/W0_past_state"] = W0[n_y: n_y * (h + 1)].reshape(h, n_y, width)
            arrays["network/W0_past_input"] = W0[n_y * (h + 1): n_y * (h + 1) + n_u * h].reshape(h, n_u, width)
        last = len(net.coefs_) - 1
        if not net.varying_.all():  # outputs the network copies as constants: zero weights, the constant as bias
            W, b = np.zeros((net.coefs_[-1].shape[0], n_y)), net.constant_.copy()
            W[:, net.varying_], b[net.varying_] = net.coefs_[-1], net.intercepts_[-1]
            arrays[f"network/W{last}"], arrays[f"network/b{last}"] = W, b
        arrays["network/varying"] = net.varying_.astype(np.int64)
        arrays["network/n_iter"], arrays["network/validation_score"] = np.array(self.n_iter_), np.array(self.validation_score_)
        if self.target_scaler_ is not None:
            arrays["target_scaler/mean"], arrays["target_scaler/std"] = self.target_scaler_.mean_, self.target_scaler_.std_
        return arrays

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """Shapes of :meth:`get_arrays` from the JSON parameters (None: the number of varying
        state dimensions, free).

        Parameters
        ----------
        params : dict
            JSON parameters (``hidden_layer_sizes`` a list, ``residual`` a boolean, ``history``).
        n_x, n_u : int
            State and input sizes.

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``.
        """
        sizes = list(params.get("hidden_layer_sizes", cls().hidden_layer_sizes))
        out = {**cls._normalisation_shapes(n_x, n_u),
               "network/W0_state": (None, sizes[0], "f"), "network/W0_input": (n_u, sizes[0], "f")}
        embedded_size_of(params, n_x, n_u)  # history checked: an integer >= 0, a bounded embedded state
        h = int(params.get("history", 0))
        if h:
            out.update({"network/W0_past_state": (h, None, sizes[0], "f"), "network/W0_past_input": (h, n_u, sizes[0], "f")})
        for i, (width, nxt) in enumerate(zip(sizes, [*sizes[1:], None]), start=1):
            out[f"network/W{i}"], out[f"network/b{i - 1}"] = (width, nxt, "f"), (width, "f")
        out[f"network/b{len(sizes)}"] = (None, "f")
        out.update({"network/varying": (None, "i"), "network/n_iter": ("i",), "network/validation_score": ("f",)})
        if params.get("residual", False):
            out.update({"target_scaler/mean": (None, "f"), "target_scaler/std": (None, "f")})
        return out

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
        n_y = self._set_normalisation_arrays(arrays)
        sizes = tuple(int(s) for s in self.hidden_layer_sizes)
        last = len(sizes)
        h = self._history
        W0_state, W0_input = arrays["network/W0_state"], arrays["network/W0_input"]
        past = [arrays["network/W0_past_state"], arrays["network/W0_past_input"]] if h else []
        if W0_state.shape[0] != n_y or arrays[f"network/b{last}"].shape != (n_y,) or (h and past[0].shape[1] != n_y):
            raise ValueError(f"arrays 'network/*': the network does not map the {n_y} varying state dimensions of "
                             "'state/varying'")
        past = [p.reshape(-1, p.shape[-1]) for p in past]
        mask = np.asarray(arrays["network/varying"])
        if not np.isin(mask, (0, 1)).all() or not mask.any():
            raise ValueError("array 'network/varying': a 0/1 mask with at least one varying output expected")
        mask = mask.astype(bool)
        W_last, b_last = arrays[f"network/W{last}"], arrays[f"network/b{last}"]
        layers = {f"W{i}": arrays[f"network/W{i}"] for i in range(1, last)}
        layers.update({f"b{i}": arrays[f"network/b{i}"] for i in range(last)})
        # row-major layers, as scikit-learn trains them, so that the products round as in the fitted model
        layers.update({"W0": np.vstack([W0_state, *past, W0_input]), f"W{last}": np.ascontiguousarray(W_last[:, mask]),
                       f"b{last}": b_last[mask],
                       "varying": mask.astype(float), "constant": np.where(mask, 0.0, b_last),
                       "n_iter": arrays["network/n_iter"], "validation_score": arrays["network/validation_score"]})
        network = NeuralPrior(hidden_layer_sizes=sizes, alpha=self.alpha, learning_rate_init=self.learning_rate_init,
                              max_iter=self.max_iter, batch_size=self.batch_size,
                              validation_fraction=self.validation_fraction, n_iter_no_change=self.n_iter_no_change,
                              random_state=self.random_state, activation=self.activation)
        network.set_arrays(layers, (n_y + n_u) * (h + 1), n_y)
        self.target_scaler_ = None
        if self.residual:
            try:
                self.target_scaler_ = ZScore(DEFAULT_EPS).set_arrays(arrays["target_scaler/mean"], arrays["target_scaler/std"])
            except ValueError as exc:
                raise ValueError(f"array 'target_scaler/std': {exc}") from None
        self.n_iter_, self.validation_score_ = network.n_iter_, network.validation_score_
        self.network_ = network
        return self
