"""Multi-experiment subspace identification (N4SID; Van Overschee & De Moor, Automatica 30(1), 1994).

One routine for every latent-state model of the toolkit: :class:`~anchortools.models.baselines.N4SID`
(outputs the normalised state, no feedthrough) and
:class:`~anchortools.models.latent.LatentAnchoredPredictor` (outputs the anchored residual, with
feedthrough). The model is

    s_{k+1} = A s_k + B u_k + c,        y_k = C s_k + D u_k + e,

identified from several records ``(y, u)`` (arrays (n_traj, T, n_y) and (n_traj, T, n_u)).

**Algorithm.** Block Hankel matrices with ``i`` block rows are built *per trajectory* and their
columns concatenated, so no column straddles two trajectories. The oblique projection
``O_i = Y_f /_{U_f} W_p`` (``W_p = [U_p; Y_p]``; least squares on row-centred data, the offsets
``c`` and ``e`` being left to the final regressions) gives, from its SVD ``U_1 S_1 V_1^T``
truncated to the order, the extended observability matrix ``Gamma_i = U_1 S_1^{1/2}`` and the
state sequence ``X_i = Gamma_i^+ O_i = S_1^{1/2} V_1^T`` (:func:`state_sequence`). ``Y_f``
holds ``y_i .. y_{2i-1}`` and ``U_f`` ``u_i .. u_{2i-1}``, so a feedthrough is projected out with
the future inputs. Consecutive columns of one trajectory are consecutive times, so ``[A B c]``
follows by least squares from the within-trajectory pairs ``(X_i[:, k], u, X_i[:, k+1])``
(:func:`fit_state_equation`) and ``[C D e]`` (or ``[C e]`` without feedthrough) from ``Y_{i|i}``
on ``[X_i; U_{i|i}; 1]`` (:func:`fit_output_equation`): one state sequence, as nfoursid does for a
single record, rather than a second projection for ``X_{i+1}``. Noise-free data of an affine
system of order ``n``, with persistently exciting inputs, are recovered exactly (up to a change
of the latent coordinates).

**Block rows.** ``i`` is the past and future horizon (samples; every trajectory needs
``T >= 2 i + 1``), and the projection regresses on ``i (2 n_u + n_y)`` rows, so it needs at least
as many Hankel windows (:func:`choose_block_rows`; automatic: the largest ``i <= 10`` with at
least 5 windows per regressor).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MAX_AUTO_BLOCK_ROWS", "WINDOWS_PER_REGRESSOR", "StateSequence", "choose_block_rows", "fit_output_equation",
           "fit_state_equation", "lstsq", "n_regressors", "n_windows", "state_sequence"]

#: Upper end of the automatic choice of block rows.
MAX_AUTO_BLOCK_ROWS = 10
#: The automatic choice keeps at least this many Hankel windows per projection regressor.
WINDOWS_PER_REGRESSOR = 5


def _hankel(w: np.ndarray, start: int, rows: int, cols: int) -> np.ndarray:
    """Block Hankel matrix of w (T, d) with block rows w[start + r : start + r + cols].T, r < rows."""
    return np.vstack([w[start + r: start + r + cols].T for r in range(rows)]) if rows else np.zeros((0, cols))


def lstsq(regressors: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Minimum-norm least-squares coefficients L with ``targets ~ L @ regressors`` (rows = channels).

    Parameters
    ----------
    regressors : array (p, N)
        One regressor per row, one sample per column.
    targets : array (q, N)

    Returns
    -------
    array (q, p)
    """
    return np.linalg.lstsq(regressors.T, targets.T, rcond=None)[0].T


def _oblique(y_future, w_past, u_future):
    """Oblique projection of the rows of y_future onto w_past along u_future (all row-centred)."""
    coef = lstsq(np.vstack([w_past, u_future]), y_future)
    return coef[:, : w_past.shape[0]] @ w_past


