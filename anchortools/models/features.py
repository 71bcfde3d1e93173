"""Feature lifts phi(z): small composable transformers used by the anchor and the residual.

Every lift acts on the input columns given by ``columns`` (all when ``None``) and follows the
scikit-learn transformer contract: ``fit(Z)`` records the input width, ``transform(Z)`` maps
(N, d_in) to (N, d_out). Lifts concatenate with ``+``::

    HermiteLift(3, columns=[0, 1]) + IdentityLift(columns=[2])   # z = [psi(x); u]

Every fitted lift also evaluates on a CasADi column vector (:meth:`Lift.casadi`), so that
exported predictors (:mod:`export`) rebuild it exactly. Besides evaluation, each lift provides what the stability certificate needs over a box
``lo <= z <= hi``: an enclosing interval of every feature (:meth:`Lift.feature_box`) and a
bound on the norm of every feature's gradient with respect to a subset of the inputs
(:meth:`Lift.gradient_bounds`). Linear lifts also expose their constant Jacobian
(``linear_map_``) so that Lipschitz constants through them are exact; a nonlinear lift with a
linear block (:class:`PrincipalLift`) exposes that block (:meth:`Lift.linear_features`).

Most lifts are fixed by their input width alone. :class:`PrincipalLift` also learns from the
data (principal directions, at ``fit(Z)``); such a lift saves its fitted arrays with
:meth:`Lift.get_arrays` and restores them with :meth:`Lift.set_arrays` after ``fit_width``.
"""

from __future__ import annotations

import itertools
from math import comb

import casadi as ca
import numpy as np
from numpy.polynomial import Polynomial
from numpy.polynomial import hermite as _herm
from sklearn.base import BaseEstimator, TransformerMixin, clone
from sklearn.utils.validation import check_is_fitted

from anchortools.core._validation import require_fitted
from anchortools.core.intervals import affine_box

__all__ = [
    "Lift",
    "IdentityLift",
    "QuadraticLift",
    "HermiteLift",
    "ConcatLift",
    "PrincipalLift",
    "make_lift",
    "lift_from_spec",
    "MAX_FEATURES",
]

#: Largest lift a user may build by accident (a degree-3 Hermite lift of 147 inputs has 551k).
MAX_FEATURES = 200_000


def _check_2d(Z, n_expected=None, owner="lift") -> np.ndarray:
    Z = np.asarray(Z, dtype=float)
    if Z.ndim != 2:
        raise ValueError(f"{owner}: expected a 2-D array (n_samples, n_features), got shape {Z.shape}")
    if n_expected is not None and Z.shape[1] != n_expected:
        raise ValueError(f"{owner}: expected {n_expected} input columns (as in fit), got {Z.shape[1]}")
    return Z


