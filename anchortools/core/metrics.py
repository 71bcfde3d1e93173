"""Rollout metrics of the paper (Sec. III-C and IV-B), as plain functions of arrays.

Conventions: ``x_true`` and ``x_pred`` are (n_traj, T, n_x) arrays in physical units, aligned
sample by sample (``x_pred[:, 0]`` is the shared initial state). A predicted trajectory that
failed is NaN from its first non-finite sample on (see :func:`anchortools.core.rollouts.rollout_map`).

Aggregate errors (:func:`state_rmse`, :func:`backbone_rmse`, ...) are computed over the
trajectories that completed the horizon; report them next to :func:`completion_rate`. They are
NaN when no trajectory completed. The paired benchmark metrics (:func:`shared_prefix_rmse`,
Eq. 17) compare methods over the interval on which all of them are finite.
"""

from __future__ import annotations

import numpy as np

from fmu_models.layout import StateLayout

from anchortools.core.rollouts import first_failure

__all__ = [
    "completion_rate",
    "state_rmse",
    "state_rmse_raw",
    "backbone_rmse",
    "tip_rmse",
    "tip_orientation_rmse_deg",
    "project_to_so3",
    "rotation_angle",
    "backbone_error_over_time",
    "median_band",
    "error_along_arc",
    "time_averaged_error",
    "shared_prefix_rmse",
    "catastrophic_rate",
    "win_rate",
    "stable_subset_rmse",
    "tip_lag",
    "score_rollouts",
]


def _pair(x_true, x_pred):
    x_true = np.asarray(x_true, dtype=float)
    x_pred = np.asarray(x_pred, dtype=float)
    if x_true.shape != x_pred.shape or x_true.ndim != 3:
        raise ValueError(f"expected x_true and x_pred of equal shape (n_traj, T, n_x), got {x_true.shape} and {x_pred.shape}")
    return x_true, x_pred


def _completed(x_pred) -> np.ndarray:
    return first_failure(x_pred) == x_pred.shape[1]


def completion_rate(x_pred) -> float:
    """Fraction of trajectories that stay finite over the whole horizon.

    Parameters
    ----------
    x_pred : array (n_traj, T, n_x)
        Predicted states, physical units, NaN from a failure on.

    Returns
    -------
    float
        In [0, 1].
    """
    return float(np.mean(_completed(np.asarray(x_pred, dtype=float))))


def _rms(err) -> float:
    """Root mean square; inf (not a warning) for finite errors too large to square."""
    if not err.size:
        return float("nan")
    with np.errstate(over="ignore"):
        return float(np.sqrt(np.mean(err**2)))


def state_rmse(x_true, x_pred, std, eps: float = 1e-8) -> float:
    """Normalised full-state RMSE: sqrt(mean (x - x_hat)^2 / (sigma_d + eps)^2) (Sec. III-C).

    ``std`` (n_x,) is the per-dimension standard deviation of the valid training set.

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
        True states, physical units.
    x_pred : array (n_traj, T, n_x)
        Predicted states, physical units, NaN from a failure on.
    std : array (n_x,)
        Per-dimension standard deviation sigma_d of the valid training states, physical units.
    eps : float, default=1e-8
        Added to every standard deviation.

    Returns
    -------
    float
        Dimensionless; NaN when no trajectory completed.
    """
    x_true, x_pred = _pair(x_true, x_pred)
    ok = _completed(x_pred)
    return _rms((x_true[ok] - x_pred[ok]) / (np.asarray(std, dtype=float) + eps))


def state_rmse_raw(x_true, x_pred) -> float:
    """Full-state RMSE in raw units (how the authors' artifact computes its "state RMSE").

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
        True states, physical units.
    x_pred : array (n_traj, T, n_x)
        Predicted states, physical units, NaN from a failure on.

    Returns
    -------
    float
        Physical units (mixed across state entries); NaN when no trajectory completed.
    """
    x_true, x_pred = _pair(x_true, x_pred)
    ok = _completed(x_pred)
    return _rms(x_true[ok] - x_pred[ok])


