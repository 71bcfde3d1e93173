"""Delay embedding of the baselines (``history=h``): one mechanism, each model sees a regressor.

A baseline with ``history`` h predicts the next measured state from the **embedded state**

    z_k = [x_k; x_{k-1}; ...; x_{k-h}; u_{k-1}; ...; u_{k-h}]     (n_z = n_x (h + 1) + n_u h),

physical units, the convention of the anchored family
(:class:`~anchortools.models.predictors.AnchoredPredictor`): ``x_{k+1} = G(z_k, u_k)``, and the
past slides one slot, so the state-space form (:class:`~anchortools.core.capabilities.CasadiForm`)
is ``z_{k+1} = [G(z_k, u_k); x_k; ...; x_{k-h+1}; u_k; ...; u_{k-h+1}]`` with ``y_k = z_k[:n_x]``.
With h = 0, ``z = x`` and the model is memoryless (its Function keeps the state names).

:class:`DelayEmbedding` is a mixin of :class:`~anchortools.core.estimator.Predictor` subclasses
that does everything about the past: the training pairs ``(z_k, u_k, x_{k+1})`` of a trajectory set
(the past before its first sample taken at rest at ``x_0`` with zero input, as
``rollout(x0, u)`` does), ``encode(x, past)``, ``step``, ``rollout(x0, u, past=)``,
``one_step_predictions`` (from the measured past) and the CasADi step. A model implements only
``_next_state(z, u)`` (numpy, ``(m, n_z), (m, n_u) -> (m, n_x)``) and ``_casadi_next(z, u)``
(the same as a CasADi expression), both physical units, fitting ``G`` on the regressor
``[z_k; u_k]`` it receives; with h = 0 those are exactly its memoryless one-step map.

For a model linear in ``z`` (DMDc, EDMDc with a linear lift, SINDYc), :func:`companion_operator`
builds the operator ``[[M, N], [0, I]]`` of ``[z_{k+1}; u_k] = K [z_k; u_k]`` from the fitted
newest-state rows (the delay rows exact, :func:`set_delay_rows`), whose state block ``M`` is the
companion matrix the spectral radius (stability) is read from.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from sklearn.utils.validation import check_is_fitted

from anchortools.core._validation import Interval
from anchortools.core.capabilities import rest_history
from anchortools.core.rollouts import rollout_map
from anchortools.core.samples import Trajectories
from anchortools.core.threads import single_threaded
from anchortools.models.baselines.snapshots import snapshot_pairs

__all__ = ["HISTORY_CONSTRAINT", "MAX_EMBEDDED_SIZE", "DelayEmbedding", "casadi_shift", "companion_operator",
           "embed_sequences", "embedded_size", "embedded_size_of", "set_delay_rows", "shift"]

#: Constraint of a ``history`` hyper-parameter: past samples, an integer >= 0.
HISTORY_CONSTRAINT = Interval(0, None, "left", integer=True)

#: Largest embedded state the saved form describes (checked before any array is built: a
#: file's header cannot make the shapes' computation allocate).
MAX_EMBEDDED_SIZE = 1_000_000


def embedded_size(n_x: int, n_u: int, history: int) -> int:
    """Size ``n_x (h + 1) + n_u h`` of the embedded state."""
    return n_x * (history + 1) + n_u * history


def embedded_size_of(params: dict, n_x: int, n_u: int) -> int:
    """:func:`embedded_size` for the JSON parameters of a saved model (``history``, default 0).

    Parameters
    ----------
    params : dict
        JSON parameters.
    n_x, n_u : int
        State and input sizes.

    Returns
    -------
    int
        ValueError when ``history`` is not an integer >= 0 or the embedded state exceeds
        :data:`MAX_EMBEDDED_SIZE` entries.
    """
    h = params.get("history", 0)
    if not HISTORY_CONSTRAINT.accepts(h):
        raise ValueError(f"history must be an integer >= 0, got {h!r}")
    n_z = embedded_size(n_x, n_u, int(h))
    if n_z > MAX_EMBEDDED_SIZE:
        raise ValueError(f"history={h} makes an embedded state of {n_z} entries (at most {MAX_EMBEDDED_SIZE})")
    return n_z


def embed_sequences(x, u, history: int, u_rest) -> np.ndarray:
    """Embedded states of whole sequences, the past before sample 0 at rest.

    Parameters
    ----------
    x : array (n, T, a)
        Newest-state sequences (physical, or normalised coordinates).
    u : array (n, T, b)
        Input sequences, in the same coordinates.
    history : int
        h >= 0.
    u_rest : array (b,)
        The input before sample 0 (physical 0, or its normalised value); before it the state is ``x[:, 0]``.

    Returns
    -------
    array (n, T, a (h + 1) + b h)
        ``x`` itself when h = 0.
    """
    h = int(history)
    if h == 0:
        return x
    n, T = x.shape[:2]
    x_pad = np.concatenate([np.repeat(x[:, :1], h, axis=1), x], axis=1)
    u_pad = np.concatenate([np.broadcast_to(np.asarray(u_rest, dtype=float), (n, h, u.shape[2])), u], axis=1)
    return np.concatenate([x_pad[:, h - i: h - i + T] for i in range(h + 1)]
                          + [u_pad[:, h - i: h - i + T] for i in range(1, h + 1)], axis=2)


def shift(z, x_next, u, n_x: int, n_u: int, history: int) -> np.ndarray:
    """``z_{k+1}`` from ``z_k`` (m, n_z), the new newest state ``x_next`` (m, n_x) and ``u_k`` (m, n_u)
    (any coordinates whose slots have widths n_x and n_u); ``x_next`` itself when h = 0."""
    h = int(history)
    if h == 0:
        return x_next
    return np.concatenate([x_next, z[:, : n_x * h], u, z[:, n_x * (h + 1): n_x * (h + 1) + n_u * (h - 1)]], axis=1)


def casadi_shift(z, x_next, u, n_x: int, n_u: int, history: int):
    """:func:`shift` of CasADi column vectors: ``z`` (n_z x 1), ``x_next`` (n_x x 1), ``u`` (n_u x 1)."""
    h = int(history)
    if h == 0:
        return x_next
    return ca.vertcat(x_next, z[: n_x * h], u, z[n_x * (h + 1): n_x * (h + 1) + n_u * (h - 1)])


def set_delay_rows(K: np.ndarray, n_x: int, n_u: int, history: int, d_state: int) -> np.ndarray:
    """Write the exact delay rows into an operator acting on ``[phi(z_k); u_k]``, in place.

    Parameters
    ----------
    K : array (d, d)
        Column-convention operator on ``[phi(z); u]`` with ``phi(z)`` (d_state) starting with
        ``z`` itself; rows ``n_x .. n_z`` (the past of ``z_{k+1}``) are overwritten.
    n_x, n_u : int
        State and input sizes.
    history : int
        h >= 0 (nothing is written when 0).
    d_state : int
        Width of ``phi(z)``; the input ``u_k`` is at columns ``d_state .. d_state + n_u``.

    Returns
    -------
    array (d, d)
        ``K`` itself.
    """
    h = int(history)
    if h == 0:
        return K
    n_z, off = embedded_size(n_x, n_u, h), n_x * (h + 1)
    K[n_x:n_z] = 0.0
    for i in range(h):  # x_{k-i} (slot i of z_k) -> slot i + 1 of z_{k+1}
        K[n_x * (i + 1): n_x * (i + 2), n_x * i: n_x * (i + 1)] = np.eye(n_x)
    K[off: off + n_u, d_state: d_state + n_u] = np.eye(n_u)  # u_k -> the newest input slot
    for j in range(h - 1):  # u_{k-1-j} -> slot j + 2
        K[off + n_u * (j + 1): off + n_u * (j + 2), off + n_u * j: off + n_u * (j + 1)] = np.eye(n_u)
    return K


def companion_operator(AB, n_x: int, n_u: int, history: int) -> np.ndarray:
    """``[[M, N], [0, I]]`` of ``[z_{k+1}; u_k] = K [z_k; u_k]`` for the newest-state rows
    ``x_{k+1} = AB [z_k; u_k]``.

    Parameters
    ----------
    AB : array (n_x, n_z + n_u)
        The fitted map of the newest state.
    n_x, n_u : int
        State and input sizes.
    history : int
        h >= 0.

    Returns
    -------
    array (n_z + n_u, n_z + n_u)
        The state block ``K[:n_z, :n_z]`` is the companion matrix of the delay embedding (the
        fitted ``A`` itself when h = 0).
    """
    n_z = embedded_size(n_x, n_u, history)
    K = np.zeros((n_z + n_u, n_z + n_u))
    K[:n_x] = AB
    K[n_z:, n_z:] = np.eye(n_u)
    return set_delay_rows(K, n_x, n_u, history, n_z)


class DelayEmbedding:
    """Mixin: the past of a baseline with ``history`` h (see the module docstring).

    A subclass (also a :class:`~anchortools.core.estimator.Predictor`, which sets
    ``_fitted_attr``) may declare a ``history`` hyper-parameter (:data:`HISTORY_CONSTRAINT`;
    without one it is memoryless) and implements ``_next_state(z, u)`` and
    ``_casadi_next(z, u)``; it fits on :meth:`_embedded_pairs`.
    """

    @property
    def _history(self) -> int:
        return int(getattr(self, "history", 0))

    # ------------------------------------------------------------------ training pairs
    def _embedded_sequence(self, s: Trajectories) -> np.ndarray:
        """Embedded states (n, T, n_z) of a trajectory set, physical units."""
        return embed_sequences(s.x, s.u, self._history, np.zeros(s.n_u))

    def _embedded_pairs(self, sets) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Stacked transitions ``(z_k, u_k, x_{k+1}, z_{k+1})`` of the sets (the order of
        :func:`~anchortools.models.baselines.snapshots.snapshot_pairs`); with h = 0 exactly its
        ``(x_k, u_k, x_{k+1}, x_{k+1})``."""
        if self._history == 0:
            x0, u0, x1, _ = snapshot_pairs(sets)
            return x0, u0, x1, x1
        zs = [self._embedded_sequence(s) for s in sets]
        z0 = np.concatenate([z[:, :-1].reshape(-1, z.shape[2]) for z in zs])
        u0 = np.concatenate([s.u[:, :-1].reshape(-1, s.n_u) for s in sets])
        z1 = np.concatenate([z[:, 1:].reshape(-1, z.shape[2]) for z in zs])
        return z0, u0, z1[:, : sets[0].n_x], z1

    # ------------------------------------------------------------------ the model's part
    def _next_state(self, z, u):  # pragma: no cover - abstract
        raise NotImplementedError

    def _casadi_next(self, z, u):  # pragma: no cover - abstract
        raise NotImplementedError

    def _shift(self, z, u):
        """``z_{k+1}`` of embedded states z (m, n_z) under u (m, n_u), physical units."""
        return shift(z, self._next_state(z, u), u, self.n_x_, self.n_u_, self._history)

    # ------------------------------------------------------------------ prediction
    def _step(self, x, u):
        """One step from states at rest (zero input before them); the memoryless map when h = 0."""
        return self._next_state(x if self._history == 0 else self.encode(x), u)

    def _rollout(self, x0, u, past=None):
        if self._history == 0:
            return rollout_map(self._step, x0, u)
        out = rollout_map(self._shift, self.encode(x0, past), u)[:, :, : self.n_x_]
        out[:, 0] = x0
        return out

    def one_step_predictions(self, trajectories: Trajectories) -> np.ndarray:
        """Predictions of every ``x[:, k + 1]`` from the measured ``x[:, k]`` and its measured
        past (before the first sample: at rest with zero input) under ``u[:, k]``.

        Parameters
        ----------
        trajectories : Trajectories
            (n, T, n_x) states and inputs, physical units.

        Returns
        -------
        array (n, T - 1, n_x)
        """
        if self._history == 0:
            return super().one_step_predictions(trajectories)
        check_is_fitted(self, self._fitted_attr)
        if not isinstance(trajectories, Trajectories) or (trajectories.n_x, trajectories.n_u) != (self.n_x_, self.n_u_):
            raise ValueError(f"{type(self).__name__}.one_step_predictions needs Trajectories of (n_x, n_u) = "
                             f"{(self.n_x_, self.n_u_)}")
        z0, u0, _, _ = self._embedded_pairs([trajectories])
        n, T = trajectories.x.shape[:2]
        with single_threaded, np.errstate(all="ignore"):
            return self._next_state(z0, u0).reshape(n, T - 1, self.n_x_)

    # ------------------------------------------------------------------ state-space form (CasadiForm)
    @property
    def n_z_(self) -> int:
        """Size of the internal state ``z_k = [x_k; ...; x_{k-h}; u_{k-1}; ...; u_{k-h}]``
        (the state itself when h = 0)."""
        check_is_fitted(self, self._fitted_attr)
        return embedded_size(self.n_x_, self.n_u_, self._history)

    def casadi_step(self, z, u):
        """``z_{k+1}`` of the internal state as a CasADi expression, equal to one step of
        :meth:`rollout` to round-off (with h = 0: the next state ``x_{k+1}``).

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_z x 1)
            Internal state, physical units.
        u : casadi.SX or casadi.MX (n_u x 1)
            Input, physical units.

        Returns
        -------
        casadi expression (n_z x 1)
        """
        check_is_fitted(self, self._fitted_attr)
        return casadi_shift(z, self._casadi_next(z, u), u, self.n_x_, self.n_u_, self._history)

    def casadi_output(self, z):
        """The output of an internal state: its newest state ``z[:n_x]`` (``z`` itself when h = 0).

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_z x 1)
            Internal state, physical units.

        Returns
        -------
        casadi expression (n_x x 1)
        """
        return z if self._history == 0 else z[: self.n_x_]

    def encode(self, x, past=None) -> np.ndarray:
        """The internal state of measured states and their past (physical units).

        Parameters
        ----------
        x : array (m, n_x)
            Newest measured states.
        past : tuple (x_past (m, h, n_x), u_past (m, h, n_u)) or None
            The h samples before ``x``, oldest first (``u_past[:, -1]`` applied just before
            ``x``); None: the plant at rest at ``x`` with zero input. Unused when h = 0.

        Returns
        -------
        array (m, n_z)
            ``[x; x_past[:, -1]; ...; x_past[:, 0]; u_past[:, -1]; ...; u_past[:, 0]]`` (``x``
            itself when h = 0).
        """
        check_is_fitted(self, self._fitted_attr)
        x = np.array(x, dtype=float, ndmin=2)
        h = self._history
        if h == 0:
            return x
        x_past, u_past = rest_history(x, h, self.n_u_) if past is None else self._check_past(x, past)
        return np.hstack([x, *(x_past[:, h - i] for i in range(1, h + 1)), *(u_past[:, h - i] for i in range(1, h + 1))])

    def _check_past(self, x, past):
        h = self._history
        try:
            x_past, u_past = (np.asarray(a, dtype=float) for a in past)
        except (TypeError, ValueError):
            raise ValueError("past must be a pair (x_past, u_past) of arrays") from None
        want = ((x.shape[0], h, self.n_x_), (x.shape[0], h, self.n_u_))
        if (x_past.shape, u_past.shape) != want:
            raise ValueError(f"past must be x_past {want[0]} and u_past {want[1]} (history={h}), got "
                             f"{x_past.shape} and {u_past.shape}")
        return x_past, u_past