class Lift(TransformerMixin, BaseEstimator, auto_wrap_output_keys=None):
    """Base class. Subclasses define ``_fit_columns`` and ``_transform_selected``.

    ``transform`` returns plain arrays (no scikit-learn ``set_output`` wrapping): it runs at
    every rollout step, where that wrapper was a third of the residual's cost."""

    #: Registry name used in saved files.
    name: str = "lift"

    def __add__(self, other: "Lift") -> "ConcatLift":
        if not isinstance(other, Lift):
            return NotImplemented
        left = list(self.lifts) if isinstance(self, ConcatLift) else [self]
        right = list(other.lifts) if isinstance(other, ConcatLift) else [other]
        return ConcatLift(left + right)

    # ------------------------------------------------------------------ fitting
    def fit(self, Z, y=None):
        """Record the input width (``n_features_in_``) and build the basis. Returns self.

        Parameters
        ----------
        Z : array (N, d_in)
            Samples; only the width d_in is used.
        y : None
            Ignored (scikit-learn convention).

        Returns
        -------
        self
        """
        Z = _check_2d(Z, owner=type(self).__name__)
        self._fit_width(Z.shape[1])
        return self

    def fit_width(self, n_features_in: int) -> "Lift":
        """Fit from the input width alone (the basis does not depend on data values).

        Parameters
        ----------
        n_features_in : int
            Input width d_in.

        Returns
        -------
        self
        """
        self._fit_width(int(n_features_in))
        return self

    def _fit_width(self, d_in: int):
        self.n_features_in_ = d_in
        cols = np.arange(d_in) if self.columns is None else np.asarray(self.columns, dtype=int).ravel()
        if cols.size == 0:
            raise ValueError(f"{type(self).__name__}: columns must not be empty")
        if np.any(cols < 0) or np.any(cols >= d_in) or len(set(cols.tolist())) != cols.size:
            raise ValueError(
                f"{type(self).__name__}: columns must be distinct indices in [0, {d_in}), got {cols.tolist()}"
            )
        self.columns_ = cols
        self._fit_columns(cols.size)

    def transform(self, Z) -> np.ndarray:
        """The features phi(z) of every row.

        Parameters
        ----------
        Z : array (N, d_in)
            Inputs, of the width the lift was fitted to.

        Returns
        -------
        array (N, d_out)
        """
        require_fitted(self, "n_features_in_")
        Z = _check_2d(Z, self.n_features_in_, owner=type(self).__name__)
        return self._transform_selected(Z[:, self.columns_])

    def casadi(self, z):
        """The fitted lift of a CasADi column vector ``z`` (d_in x 1, SX or MX) -> (d_out x 1).

        Parameters
        ----------
        z : casadi.SX or casadi.MX (d_in x 1)
            Symbolic input.

        Returns
        -------
        casadi expression (d_out x 1)
        """
        check_is_fitted(self, "n_features_in_")
        if z.shape != (self.n_features_in_, 1):
            raise ValueError(f"{type(self).__name__}.casadi: expected a ({self.n_features_in_}, 1) vector, got {z.shape}")
        return self._casadi_selected(ca.vertcat(*[z[int(c)] for c in self.columns_]))

    # ------------------------------------------------------------------ bounds
    def feature_box(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """Intervals (flo, fhi), each (d_out,), enclosing every feature over ``lo <= z <= hi``.

        Parameters
        ----------
        lo, hi : arrays (d_in,)
            Lower and upper corners of the box of inputs z.

        Returns
        -------
        flo, fhi : arrays (d_out,)
        """
        check_is_fitted(self, "n_features_in_")
        lo, hi = self._box(lo, hi)
        return self._feature_box_selected(lo[self.columns_], hi[self.columns_])

    def gradient_bounds(self, lo, hi, mask) -> np.ndarray:
        """Upper bounds, (d_out,), of ``||d phi_j / d z_mask||_2`` over the box (``mask``: bool (d_in,)).

        Parameters
        ----------
        lo, hi : arrays (d_in,)
            Lower and upper corners of the box of inputs z.
        mask : bool array (d_in,)
            The input entries the gradient is taken with respect to.

        Returns
        -------
        array (d_out,)
        """
        check_is_fitted(self, "n_features_in_")
        lo, hi = self._box(lo, hi)
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n_features_in_,):
            raise ValueError(f"mask must have shape ({self.n_features_in_},), got {mask.shape}")
        return self._gradient_bounds_selected(lo[self.columns_], hi[self.columns_], mask[self.columns_])

    def _box(self, lo, hi):
        lo = np.broadcast_to(np.asarray(lo, dtype=float), (self.n_features_in_,))
        hi = np.broadcast_to(np.asarray(hi, dtype=float), (self.n_features_in_,))
        if np.any(hi < lo) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise ValueError("box bounds must be finite with lo <= hi")
        return lo, hi

    @property
    def linear_map_(self) -> np.ndarray | None:
        """Constant Jacobian J, (d_in, d_out), with phi(z) = z @ J, or None if the lift is nonlinear."""
        check_is_fitted(self, "n_features_in_")
        sel = self._linear_map_selected()
        if sel is None:
            return None
        J = np.zeros((self.n_features_in_, sel.shape[1]))
        J[self.columns_] = sel
        return J

    def _linear_map_selected(self):
        return None

    def linear_features(self) -> tuple[np.ndarray, np.ndarray]:
        """(idx, J): the features ``idx`` (int (m,)) that are linear in z, ``phi(z)[idx] = z @ J``
        with J (d_in, m) -- all features for a linear lift, none for a nonlinear one unless it
        has a linear block (so that a Lipschitz bound can treat that block exactly)."""
        J = self.linear_map_
        if J is None:
            return np.zeros(0, dtype=int), np.zeros((self.n_features_in_, 0))
        return np.arange(J.shape[1]), J

    # ------------------------------------------------------------------ persistence
    def array_shapes(self) -> dict[str, tuple]:
        """Shapes of the fitted arrays :meth:`get_arrays` returns (empty for lifts fixed by
        their input width); known after ``fit_width``."""
        return {}

    def get_arrays(self) -> dict:
        """The arrays learnt from data at ``fit(Z)``, by name (empty for width-only lifts)."""
        return {}

    def set_arrays(self, arrays: dict) -> "Lift":
        """Restore :meth:`get_arrays` output into a lift fitted with ``fit_width``; ValueError
        on a shape mismatch. Returns self.

        Parameters
        ----------
        arrays : dict
            Name -> array, with the names and shapes of :meth:`array_shapes`.

        Returns
        -------
        self
        """
        check_is_fitted(self, "n_features_in_")
        want = self.array_shapes()
        if set(arrays) != set(want):
            raise ValueError(f"{type(self).__name__}: expected the arrays {sorted(want)}, got {sorted(arrays)}")
        for name, shape in want.items():
            a = np.asarray(arrays[name], dtype=float)
            if a.shape != tuple(shape) or not np.isfinite(a).all():
                raise ValueError(f"{type(self).__name__}: array {name!r} must be finite of shape {tuple(shape)}, got {a.shape}")
            setattr(self, f"{name}_", a)
        return self

    def to_spec(self) -> dict:
        """JSON-ready description; :func:`lift_from_spec` rebuilds the (unfitted) lift."""
        spec = {"name": self.name}
        for key, value in self.get_params(deep=False).items():
            spec[key] = None if value is None else (list(map(int, value)) if key == "columns" else value)
        return spec