def n_regressors(i: int, n_y: int, n_u: int) -> int:
    """Rows of the projection regressor ``[U_p; Y_p; U_f]`` with ``i`` block rows.

    Parameters
    ----------
    i : int
        Block rows.
    n_y, n_u : int
        Output and input sizes.

    Returns
    -------
    int
    """
    return i * (2 * n_u + n_y)


def n_windows(sets, i: int) -> int:
    """Hankel windows (columns) of ``2 i`` samples inside one trajectory, over every record.

    Parameters
    ----------
    sets : list of (y (n_traj, T, n_y), u (n_traj, T, n_u))
        The records, grouped in sets of equal length.
    i : int
        Block rows.

    Returns
    -------
    int
    """
    return sum(y.shape[0] * (y.shape[1] - 2 * i + 1) for y, _ in sets)


def choose_block_rows(owner: str, sets, n_y: int, n_u: int, block_rows: int | None) -> int:
    """The block rows: ``block_rows`` checked against the data, or the automatic choice (None).

    Parameters
    ----------
    owner : str
        Estimator name for the messages.
    sets : list of (y (n_traj, T, n_y), u (n_traj, T, n_u))
        The records.
    n_y, n_u : int
        Output and input sizes.
    block_rows : int or None
        ``i >= 1``, or None: the largest ``i <= MAX_AUTO_BLOCK_ROWS`` with ``T >= 2 i + 1`` and at
        least ``WINDOWS_PER_REGRESSOR`` windows per regressor.

    Returns
    -------
    int
        ValueError (naming ``owner``) when the data are too short or too few.
    """
    t_min = min(y.shape[1] for y, _ in sets)
    if block_rows is None:
        ok = [i for i in range(1, MAX_AUTO_BLOCK_ROWS + 1)
              if 2 * i + 1 <= t_min and n_windows(sets, i) >= WINDOWS_PER_REGRESSOR * n_regressors(i, n_y, n_u)]
        if not ok:
            need = WINDOWS_PER_REGRESSOR * n_regressors(1, n_y, n_u)
            raise ValueError(f"{owner}: too little data: even block_rows=1 needs trajectories of >= 3 samples "
                             f"and >= {need} Hankel windows (have T_min={t_min}, {n_windows(sets, 1)} windows)")
        return ok[-1]
    i = int(block_rows)
    if 2 * i + 1 > t_min:
        raise ValueError(f"{owner}: block_rows={i} needs trajectories of >= {2 * i + 1} samples, the "
                         f"shortest has {t_min}")
    if n_windows(sets, i) < n_regressors(i, n_y, n_u):
        raise ValueError(f"{owner}: block_rows={i} needs >= {n_regressors(i, n_y, n_u)} Hankel windows, "
                         f"the data give {n_windows(sets, i)}; use fewer block rows or more data")
    return i


@dataclass(frozen=True)
class StateSequence:
    """The estimated state sequence of the Hankel windows and the samples it explains.

    Parameters
    ----------
    states : array (n, N)
        ``X_i``: the latent state at sample ``i`` of every window (N windows).
    inputs : array (n_u, N)
        ``u`` at that sample (not centred).
    outputs : array (n_y, N)
        ``y`` at that sample (not centred).
    consecutive : bool array (N,)
        True where window ``k + 1`` is the next window of the same trajectory.
    singular_values : array
        Singular values of ``O_i`` (for choosing the order).
    block_rows : int
    """

    states: np.ndarray
    inputs: np.ndarray
    outputs: np.ndarray
    consecutive: np.ndarray
    singular_values: np.ndarray
    block_rows: int

    @property
    def n_windows(self) -> int:
        """Hankel columns used."""
        return int(self.states.shape[1])


