"""N4SID subspace identification (Van Overschee & De Moor, Automatica 30(1), 1994), multi-experiment.

The model is identified on z-scored coordinates with the **output equal to the (varying part of
the) normalised state**, ``y_k = z_k``, and no feedthrough:

    s_{k+1} = A s_k + B v_k + c,        y_k = C s_k + e,

with a latent state ``s`` of order ``n <= n_y`` (default ``n = n_y``, the number of varying state
dimensions). ``D = 0`` because ``u_k`` only acts from sample k to k + 1 in the toolkit's
transitions ``(x_k, u_k, x_{k+1})``; the offsets ``c`` and ``e`` make the model exact for an
affine system, which a linear plant ``x+ = A x + B u`` becomes after z-scoring (the means move).

**Initialisation from x0.** The OOD protocol gives only the initial state, so the rollout starts
from the least-squares state estimate ``s_0 = C^+ (z_0 - e)`` and then carries the latent state,
``z_k = C s_k + e``. With ``C`` of full column rank (``n <= n_y``; for ``n = n_y`` ``C`` is square)
``C^+ C = I``, so this equals iterating the affine map of the normalised state

    z_{k+1} = C A C^+ (z_k - e) + C B v_k + C c + e,

which is what :meth:`N4SID.step` evaluates (latent factors applied in turn). The rollout does
not re-project every step: when ``C`` is ill-conditioned (high orders on data that are not a
low-order linear system; cond(C) ~ 1e11 on the quick arm data at full order) the product
``C A C^+`` formed in floating point can have spurious unstable eigenvalues although ``A`` is
stable. A Kalman warm-up on a measured prefix is not used: the protocol has no prefix.

**State-space form** (:class:`~anchortools.core.capabilities.CasadiForm`). The internal state is
the latent ``s`` (``n_z = order``): :meth:`N4SID.encode` is the rollout's initialisation
``C^+ (z - e)`` of a measured state (the past is unused), :meth:`N4SID.casadi_step` the latent
map ``A s + B v + c`` with ``v`` the normalised physical input, :meth:`N4SID.casadi_output` the
physical state (varying dimensions from ``C s + e``, constant ones their training value).
Iterating them reproduces :meth:`N4SID.rollout` from its second sample on (its first sample is
the measured ``x0`` itself, the output of ``encode(x0)`` its projection onto the range of ``C``).
In closed loop, re-encoding each new measurement restarts the latent state from it, as the
open-loop protocol does at ``x0``.

**No history.** N4SID takes no ``history`` parameter (unlike DMDc, EDMDc, SINDYc and the MLP,
:mod:`anchortools.models.baselines._embedding`): it is itself a latent-state model, whose state
``s`` carries the past; a delay embedding would only re-derive what the order already gives.

**Algorithm.** :mod:`anchortools.models.subspace` (the toolkit's one multi-experiment subspace
routine, shared with :class:`~anchortools.models.latent.LatentAnchoredPredictor`): block Hankel
matrices per trajectory, the oblique projection, the state sequence from its SVD, ``[A B c]``
from the within-trajectory state pairs and ``[C e]`` from the outputs on ``[X_i; 1]``, without
feedthrough. Noise-free data of an affine plant whose state is the output, with persistently
exciting inputs, are recovered exactly.

**Why not nfoursid.** ``nfoursid`` 1.0.2 (tested, works on numpy 2) identifies from a single
record. Concatenating the training trajectories makes Hankel columns straddle the joins, which
biases the model: on a 2-state linear plant with five 80-sample trajectories it recovered
``(A, B)`` only to ~1e-2 (5e-16 from one long record). It also fits a feedthrough ``D`` and has
no offset. This compact implementation has none of those limits and needs no extra package.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from sklearn.utils.validation import check_is_fitted

from anchortools.core._validation import Interval, Optional
from anchortools.core.rollouts import rollout_map
from anchortools.models.baselines._normalised import NormalisedStatePredictor
from anchortools.models.baselines.lifted import spectral_radius
from anchortools.models.subspace import choose_block_rows, fit_output_equation, fit_state_equation, state_sequence

__all__ = ["N4SID"]


class N4SID(NormalisedStatePredictor):
    """N4SID state-space model of the normalised state, rolled out from x0 (see the module docstring).

    Parameters
    ----------
    order : int, optional
        Latent state order ``n``, ``1 <= n <= n_y`` (n_y = number of varying state dimensions).
        None (default): ``n = n_y``, a full-order model with an invertible ``C``.
    block_rows : int or None, default 1
        Block rows ``i >= 1`` of the Hankel matrices (past and future horizon, samples; every
        trajectory needs ``T >= 2 i + 1``). With the full state as output ``i = 1`` already
        suffices for exact recovery of a linear plant, and it is the choice consistent with a
        rollout started from ``x0`` alone: a longer past lets the latent state encode history
        (e.g. the arm's unobserved rod nodes) that ``C^+ z_0`` cannot recover. On a validation
        split of the paper-preset arm data (24/6 training trajectories, full order) ``i = 1``
        gave a state RMSE of 0.71, ``i = 2`` 0.90, ``i = 4`` 0.74 and ``i = 6`` 7.2; larger ``i``
        suits noisy data. None: the largest ``i <= 10`` with at least 5 Hankel windows (columns)
        per regressor of the projection (``i (2 n_u + n_y)`` regressors). An explicit value
        needs at least as many windows as regressors.

    Attributes
    ----------
    A_ : array (n, n)
    B_ : array (n, n_u)
    c_ : array (n,)
        Latent dynamics ``s+ = A s + B v + c`` (normalised input v).
    C_ : array (n_y, n)
    e_ : array (n_y,)
        Output map ``z = C s + e`` onto the varying normalised state dimensions.
    C_pinv_ : array (n, n_y)
        ``C^+``, the initial-state estimator.
    singular_values_ : array
        Singular values of ``O_i`` (for choosing ``order``).
    order_, block_rows_ : int
        The values used.
    spectral_radius_ : float
        max |eig(A)|.
    n_windows_ : int
        Hankel columns used (windows of 2 i samples inside one trajectory).
    n_z_ : int
        Size of the internal (latent) state, ``order_``.
    x_scaler_, u_scaler_, varying_, n_x_, n_u_, dt_, layout_, state_std_
        See :class:`~anchortools.models.baselines._normalised.NormalisedStatePredictor`.
    """

    _fitted_attr = "C_pinv_"
    _parameter_constraints = {
        "order": Optional(Interval(1, None, "left", integer=True)),
        "block_rows": Optional(Interval(1, None, "left", integer=True)),
    }

    def __init__(self, order=None, block_rows=1):
        self.order = order
        self.block_rows = block_rows

    def _fit(self, sets, equilibria):
        owner = type(self).__name__
        order = None if self.order is None else int(self.order)
        block_rows = None if self.block_rows is None else int(self.block_rows)
        sets = self._fit_normalisation(sets)
        n_y, n_u = int(self.varying_.sum()), self.n_u_
        n = n_y if order is None else order
        if n > n_y:
            raise ValueError(f"{owner}: order={n} exceeds the {n_y} varying state dimensions; the rollout is "
                             f"initialised from x0 alone, which needs order <= n_y")
        i = choose_block_rows(owner, sets, n_y, n_u, block_rows)
        seq = state_sequence(sets, n, i)
        A, B, c = fit_state_equation(seq)
        C, _, e = fit_output_equation(seq, feedthrough=False)
        self.A_, self.B_, self.c_, self.C_, self.e_ = A, B, c, C, e
        self.singular_values_ = seq.singular_values
        self.order_, self.block_rows_, self.n_windows_ = n, i, seq.n_windows
        self.spectral_radius_ = spectral_radius(A)
        self.C_pinv_ = np.linalg.pinv(C)

    # ------------------------------------------------------------------ prediction
    def _to_latent(self, z):
        return (z - self.e_) @ self.C_pinv_.T

    def _latent_step(self, s, v):
        return s @ self.A_.T + v @ self.B_.T + self.c_

    def _step_normalised(self, z, v):
        return self._latent_step(self._to_latent(z), v) @ self.C_.T + self.e_

    def _rollout(self, x0, u):
        """Carry the latent state from ``s_0 = C^+ (z_0 - e)`` (not re-projected every step)."""
        s0 = self._to_latent(self._to_normalised(x0))
        latent = rollout_map(self._latent_step, s0, self.u_scaler_.transform(u))
        out = self._to_physical(latent @ self.C_.T + self.e_)
        out[:, 0] = x0
        failed = np.logical_or.accumulate(~np.isfinite(out).all(axis=2), axis=1)
        out[failed] = np.nan
        return out

    # ------------------------------------------------------------------ state-space form (CasadiForm)
    @property
    def n_z_(self) -> int:
        """Size of the internal state: the latent order."""
        check_is_fitted(self, self._fitted_attr)
        return self.order_

    def casadi_step(self, z, u):
        """The next latent state ``A s + B v + c`` (``v``: the normalised input).

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_z x 1)
            Latent state s.
        u : casadi.SX or casadi.MX (n_u x 1)
            Input, physical units.

        Returns
        -------
        casadi expression (n_z x 1)
        """
        check_is_fitted(self, self._fitted_attr)
        return ca.mtimes(ca.DM(self.A_), z) + ca.mtimes(ca.DM(self.B_), self._casadi_input(u)) + ca.DM(self.c_)

    def casadi_output(self, z):
        """The physical state of a latent state: ``C s + e`` unscaled, constant dimensions at
        their training value.

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_z x 1)
            Latent state s.

        Returns
        -------
        casadi expression (n_x x 1), physical units
        """
        check_is_fitted(self, self._fitted_attr)
        return self._casadi_to_physical(ca.mtimes(ca.DM(self.C_), z) + ca.DM(self.e_))

    def encode(self, x, past=None) -> np.ndarray:
        """The latent state of measured states, ``C^+ (z - e)`` (the rollout's initialisation).

        Parameters
        ----------
        x : array (m, n_x)
            Measured states, physical units.
        past : tuple or None
            Unused: the estimate uses the newest measurement only.

        Returns
        -------
        array (m, n_z)
        """
        check_is_fitted(self, self._fitted_attr)
        with np.errstate(all="ignore"):
            return self._to_latent(self._to_normalised(np.array(x, dtype=float, ndmin=2)))

    # ------------------------------------------------------------------ saved arrays (SavesArrays)
    def get_arrays(self) -> dict:
        """The fit as named arrays: the normalisation, the latent model ``latent/{A, B, c, C,
        e, C_pinv}`` and the identification figures ``fit/{singular_values, block_rows,
        n_windows}``."""
        check_is_fitted(self, self._fitted_attr)
        return {**self._normalisation_arrays(),
                "latent/A": self.A_, "latent/B": self.B_, "latent/c": self.c_, "latent/C": self.C_,
                "latent/e": self.e_, "latent/C_pinv": self.C_pinv_,
                "fit/singular_values": self.singular_values_, "fit/block_rows": np.array(self.block_rows_),
                "fit/n_windows": np.array(self.n_windows_)}

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """Shapes of :meth:`get_arrays` from the JSON parameters: ``order`` fixes the latent size
        (None: it is the number n_y of varying state dimensions, free), n_y and the number of
        singular values are free.

        Parameters
        ----------
        params : dict
            JSON parameters (``order``: an integer or null).
        n_x, n_u : int
            State and input sizes.

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``.
        """
        order = params.get("order")
        if order is not None and not (isinstance(order, int) and not isinstance(order, bool) and order >= 1):
            raise ValueError(f"N4SID: order must be an integer >= 1 or null, got {order!r}")
        n = order  # None: n = n_y, the free size of the latent/* arrays
        return {**cls._normalisation_shapes(n_x, n_u),
                "latent/A": (n, n, "f"), "latent/B": (n, n_u, "f"), "latent/c": (n, "f"), "latent/C": (None, n, "f"),
                "latent/e": (None, "f"), "latent/C_pinv": (n, None, "f"),
                "fit/singular_values": (None, "f"), "fit/block_rows": ("i",), "fit/n_windows": ("i",)}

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
        n, c_shape = int(np.shape(arrays["latent/A"])[0]), np.shape(arrays["latent/C"])
        if c_shape != (n_y, n) or (self.order is None and n != n_y) or n > n_y:
            raise ValueError(f"arrays 'latent/*': a latent model of order {n} with output C {c_shape} does not fit "
                             f"the {n_y} varying state dimensions of 'state/varying' (order={self.order!r})")
        # A, B and C column-major, as the fit's least-squares solutions are, so that every product
        # rounds as in the fitted model (bit-identical rollouts)
        self.A_, self.B_, self.C_ = (np.asfortranarray(arrays[f"latent/{k}"], dtype=float) for k in "ABC")
        self.c_, self.e_ = np.asarray(arrays["latent/c"], dtype=float), np.asarray(arrays["latent/e"], dtype=float)
        self.singular_values_ = np.asarray(arrays["fit/singular_values"], dtype=float)
        self.order_, self.block_rows_, self.n_windows_ = n, int(arrays["fit/block_rows"]), int(arrays["fit/n_windows"])
        self.spectral_radius_ = spectral_radius(self.A_)
        self.C_pinv_ = np.asarray(arrays["latent/C_pinv"], dtype=float)
        return self