class IdentityLift(Lift):
    """phi(z) = z[columns].

    Parameters
    ----------
    columns : sequence of int, optional
        Input columns to pass through (all when None).
    """

    name = "identity"

    def __init__(self, columns=None):
        self.columns = columns

    def _fit_columns(self, d_sel):
        self.n_output_features_ = d_sel

    def _transform_selected(self, Zs):
        return Zs.copy()

    def _feature_box_selected(self, lo, hi):
        return lo.copy(), hi.copy()

    def _gradient_bounds_selected(self, lo, hi, mask):
        return mask.astype(float)

    def _linear_map_selected(self):
        return np.eye(self.n_output_features_)

    def _casadi_selected(self, zs):
        return zs


def _horner(poly: Polynomial, z):
    """A numpy polynomial evaluated on a CasADi expression by Horner's rule."""
    coefs = poly.coef
    out = ca.DM(float(coefs[-1]))
    for c in coefs[-2::-1]:
        out = out * z + float(c)
    return out


class _ProductBasis(Lift):
    """Products of univariate polynomials ``prod_c h_{a_c}(z_c)`` of total degree 1..degree.

    Features are ordered by total degree, then lexicographically in the selected columns, so
    the degree-1 features come first in column order. Each feature is stored as at most
    ``degree`` (column, power) factors; padding factors have power 0 (h_0 = 1).
    """

    #: Overall scale of each product (1 for monomials, 1/2 for Hermite).
    _scale = 1.0

    def _univariate(self, n: int) -> Polynomial:  # pragma: no cover - abstract
        raise NotImplementedError

    def _check_degree(self):
        if not isinstance(self.degree, (int, np.integer)) or isinstance(self.degree, bool) or self.degree < 1:
            raise ValueError(f"{type(self).__name__}: degree must be an integer >= 1, got {self.degree!r}")

    def _fit_columns(self, d_sel):
        self._check_degree()
        p = int(self.degree)
        n_out = comb(d_sel + p, p) - 1
        if n_out > MAX_FEATURES:
            raise ValueError(
                f"{type(self).__name__}(degree={p}) of {d_sel} inputs has {n_out} features "
                f"(> {MAX_FEATURES}); lift fewer columns with `columns=`"
            )
        cols = np.zeros((n_out, p), dtype=np.int64)
        pows = np.zeros((n_out, p), dtype=np.int64)
        row = 0
        for deg in range(1, p + 1):
            for combo in itertools.combinations_with_replacement(range(d_sel), deg):
                uniq, counts = np.unique(combo, return_counts=True)
                cols[row, : uniq.size] = uniq
                pows[row, : uniq.size] = counts
                row += 1
        self.factor_columns_, self.factor_powers_ = cols, pows
        self.n_output_features_ = n_out
        self._polys = [self._univariate(n) for n in range(p + 1)]

    def _tables(self, Zs):
        """h_n(z_c) for n = 0..degree: (N, d_sel, degree + 1)."""
        return np.stack([poly(Zs) for poly in self._polys], axis=-1)

    def _transform_selected(self, Zs):
        H = self._tables(Zs)
        out = np.full((Zs.shape[0], self.n_output_features_), self._scale)
        for t in range(int(self.degree)):
            out *= H[:, self.factor_columns_[:, t], self.factor_powers_[:, t]]
        return out

    def _ranges(self, lo, hi, derivative=False):
        """Exact [min, max] of h_n (or h_n') on [lo_c, hi_c]: arrays (d_sel, degree + 1)."""
        p = int(self.degree)
        rmin = np.empty((lo.size, p + 1))
        rmax = np.empty((lo.size, p + 1))
        for n, poly in enumerate(self._polys):
            f = poly.deriv() if derivative else poly
            crit = f.deriv().roots() if f.degree() >= 2 else np.array([])
            crit = np.real(crit[np.abs(np.imag(crit)) < 1e-12])
            for c in range(lo.size):
                pts = np.concatenate([[lo[c], hi[c]], crit[(crit > lo[c]) & (crit < hi[c])]])
                vals = f(pts)
                rmin[c, n], rmax[c, n] = vals.min(), vals.max()
        return rmin, rmax

    def _feature_box_selected(self, lo, hi):
        rmin, rmax = self._ranges(lo, hi)
        flo = np.full(self.n_output_features_, self._scale)
        fhi = flo.copy()
        for t in range(int(self.degree)):
            a = rmin[self.factor_columns_[:, t], self.factor_powers_[:, t]]
            b = rmax[self.factor_columns_[:, t], self.factor_powers_[:, t]]
            prods = np.stack([flo * a, flo * b, fhi * a, fhi * b])
            flo, fhi = prods.min(axis=0), prods.max(axis=0)
        return flo, fhi

    def _gradient_bounds_selected(self, lo, hi, mask):
        vmin, vmax = self._ranges(lo, hi)
        dmin, dmax = self._ranges(lo, hi, derivative=True)
        vabs = np.maximum(np.abs(vmin), np.abs(vmax))
        dabs = np.maximum(np.abs(dmin), np.abs(dmax))
        p = int(self.degree)
        cols, pows = self.factor_columns_, self.factor_powers_
        factor_abs = np.stack([vabs[cols[:, t], pows[:, t]] for t in range(p)], axis=1)  # (d_out, p)
        total = np.zeros(self.n_output_features_)
        for t in range(p):
            active = (pows[:, t] > 0) & mask[cols[:, t]]
            others = np.prod(np.delete(factor_abs, t, axis=1), axis=1) if p > 1 else 1.0
            g = abs(self._scale) * dabs[cols[:, t], pows[:, t]] * others
            total += np.where(active, g, 0.0) ** 2
        return np.sqrt(total)

    def _casadi_selected(self, zs):
        table = [[_horner(poly, zs[c]) for poly in self._polys] for c in range(zs.shape[0])]
        feats = []
        for cols, pows in zip(self.factor_columns_, self.factor_powers_):
            f = ca.DM(self._scale)
            for col, power in zip(cols, pows):
                if power:
                    f = f * table[col][power]
            feats.append(f)
        return ca.vertcat(*feats)

    def _linear_map_selected(self):
        if int(self.degree) == 1 and self._scale == 1.0:
            return np.eye(self.n_output_features_)
        return None