def state_sequence(sets, order: int, block_rows: int, output_map=None) -> StateSequence:
    """The state sequence of order ``order`` from the oblique projection (module docstring).

    Parameters
    ----------
    sets : list of (y (n_traj, T, n_y), u (n_traj, T, n_u))
        The records (checked by :func:`choose_block_rows`).
    order : int
        Latent order ``n``, at most the ``i n_y`` rows of ``O_i``.
    block_rows : int
        ``i``.
    output_map : array (q, n_y), optional
        Project the outputs onto q combinations ``y @ output_map.T`` (e.g. their principal
        directions) in the Hankel matrices, so that many correlated outputs do not swamp the
        projection's regression; the returned ``outputs`` stay the full ``y``.

    Returns
    -------
    StateSequence
    """
    i = int(block_rows)
    names = ("up", "uf", "yp", "yf", "uii", "yii")
    blocks = {k: [] for k in names}
    same_traj = []  # column k and k + 1 are consecutive windows of one trajectory
    for y, u in sets:
        cols = y.shape[1] - 2 * i + 1
        for yt, ut in zip(y, u):
            yq = yt if output_map is None else yt @ np.asarray(output_map).T
            for key, w, start, rows in (("up", ut, 0, i), ("uf", ut, i, i), ("yp", yq, 0, i),
                                        ("yf", yq, i, i), ("uii", ut, i, 1), ("yii", yt, i, 1)):
                blocks[key].append(_hankel(w, start, rows, cols))
            same_traj.append(np.r_[np.ones(cols - 1, bool), False])
    H = {k: np.hstack(parts) for k, parts in blocks.items()}
    same_traj = np.concatenate(same_traj)
    u_ii, y_ii = H["uii"], H["yii"]
    # Oblique projection on row-centred data: the offsets are left to the final regressions.
    H = {k: h - h.mean(axis=1, keepdims=True) for k, h in H.items()}
    O_i = _oblique(H["yf"], np.vstack([H["up"], H["yp"]]), H["uf"])
    _, s, Vt = np.linalg.svd(O_i, full_matrices=False)
    n = int(order)
    if n > s.size:
        raise ValueError(f"order={n} exceeds the {s.size} rows of the projection (block_rows={i} x outputs)")
    X = np.sqrt(s[:n])[:, None] * Vt[:n]       # = Gamma_i^+ O_i with Gamma_i = U_1 S_1^(1/2)
    return StateSequence(X, u_ii, y_ii, same_traj, s, i)


def fit_state_equation(seq: StateSequence, A: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[A B c]`` by least squares on the within-trajectory pairs of the state sequence; with
    ``A`` given, ``[B c]`` of ``X_{k+1} - A X_k`` (e.g. after a spectral projection of A).

    Parameters
    ----------
    seq : StateSequence
    A : array (n, n), optional
        A fixed state matrix.

    Returns
    -------
    A : array (n, n)
    B : array (n, n_u)
    c : array (n,)
    """
    X, u_ii = seq.states, seq.inputs
    n, n_u = X.shape[0], u_ii.shape[0]
    ones = np.ones((1, X.shape[1]))
    k = np.flatnonzero(seq.consecutive)
    if A is None:
        ABc = lstsq(np.vstack([X[:, k], u_ii[:, k], ones[:, k]]), X[:, k + 1])
        return ABc[:, :n], ABc[:, n:n + n_u], ABc[:, -1]
    Bc = lstsq(np.vstack([u_ii[:, k], ones[:, k]]), X[:, k + 1] - A @ X[:, k])
    return np.asarray(A), Bc[:, :n_u], Bc[:, -1]


def fit_output_equation(seq: StateSequence, feedthrough: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[C D e]`` (or ``[C e]`` with ``D = 0`` without feedthrough) by least squares of the
    outputs on the state sequence.

    Parameters
    ----------
    seq : StateSequence
    feedthrough : bool
        Fit ``D``.

    Returns
    -------
    C : array (n_y, n)
    D : array (n_y, n_u)
    e : array (n_y,)
    """
    X = seq.states
    n = X.shape[0]
    ones = np.ones((1, X.shape[1]))
    if not feedthrough:
        Ce = lstsq(np.vstack([X, ones]), seq.outputs)
        return Ce[:, :n], np.zeros((Ce.shape[0], seq.inputs.shape[0])), Ce[:, -1]
    CDe = lstsq(np.vstack([X, seq.inputs, ones]), seq.outputs)
    return CDe[:, :n], CDe[:, n:-1], CDe[:, -1]
