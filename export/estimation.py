"""The gain of the parallel model's output-disturbance filter, chosen from the model's error on data.

:class:`~export.controller.DisturbanceEstimator` ``("parallel", gain=g)`` runs the model beside
the plant from the applied inputs and filters the output error, ``d <- d + g (y - h(z_hat) - d)``.
At a steady state any ``g`` in (0, 1] is offset-free; what limits ``g`` is the model's
*dynamic* error: the loop ``d -> u_s(d) -> y_plant - y_model -> d`` is a feedback through the
model error, and a fast filter on a model that gets the plant's transient wrong (the arm
overshoots by ~50 % and creeps for ~40 samples, the learned models do not) oscillates -- the
hand-set 0.2 made the stiff-arm loop unstable (17.5 cm).

:func:`disturbance_filter_gain` chooses ``g`` from the model and its training data:

1. **The model error as a transfer function.** The model runs in parallel over each training
   trajectory from its first measured state (``encode``) with the measured inputs; the output
   error ``e_k = y_k - h(z_hat_k)`` is regressed (ridge) on the past inputs ``u_{k-1..k-L}``
   (the trajectories start at rest, so the inputs before the first sample equal the first):
   an FIR estimate ``Delta(q) = sum_i H_i q^-i`` (n_y, n_u) of ``G_plant - G_model``.
2. **The disturbance loop.** The target calculation maps ``d`` to the input ``u_s`` linearly,
   ``du_s = -K dd`` (:meth:`export.target.SteadyStateTarget.disturbance_map`, the restricted,
   scaled static inverse); with the MPC's own transient neglected (it reaches ``u_s`` within a
   few samples, the filter is slower) the loop is the linear system
   ``d_k = (1 - g) d_{k-1} + g Delta(q) u_k``, ``u_k = -K d_k``, whose spectral radius is
   computed exactly on its state ``(d_{k-1}, u_{k-1}, ..., u_{k-L})``.
3. **A margin.** ``g`` is the largest gain on a grid in (0, 1] for which that loop is stable
   with the estimated error multiplied by ``error_margin`` (default 2: the FIR estimate's
   error and the neglected MPC lag may double it), every smaller grid gain stable too.

Why not a Kalman filter on the output disturbance: its noise covariances (random-walk
disturbance vs. measurement noise) say how fast the disturbance moves, not how wrong the model
is, so a larger model error would *raise* its gain -- the opposite of what robustness needs
(the arm's measurements are noise-free; the "noise" is model error). The rule here is the IMC
robustness argument (Morari & Zafiriou, ch. 4: the filter must roll off before the model's
multiplicative error reaches 1), evaluated exactly for the first-order filter.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ModelErrorFIR", "disturbance_filter_gain", "model_error_fir"]


class ModelErrorFIR:
    """The FIR estimate of ``G_plant - G_model`` from the outputs' parallel-model error.

    Parameters
    ----------
    H : array (L, n_y, n_u)
        Impulse response taps ``H_1..H_L`` (output units per input unit).
    rms_error : float
        RMS of the parallel-model output error on the data (output units).
    rms_fit : float
        RMS of what the FIR leaves unexplained (output units).
    """

    def __init__(self, H, rms_error: float, rms_fit: float):
        self.H, self.rms_error, self.rms_fit = np.asarray(H, dtype=float), float(rms_error), float(rms_fit)

    def static_gain(self) -> np.ndarray:
        """``sum_i H_i`` (n_y, n_u): the static-gain error of the model."""
        return self.H.sum(axis=0)

    def loop_radius(self, K, gain: float, error_margin: float = 1.0) -> float:
        """Spectral radius of the disturbance loop (module docstring, step 2).

        Parameters
        ----------
        K : array (n_u, n_y)
            ``du_s = -K dd``.
        gain : float
            Filter gain g.
        error_margin : float, default=1.0
            Multiplier of the estimated error.

        Returns
        -------
        float
        """
        L, n_y, n_u = self.H.shape
        K = np.asarray(K, dtype=float)
        n = n_y + L * n_u
        M = np.zeros((n, n))
        Hrow = float(error_margin) * np.hstack(list(self.H))  # (n_y, L n_u): H_1 .. H_L
        M[:n_y, :n_y] = (1.0 - gain) * np.eye(n_y)
        M[:n_y, n_y:] = gain * Hrow
        M[n_y:n_y + n_u] = -K @ M[:n_y]
        for i in range(1, L):  # u_{k-i} slides to slot i + 1
            M[n_y + i * n_u: n_y + (i + 1) * n_u, n_y + (i - 1) * n_u: n_y + i * n_u] = np.eye(n_u)
        return float(np.abs(np.linalg.eigvals(M)).max())


def model_error_fir(controller, x, u, taps: int = 60, ridge: float = 1e-6) -> ModelErrorFIR:
    """Estimate ``G_plant - G_model`` of a controller's model from measured trajectories.

    Parameters
    ----------
    controller : MPController
        Its model runs in parallel (``predict_next``) from ``encode(x_0)`` of each trajectory.
    x : array (n, T, n_x)
        Measured states; each trajectory starts at rest (the inputs before it equal ``u[:, 0]``).
    u : array (n, T, n_u)
        Inputs (``u[:, k]`` moves ``x[:, k]`` to ``x[:, k + 1]``; the last row is unused).
    taps : int, default=60
        FIR length L (samples; longer than the plant's and model's settling).
    ridge : float, default=1e-6
        Relative Tikhonov weight of the least squares (of the regressors' mean square).

    Returns
    -------
    ModelErrorFIR
    """
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    if x.ndim != 3 or u.ndim != 3 or x.shape[:2] != u.shape[:2]:
        raise ValueError(f"x and u must be (n, T, n_x) and (n, T, n_u) with the same n, T; got {x.shape} and {u.shape}")
    L, rows, targets = int(taps), [], []
    for xs, us in zip(x, u):
        z = controller._encode(xs[0])
        err = [xs[0][controller.outputs] - controller._y(z)]
        for k in range(len(xs) - 1):
            z = controller.predict_next(z, us[k])
            err.append(xs[k + 1][controller.outputs] - controller._y(z))
        err = np.asarray(err)
        du = us - us[0]  # rest before the first sample: deviation inputs are zero there
        padded = np.vstack([np.zeros((L, du.shape[1])), du])
        for k in range(1, len(xs)):
            rows.append(padded[L + k - np.arange(1, L + 1)].ravel())  # u_{k-1}, ..., u_{k-L}
            targets.append(err[k] - err[0])
    X, Y = np.asarray(rows), np.asarray(targets)
    reg = float(ridge) * np.mean(X**2) * len(X) + 1e-300
    theta = np.linalg.solve(X.T @ X + reg * np.eye(X.shape[1]), X.T @ Y)  # (L n_u, n_y)
    n_u = u.shape[2]
    H = theta.reshape(L, n_u, -1).transpose(0, 2, 1)
    return ModelErrorFIR(H, float(np.sqrt(np.mean(Y**2))), float(np.sqrt(np.mean((Y - X @ theta) ** 2))))


def disturbance_filter_gain(controller, x, u, *, taps: int = 60, error_margin: float = 2.0,
                            grid: int = 60, fir: ModelErrorFIR | None = None) -> tuple[float, ModelErrorFIR]:
    """The filter gain of the parallel model from the model's error on data (module docstring).

    Parameters
    ----------
    controller : MPController
        With ``target="steady_state"`` (the map from ``d`` to ``u_s``).
    x, u : arrays (n, T, n_x), (n, T, n_u)
        Training trajectories from rest (see :func:`model_error_fir`).
    taps : int, default=60
        FIR length.
    error_margin : float, default=2.0
        The loop must stay stable with this multiple of the estimated error.
    grid : int, default=60
        Gains tried, log-spaced in [1e-3, 1].
    fir : ModelErrorFIR, optional
        A precomputed estimate (then ``x``, ``u`` are unused).

    Returns
    -------
    gain : float
        The largest grid gain whose loop (and every smaller one's) is stable; the smallest grid
        gain, 1e-3, when none is.
    fir : ModelErrorFIR
    """
    if controller.target is None:
        raise ValueError("disturbance_filter_gain needs a controller with target='steady_state'")
    fir = fir if fir is not None else model_error_fir(controller, x, u, taps)
    K = controller.target.disturbance_map()
    gains = np.geomspace(1e-3, 1.0, int(grid))
    best = float(gains[0])
    for g in gains:
        if fir.loop_radius(K, float(g), error_margin) >= 1.0:
            break
        best = float(g)
    return best, fir