class QuadraticLift(_ProductBasis):
    """Monomials of total degree 1 and 2: ``[z_i] + [z_i z_j, i <= j]`` (no constant).

    Parameters
    ----------
    columns : sequence of int, optional
        Input columns to lift (all when None).
    """

    name = "quadratic"
    degree = 2

    def __init__(self, columns=None):
        self.columns = columns

    def _univariate(self, n):
        return Polynomial([0] * n + [1])


class HermiteLift(_ProductBasis):
    """Physicists' Hermite products ``H_a(z) / 2 = prod_c H_{a_c}(z_c) / 2`` of total degree
    1..degree, with no constant term; the degree-1 features equal the raw inputs
    (H_1(z) / 2 = z) and come first in column order (Bruder et al.'s Koopman basis).

    Parameters
    ----------
    degree : int, default=3
        Highest total degree p; the lift has C(d + p, p) - 1 features for d lifted columns.
    columns : sequence of int, optional
        Input columns to lift (all when None).
    """

    name = "hermite"
    _scale = 0.5

    def __init__(self, degree=3, columns=None):
        self.degree = degree
        self.columns = columns

    def _univariate(self, n):
        return Polynomial(_herm.herm2poly([0] * n + [1]))


class ConcatLift(Lift):
    """Concatenation ``[phi_1(z); phi_2(z); ...]`` of lifts acting on the same input.

    Parameters
    ----------
    lifts : sequence of Lift
    """

    name = "concat"

    def __init__(self, lifts=()):
        self.lifts = lifts

    @property
    def columns(self):
        return None

    def _fit_width(self, d_in):
        if not self.lifts:
            raise ValueError("ConcatLift needs at least one lift")
        self.n_features_in_ = d_in
        self.columns_ = np.arange(d_in)
        self.lifts_ = [make_lift(lift).fit_width(d_in) for lift in self.lifts]
        for lift in self.lifts_:
            if lift.array_shapes():
                raise ValueError(
                    f"ConcatLift: {type(lift).__name__} learns from data and contains the identity already; "
                    "use it alone"
                )
        self.n_output_features_ = sum(lift.n_output_features_ for lift in self.lifts_)

    def _transform_selected(self, Z):
        return np.concatenate([lift.transform(Z) for lift in self.lifts_], axis=1)

    def _feature_box_selected(self, lo, hi):
        boxes = [lift.feature_box(lo, hi) for lift in self.lifts_]
        return np.concatenate([b[0] for b in boxes]), np.concatenate([b[1] for b in boxes])

    def _gradient_bounds_selected(self, lo, hi, mask):
        return np.concatenate([lift.gradient_bounds(lo, hi, mask) for lift in self.lifts_])

    def _casadi_selected(self, z):
        return ca.vertcat(*[lift.casadi(z) for lift in self.lifts_])

    @property
    def linear_map_(self):
        check_is_fitted(self, "n_features_in_")
        maps = [lift.linear_map_ for lift in self.lifts_]
        return None if any(m is None for m in maps) else np.concatenate(maps, axis=1)

    def linear_features(self):
        check_is_fitted(self, "n_features_in_")
        idx, maps, offset = [], [], 0
        for lift in self.lifts_:
            i, J = lift.linear_features()
            idx.append(i + offset)
            maps.append(J)
            offset += lift.n_output_features_
        return np.concatenate(idx).astype(int), np.concatenate(maps, axis=1)

    def to_spec(self) -> dict:
        return {"name": self.name, "lifts": [make_lift(lift).to_spec() for lift in self.lifts]}