def backbone_rmse(x_true, x_pred, layout: StateLayout, s_len: float = 100.0) -> float:
    """RMSE_bb = s_len sqrt(1 / (N_test T 3N) sum ||p - p_hat||^2) over backbone points.

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
        True states, physical units.
    x_pred : array (n_traj, T, n_x)
        Predicted states, physical units, NaN from a failure on.
    layout : StateLayout
        Structure of the state vector (must hold backbone positions ``p``).
    s_len : float, default=100.0
        Scale of positions (100 turns metres into centimetres).

    Returns
    -------
    float
        Position units times ``s_len`` (cm by default).
    """
    x_true, x_pred = _pair(x_true, x_pred)
    ok = _completed(x_pred)
    return s_len * _rms(layout.positions(x_true[ok]) - layout.positions(x_pred[ok]))


def tip_rmse(x_true, x_pred, layout: StateLayout, s_len: float = 100.0) -> float:
    """Tip position RMSE, s_len sqrt(1 / (N_test T 3) sum ||p_tip - p_tip_hat||^2).

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
        True states, physical units.
    x_pred : array (n_traj, T, n_x)
        Predicted states, physical units, NaN from a failure on.
    layout : StateLayout
        Structure of the state vector (must hold backbone positions ``p``).
    s_len : float, default=100.0
        Scale of positions (100 turns metres into centimetres).

    Returns
    -------
    float
        Position units times ``s_len`` (cm by default).
    """
    x_true, x_pred = _pair(x_true, x_pred)
    ok = _completed(x_pred)
    return s_len * _rms(layout.tip_position(x_true[ok]) - layout.tip_position(x_pred[ok]))


def project_to_so3(M) -> np.ndarray:
    """Nearest rotation (Frobenius norm) to each 3x3 matrix in M (..., 3, 3), by SVD.

    Parameters
    ----------
    M : array (..., 3, 3)
        Matrices to project.

    Returns
    -------
    array (..., 3, 3)
        Rotation matrices (orthogonal, determinant +1).
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, -1] *= d[..., None]
    return U @ Vt


def rotation_angle(R_a, R_b) -> np.ndarray:
    """Geodesic angle (rad) between rotations, 2 arcsin(||R_a - R_b||_F / (2 sqrt 2)),
    accurate also for small angles.

    Parameters
    ----------
    R_a, R_b : arrays (..., 3, 3)
        Rotation matrices; leading axes broadcast.

    Returns
    -------
    array (...)
        Angles in radians, in [0, pi].
    """
    diff = np.linalg.norm(np.asarray(R_a) - np.asarray(R_b), axis=(-2, -1))
    return 2.0 * np.arcsin(np.clip(diff / (2.0 * np.sqrt(2.0)), 0.0, 1.0))


def tip_orientation_rmse_deg(x_true, x_pred, layout: StateLayout) -> float:
    """RMS geodesic angle (degrees) between true and predicted tip rotations; predicted
    matrices are first projected onto SO(3).

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
        True states, physical units.
    x_pred : array (n_traj, T, n_x)
        Predicted states, physical units, NaN from a failure on.
    layout : StateLayout
        Structure of the state vector (must hold rotations ``R``).

    Returns
    -------
    float
        Degrees; NaN when no trajectory completed.
    """
    x_true, x_pred = _pair(x_true, x_pred)
    ok = _completed(x_pred)
    angles = rotation_angle(layout.tip_rotation(x_true[ok]), project_to_so3(layout.tip_rotation(x_pred[ok])))
    return float(np.degrees(_rms(angles)))


def backbone_error_over_time(x_true, x_pred, layout: StateLayout, s_len: float = 100.0) -> np.ndarray:
    """e_k^(i) = s_len sqrt(||p_k - p_hat_k||^2 / 3N): (n_traj, T), NaN after a failure.

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
        True states, physical units.
    x_pred : array (n_traj, T, n_x)
        Predicted states, physical units, NaN from a failure on.
    layout : StateLayout
        Structure of the state vector (must hold backbone positions ``p``).
    s_len : float, default=100.0
        Scale of positions (100 turns metres into centimetres).

    Returns
    -------
    array (n_traj, T)
        Position units times ``s_len`` (cm by default).
    """
    x_true, x_pred = _pair(x_true, x_pred)
    d = layout.positions(x_true) - layout.positions(x_pred)
    return s_len * np.sqrt(np.mean(d**2, axis=(-2, -1)))


def median_band(e) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median and 25-75 % band across trajectories (axis 0), ignoring failed (NaN) entries.

    Parameters
    ----------
    e : array (n_traj, ...)
        Errors, e.g. (n_traj, T) from :func:`backbone_error_over_time`.

    Returns
    -------
    median, q25, q75 : arrays (...)
        NaN where every trajectory is NaN.
    """
    e = np.asarray(e, dtype=float)
    if np.isnan(e).all(axis=0).any():
        out = np.full((3,) + e.shape[1:], np.nan)
        cols = ~np.isnan(e).all(axis=0)
        out[:, cols] = np.nanpercentile(e[:, cols], [50, 25, 75], axis=0)
        return out[0], out[1], out[2]
    med, q25, q75 = np.nanpercentile(e, [50, 25, 75], axis=0)
    return med, q25, q75