class PrincipalLift(Lift):
    """All inputs plus polynomial features of a few leading principal coordinates:
    ``phi(z) = [z; h((z[columns] - mean_) @ projection_)]``.

    At ``fit(Z)`` the lift takes the ``rank`` leading principal directions V of the centred
    columns ``columns`` of Z (the state block of the residual's regressors) and whitens them,
    ``projection_ = V diag(1 / sigma)`` (sigma: the standard deviations along V), so that the
    projected coordinates ``p`` have unit variance on the training rows. ``h`` is the product
    basis of total degree 2..``degree`` in p (Hermite ``H_a(p) / 2`` or monomials, as
    :class:`HermiteLift` / :class:`QuadraticLift`), without its degree-1 terms: they are linear
    in z and already in the identity block. The model thus keeps the whole linear residual and
    adds ``C(rank + degree, degree) - 1 - rank`` nonlinear features.

    Parameters
    ----------
    rank : int, default=4
        Number k of principal coordinates lifted (capped at the number of columns).
    degree : int, default=2
        Highest total degree (>= 2).
    columns : sequence of int, optional
        Input columns whose principal coordinates are lifted (the state block, e.g.
        ``range(n_x)``); all when None. The identity block always covers every input.
    basis : {"hermite", "monomial"}, default="hermite"

    Attributes
    ----------
    mean_ : array (n_columns,)
    projection_ : array (n_columns, k)
    """

    name = "principal"

    def __init__(self, rank=4, degree=2, columns=None, basis="hermite"):
        self.rank = rank
        self.degree = degree
        self.columns = columns
        self.basis = basis

    def _fit_width(self, d_in):
        super()._fit_width(d_in)
        self.columns_all_ = np.arange(d_in)

    def _fit_columns(self, d_sel):
        for key in ("rank", "degree"):
            v = getattr(self, key)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < (1 if key == "rank" else 2):
                raise ValueError(f"PrincipalLift: {key} must be an integer >= {1 if key == 'rank' else 2}, got {v!r}")
        if self.basis not in ("hermite", "monomial"):
            raise ValueError(f"PrincipalLift: basis must be 'hermite' or 'monomial', got {self.basis!r}")
        self.k_ = min(int(self.rank), d_sel)
        inner = HermiteLift(int(self.degree)) if self.basis == "hermite" else _Monomials(int(self.degree))
        self.inner_ = inner.fit_width(self.k_)
        self.n_output_features_ = self.n_features_in_ + self.inner_.n_output_features_ - self.k_

    def fit(self, Z, y=None):
        """Fit the basis and the principal directions of ``Z[:, columns]``. Returns self.

        Parameters
        ----------
        Z : array (N, d_in)
            Samples (N >= 2, finite); the state columns ``columns`` must span ``rank`` directions.
        y : None
            Ignored (scikit-learn convention).

        Returns
        -------
        self
        """
        Z = _check_2d(Z, owner=type(self).__name__)
        self._fit_width(Z.shape[1])
        S = Z[:, self.columns_]
        if S.shape[0] < 2 or not np.isfinite(S).all():
            raise ValueError("PrincipalLift: fit needs at least 2 rows of finite values")
        self.mean_ = S.mean(axis=0)
        _, sv, Vt = np.linalg.svd(S - self.mean_, full_matrices=False)
        sigma = sv[: self.k_] / np.sqrt(S.shape[0])
        if self.k_ > sv.size or sigma[-1] <= 1e-12 * max(sigma[0], 1e-300):
            ratio = 0.0 if self.k_ > sv.size else float(sigma[-1] / sigma[0])
            raise ValueError(
                f"PrincipalLift: the columns span fewer than rank={self.k_} directions on these rows numerically "
                f"(sigma_k / sigma_1 = {ratio:.1e}; rows of very different magnitude, e.g. from a diverging "
                "rollout, also do this); lower rank or bound the states"
            )
        self.projection_ = Vt[: self.k_].T / sigma
        return self

    def array_shapes(self):
        check_is_fitted(self, "n_features_in_")
        return {"mean": (self.columns_.size,), "projection": (self.columns_.size, self.k_)}

    def get_arrays(self):
        check_is_fitted(self, "projection_")
        return {"mean": self.mean_, "projection": self.projection_}

    def _coordinates_box(self, lo, hi):
        return affine_box(self.projection_, -self.mean_ @ self.projection_, lo[self.columns_], hi[self.columns_])

    # Lift hooks act on all columns (the identity block reads every input).
    def transform(self, Z):
        """``[z; h(p)]`` of every row (see the class docstring).

        Parameters
        ----------
        Z : array (N, d_in)

        Returns
        -------
        array (N, d_out)
        """
        require_fitted(self, "projection_")
        Z = _check_2d(Z, self.n_features_in_, owner=type(self).__name__)
        P = (Z[:, self.columns_] - self.mean_) @ self.projection_
        return np.hstack([Z, self.inner_.transform(P)[:, self.k_:]])

    def casadi(self, z):
        """The fitted lift of a CasADi column vector.

        Parameters
        ----------
        z : casadi.SX or casadi.MX (d_in x 1)

        Returns
        -------
        casadi expression (d_out x 1)
        """
        check_is_fitted(self, "projection_")
        if z.shape != (self.n_features_in_, 1):
            raise ValueError(f"PrincipalLift.casadi: expected a ({self.n_features_in_}, 1) vector, got {z.shape}")
        s = ca.vertcat(*[z[int(c)] for c in self.columns_])
        p = ca.mtimes(ca.DM(self.projection_).T, s - ca.DM(self.mean_))
        return ca.vertcat(z, self.inner_.casadi(p)[self.k_:])

    def feature_box(self, lo, hi):
        """Identity block: the box itself; lifted block: the product-basis intervals over the
        exact box of the projected coordinates p (an enclosure, as p's range over the box of z is
        inside it).

        Parameters
        ----------
        lo, hi : arrays (d_in,)

        Returns
        -------
        flo, fhi : arrays (d_out,)
        """
        check_is_fitted(self, "projection_")
        lo, hi = self._box(lo, hi)
        plo, phi = self._coordinates_box(lo, hi)
        flo, fhi = self.inner_.feature_box(plo, phi)
        return np.concatenate([lo, flo[self.k_:]]), np.concatenate([hi, fhi[self.k_:]])

    def gradient_bounds(self, lo, hi, mask):
        """Identity block: 1 on the masked inputs. Lifted block: ``||d h_j / d p||_2`` over the
        box of p times ``||P_mask||_2``, P the projection rows of the masked inputs (chain rule).

        Parameters
        ----------
        lo, hi : arrays (d_in,)
        mask : bool array (d_in,)

        Returns
        -------
        array (d_out,)
        """
        check_is_fitted(self, "projection_")
        lo, hi = self._box(lo, hi)
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n_features_in_,):
            raise ValueError(f"mask must have shape ({self.n_features_in_},), got {mask.shape}")
        plo, phi = self._coordinates_box(lo, hi)
        g = self.inner_.gradient_bounds(plo, phi, np.ones(self.k_, dtype=bool))[self.k_:]
        rows = mask[self.columns_]
        scale = float(np.linalg.norm(self.projection_[rows], 2)) if rows.any() else 0.0
        return np.concatenate([mask.astype(float), g * scale])

    @property
    def linear_map_(self):
        check_is_fitted(self, "n_features_in_")
        return None

    def linear_features(self):
        check_is_fitted(self, "n_features_in_")
        return np.arange(self.n_features_in_), np.eye(self.n_features_in_)


class _Monomials(_ProductBasis):
    """Monomials of total degree 1..degree (internal: :class:`PrincipalLift`'s monomial basis)."""

    name = "monomials"

    def __init__(self, degree=2, columns=None):
        self.degree = degree
        self.columns = columns

    def _univariate(self, n):
        return Polynomial([0] * n + [1])


_LIFTS = {cls.name: cls for cls in (IdentityLift, QuadraticLift, HermiteLift, PrincipalLift)}


def lift_from_spec(spec: dict) -> Lift:
    """Rebuild an unfitted lift from :meth:`Lift.to_spec` output.

    Parameters
    ----------
    spec : dict
        ``{"name": ..., **constructor parameters}``; a ``"concat"`` spec holds ``"lifts"``, a
        list of specs.

    Returns
    -------
    Lift
        Unfitted.
    """
    if not isinstance(spec, dict) or "name" not in spec:
        raise ValueError(f"not a lift description: {spec!r}")
    kwargs = {k: v for k, v in spec.items() if k != "name"}
    if spec["name"] == ConcatLift.name:
        return ConcatLift([lift_from_spec(s) for s in kwargs.get("lifts", [])])
    if spec["name"] not in _LIFTS:
        raise ValueError(f"unknown lift {spec['name']!r}; known lifts: {sorted(_LIFTS) + ['concat']}")
    try:
        return _LIFTS[spec["name"]](**kwargs)
    except TypeError as exc:
        raise ValueError(f"bad parameters for lift {spec['name']!r}: {exc}") from exc


def make_lift(lift) -> Lift:
    """An unfitted copy of ``lift``, given as a Lift, a name (``"identity"``, ``"quadratic"``,
    ``"hermite"``) or a spec dict.

    Parameters
    ----------
    lift : Lift, str or dict
        A lift (cloned), a registry name or a :meth:`Lift.to_spec` dict.

    Returns
    -------
    Lift
        Unfitted.
    """
    if isinstance(lift, Lift):
        return clone(lift)
    if isinstance(lift, str):
        return lift_from_spec({"name": lift})
    if isinstance(lift, dict):
        return lift_from_spec(lift)
    raise ValueError(f"a lift must be a Lift, a name or a spec dict, got {type(lift).__name__}")