def error_along_arc(x_true, x_pred, layout: StateLayout, s_len: float = 100.0) -> np.ndarray:
    """Position RMSE of every sample point over completed trajectories and time: (n_points,).

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
        True states, physical units.
    x_pred : array (n_traj, T, n_x)
        Predicted states, physical units, NaN from a failure on.
    layout : StateLayout
        Structure of the state vector (must hold backbone positions ``p``).
    s_len : float, default=100.0
        Scale of positions (100 turns metres into centimetres).

    Returns
    -------
    array (n_points,)
        Position units times ``s_len``; NaN when no trajectory completed.
    """
    x_true, x_pred = _pair(x_true, x_pred)
    ok = _completed(x_pred)
    d = layout.positions(x_true[ok]) - layout.positions(x_pred[ok])
    if d.shape[0] == 0:
        return np.full(layout.n_points, np.nan)
    return s_len * np.sqrt(np.mean(d**2, axis=(0, 1, 3)))


def time_averaged_error(e) -> np.ndarray:
    """Per-trajectory time average e_bar^(i) of an (n_traj, T) error (NaN if it failed).

    Parameters
    ----------
    e : array (n_traj, T)
        Error over time, NaN after a failure.

    Returns
    -------
    array (n_traj,)
    """
    return np.mean(np.asarray(e, dtype=float), axis=1)


def shared_prefix_rmse(x_true, predictions) -> tuple[np.ndarray, np.ndarray]:
    """Paired RMSE over the common finite interval (Eq. 17).

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
    predictions : sequence of arrays (n_traj, T, n_x), one per method

    Returns
    -------
    rmse : array (n_methods, n_traj)
        RMSE of each method over k in [0, K_common(i)), all state entries, raw units.
    k_common : int array (n_traj,)
        min over methods of the first non-finite step (or T).
    """
    preds = [_pair(x_true, p)[1] for p in predictions]
    x_true = np.asarray(x_true, dtype=float)
    k_common = np.min([first_failure(p) for p in preds], axis=0)
    rmse = np.full((len(preds), x_true.shape[0]), np.nan)
    for m, p in enumerate(preds):
        for i, k in enumerate(k_common):
            rmse[m, i] = _rms(x_true[i, :k] - p[i, :k])
    return rmse, k_common


def catastrophic_rate(rmse, completed, threshold: float = 100.0) -> float:
    """Share of trials that did not complete or whose shared-prefix RMSE exceeds ``threshold``.

    Parameters
    ----------
    rmse : array (n_trials,)
        Shared-prefix RMSE per trial (:func:`shared_prefix_rmse`), raw units.
    completed : bool array (n_trials,)
        Whether each trial's rollout completed the horizon.
    threshold : float, default=100.0
        RMSE above which (or NaN) a completed trial counts as catastrophic.

    Returns
    -------
    float
        In [0, 1].
    """
    rmse = np.asarray(rmse, dtype=float)
    completed = np.asarray(completed, dtype=bool)
    return float(np.mean(~completed | ~(rmse <= threshold)))


def win_rate(rmse_a, rmse_b) -> float:
    """Share of trials where method a has the strictly lower shared-prefix RMSE.

    Parameters
    ----------
    rmse_a, rmse_b : arrays (n_trials,)
        Paired shared-prefix RMSE of methods a and b.

    Returns
    -------
    float
        In [0, 1]; NaN comparisons count as losses.
    """
    return float(np.mean(np.asarray(rmse_a) < np.asarray(rmse_b)))


def stable_subset_rmse(x_true, predictions) -> tuple[np.ndarray, int]:
    """Mean full-horizon RMSE of every method over the trajectories all methods complete.

    Returns (mean RMSE per method (n_methods,), number of such trajectories).

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
        True states, physical units.
    predictions : sequence of arrays (n_traj, T, n_x)
        Predicted states of each method, physical units.

    Returns
    -------
    rmse : array (n_methods,)
        Raw units; NaN when no trajectory is completed by all.
    n : int
        Number of trajectories every method completes.
    """
    preds = [_pair(x_true, p)[1] for p in predictions]
    x_true = np.asarray(x_true, dtype=float)
    both = np.all([_completed(p) for p in preds], axis=0)
    if not both.any():
        return np.full(len(preds), np.nan), 0
    per = np.array([np.sqrt(np.mean((x_true[both] - p[both]) ** 2, axis=(1, 2))) for p in preds])
    return per.mean(axis=1), int(both.sum())


def tip_lag(x_true, x_pred, layout: StateLayout, dt: float, max_lag: float = 1.0) -> np.ndarray:
    """Delay (s) of the predicted tip motion behind the true one, per trajectory: the shift
    0 <= k dt <= max_lag maximising the summed cross-correlation of the mean-removed tip
    coordinates, ``sum_c sum_t true_c(t) pred_c(t + k)``. NaN for failed trajectories.

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
        True states, physical units.
    x_pred : array (n_traj, T, n_x)
        Predicted states, physical units, NaN from a failure on.
    layout : StateLayout
        Structure of the state vector (must hold backbone positions ``p``).
    dt : float
        Sample period (s).
    max_lag : float, default=1.0
        Largest delay tried (s).

    Returns
    -------
    array (n_traj,)
    """
    x_true, x_pred = _pair(x_true, x_pred)
    a = layout.tip_position(x_true)
    b = layout.tip_position(x_pred)
    a = a - a.mean(axis=1, keepdims=True)
    b = b - np.nanmean(b, axis=1, keepdims=True)
    n_lags = min(int(round(max_lag / dt)), x_true.shape[1] - 2)
    lags = np.full(x_true.shape[0], np.nan)
    for i in np.flatnonzero(_completed(x_pred)):
        T = a.shape[1]
        scores = [np.sum(a[i, : T - k] * b[i, k:]) / (T - k) for k in range(n_lags + 1)]
        lags[i] = int(np.argmax(scores)) * dt
    return lags


def score_rollouts(x_true, x_pred, layout: StateLayout, std, eps: float = 1e-8, s_len: float = 100.0) -> dict:
    """The Table I figures of one predictor: state RMSE (normalised and raw), backbone, tip and
    tip-orientation RMSE (where the layout has positions / rotations) and completion rate.

    Parameters
    ----------
    x_true : array (n_traj, T, n_x)
        True states, physical units.
    x_pred : array (n_traj, T, n_x)
        Predicted states, physical units, NaN from a failure on.
    layout : StateLayout
        Structure of the state vector; decides which position / rotation figures are computed.
    std : array (n_x,)
        Per-dimension standard deviation of the valid training states, physical units.
    eps : float, default=1e-8
        Added to every standard deviation in :func:`state_rmse`.
    s_len : float, default=100.0
        Scale of positions (100 turns metres into centimetres).

    Returns
    -------
    dict
        ``state_rmse``, ``state_rmse_raw``, optionally ``backbone_rmse_cm``, ``tip_rmse_cm``,
        ``tip_orientation_rmse_deg``, and ``completion_rate``.
    """
    scores = {
        "state_rmse": state_rmse(x_true, x_pred, std, eps),
        "state_rmse_raw": state_rmse_raw(x_true, x_pred),
    }
    if layout.has("p"):
        scores["backbone_rmse_cm"] = backbone_rmse(x_true, x_pred, layout, s_len)
        scores["tip_rmse_cm"] = tip_rmse(x_true, x_pred, layout, s_len)
    if layout.has("R"):
        scores["tip_orientation_rmse_deg"] = tip_orientation_rmse_deg(x_true, x_pred, layout)
    scores["completion_rate"] = completion_rate(x_pred)
    return scores
