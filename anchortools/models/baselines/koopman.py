"""Koopman baselines of Bruder, Bombara & Wood (IJRR 2025): physics prior, data-driven and residual.

All three live in the same lifted space ``z = [psi(x); u]`` (default ``psi`` = Hermite products of
total degree 1..3, each halved, so the first ``n_x`` features are the state) and predict with
``x_{k+1} = (K [psi(x_k); u_k])[:n_x]``, re-lifting every step.

``DirectEncodingKoopman`` (K_p)
    From a template vector field ``f(x, u)``: chain-rule time derivative of every basis function
    (``d psi_j / dt = grad psi_j . f``, ``du/dt = 0``), Galerkin projection of the generator onto
    the basis with the weight ``exp(-|x|^2)`` on the state (the input is unweighted), integrals by
    plain Monte Carlo over a box ``X x U``, and ``K_p = expm(G dt)``. ``gram="diagonal"`` uses only
    the diagonal of the Gram matrix (assumes an orthogonal basis, as [17] does); ``gram="full"`` is
    the proper weighted least-squares projection.
``EDMDKoopman`` (K_d)
    Least squares (pinv, or ridge) of ``beta_k = [psi(x_{k+1}); u_k]`` on ``alpha_k = [psi(x_k); u_k]``.
``ResidualKoopman`` (K_c = K_p + gamma K_r)
    ``mode="faithful"`` as [17]'s method: ``K_r = K_d90 - K_p`` with ``K_d90`` fitted on the first
    90 % of the pairs (time order), ``gamma`` in closed form on the last 10 %, clipped to [0, 1].
    ``mode="paper_described"`` as the HYBRID paper describes it: ``K_r`` by ridge regression of the
    lifted residual targets ``beta - K_p alpha`` on ``alpha``, ``gamma >= 0`` from a grid by the
    one-step validation RMSE of the state.

``EDMDKoopman`` takes a ``history`` (delay EDMD on the embedded state, see its docstring);
``DirectEncodingKoopman`` and ``ResidualKoopman`` are memoryless: the template's vector field, and
so the prior's lifted space, is that of the state.

The hyper-parameters follow scikit-learn conventions (stored as given, validated in ``fit``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.linalg import expm
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.utils.validation import check_is_fitted

from fmu_models.layout import StateLayout

from anchortools.core.threads import single_threaded
from anchortools.core._validation import AnyOf, Callable, InstanceOf, Interval, Optional, Options, Sequence
from anchortools.core.estimator import check_fit_data
from anchortools.models.features import ConcatLift, HermiteLift, IdentityLift, QuadraticLift, make_lift
from anchortools.models.baselines._embedding import HISTORY_CONSTRAINT, embedded_size, embedded_size_of, set_delay_rows
from anchortools.models.baselines.lifted import LIFT_CONSTRAINT, LiftedLinearPredictor, fit_state_lift, spectral_radius
from anchortools.models.baselines.snapshots import snapshot_pairs, time_ordered_split

__all__ = ["DirectEncodingKoopman", "EDMDKoopman", "ResidualKoopman", "DEFAULT_GAMMA_GRID", "edmd_operator"]

#: gamma grid of the ``paper_described`` mode: 0, 0.05, ..., 1, 1.5, 2.
DEFAULT_GAMMA_GRID = tuple(np.round(np.arange(0, 21) * 0.05, 10).tolist()) + (1.5, 2.0)


# ---------------------------------------------------------------------------- small helpers
def _lift_degree(lift) -> int:
    """Polynomial degree of a (fitted) lift; direct encoding needs it for exact derivatives."""
    if isinstance(lift, ConcatLift):
        return max(_lift_degree(part) for part in lift.lifts_)
    if isinstance(lift, IdentityLift):
        return 1
    if isinstance(lift, (HermiteLift, QuadraticLift)):
        return int(lift.degree)
    raise ValueError(f"direct encoding needs a polynomial lift (IdentityLift, QuadraticLift, HermiteLift or a "
                     f"concatenation of them) to differentiate it exactly; got {type(lift).__name__}")


def _central_weights(r: int) -> np.ndarray:
    """Weights w_k, k = -r..r, with sum_k w_k g(k) = g'(0) exactly for polynomials of degree <= 2r."""
    k = np.arange(-r, r + 1, dtype=float)
    V = np.vander(k, 2 * r + 1, increasing=True).T  # V[j, i] = k_i ** j
    rhs = np.zeros(2 * r + 1)
    rhs[1] = 1.0
    return np.linalg.solve(V, rhs)


def lift_time_derivative(lift, x, v, degree: int) -> np.ndarray:
    """Chain-rule derivative ``grad psi(x) . v`` of a polynomial lift, row by row.

    ``psi(x + e v)`` is a polynomial of degree <= ``degree`` in ``e``, so a central stencil with
    ``2 r + 1 >= degree + 1`` points gives its derivative at ``e = 0`` exactly up to rounding. The
    step is scaled per row to move the state by about 0.5 units per stencil point.

    Parameters
    ----------
    lift : fitted Lift
        The state lift psi.
    x, v : arrays (N, n_x)
        Points and directions (here ``v = f(x, u)``).
    degree : int
        Polynomial degree of the lift.

    Returns
    -------
    array (N, d_psi)
    """
    r = max(1, (int(degree) + 1) // 2)
    w = _central_weights(r)
    vmax = np.max(np.abs(v), axis=1, keepdims=True)
    h = np.where(vmax > 0, 0.5 / np.where(vmax > 0, vmax, 1.0), 1.0)
    acc = 0.0
    for k, wk in zip(range(-r, r + 1), w):
        if k == 0:
            continue
        acc = acc + wk * lift.transform(x + (k * h) * v)
    return acc / h


def _as_vector_field(vector_field, params, owner):
    """Numpy callable ``f(x (N, n_x), u (N, n_u)) -> (N, n_x)`` and the (n_x, n_u) it implies, if
    known; ``vector_field`` is a callable (checked by the parameter constraints)."""
    if isinstance(vector_field, ca.Function):
        if vector_field.n_in() not in (2, 3) or vector_field.n_out() < 1:
            raise ValueError(f"{owner}: a CasADi vector field must be rhs(x, u[, params]) -> xdot, "
                             f"got {vector_field.n_in()} inputs")
        if vector_field.n_in() == 3:
            if params is None:
                raise ValueError(f"{owner}: the CasADi vector field takes params; pass vector_field_params")
            p = np.asarray(params, dtype=float).reshape(-1)
            if p.size != vector_field.size1_in(2) or not np.isfinite(p).all():
                raise ValueError(f"{owner}: vector_field_params must be {vector_field.size1_in(2)} finite numbers, "
                                 f"got {params!r}")
            args = (ca.DM(p),)
        else:
            args = ()
        F = vector_field

        def f(x, u):
            return np.asarray(F(x.T, u.T, *args)).reshape(F.size1_out(0), -1).T

        return f, (F.size1_in(0), F.size1_in(1))
    if params is not None:
        raise ValueError(f"{owner}: vector_field_params is only for a CasADi Function vector field")
    return vector_field, None


def _box(owner, name, box, n):
    try:
        lo, hi = box
        lo = np.broadcast_to(np.asarray(lo, dtype=float), (n,)).copy()
        hi = np.broadcast_to(np.asarray(hi, dtype=float), (n,)).copy()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{owner}: {name} must be (low, high) with scalars or arrays of length {n}, "
                         f"got {box!r}") from exc
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or np.any(hi <= lo):
        raise ValueError(f"{owner}: {name} needs finite bounds with low < high, got {box!r}")
    return lo, hi


def edmd_operator(alpha, beta, ridge: float = 0.0) -> np.ndarray:
    """Operator K (column convention, ``beta_k ~ K alpha_k``) by least squares.

    Parameters
    ----------
    alpha, beta : arrays (N, d)
        Lifted snapshot pairs as rows.
    ridge : float
        0: minimum-norm least squares (pinv). > 0: ridge with penalty ``ridge * N`` on the
        coefficients of the max-abs-scaled regressors (scale-free across features).

    Returns
    -------
    K : array (d, d)
    """
    if ridge == 0:
        sol, *_ = np.linalg.lstsq(alpha, beta, rcond=None)
        return sol.T
    s = np.max(np.abs(alpha), axis=0)
    s[s == 0] = 1.0
    A = alpha / s
    gram = A.T @ A + ridge * A.shape[0] * np.eye(A.shape[1])
    sol = np.linalg.solve(gram, A.T @ beta) / s[:, None]
    return sol.T


# ---------------------------------------------------------------------------- K_p
class DirectEncodingKoopman(LiftedLinearPredictor):
    """Physics-prior Koopman operator K_p by direct encoding of a template vector field.

    Parameters
    ----------
    vector_field : callable or casadi.Function
        Template ``f(x, u) -> xdot`` vectorised over rows (x (N, n_x), u (N, n_u) -> (N, n_x)), or a
        CasADi Function ``rhs(x, u, params) -> xdot`` such as a plant's ``rhs_function()``.
    vector_field_params : array-like, optional
        The parameter vector for a CasADi ``rhs`` (e.g. ``template_plant.param_vector()``).
    lift : Lift, default HermiteLift(3)
        Polynomial state lift whose first n_x features are the state.
    state_box : (low, high)
        Monte Carlo box of the state (scalars or length-n_x arrays). Default (-2.5, 2.5), [17]'s VdP box.
    input_box : (low, high)
        Monte Carlo box of the input. Default (0, 1).
    n_samples : int, default 10_000
        Monte Carlo sample count.
    weight : {"hermite", "uniform"}, default "hermite"
        Weight of the inner product on the state: ``exp(-|x|^2)`` or 1.
    gram : {"diagonal", "full"}, default "diagonal"
        Projection with only the Gram diagonal ([17]) or the full Gram matrix.
    dt : float, optional
        Sample period (s). Taken from the trajectories passed to ``fit`` when None.
    random_state : int, default 0
        Seed of the Monte Carlo samples.
    chunk_size : int, default 100_000
        Samples processed at once (memory bound).

    Attributes
    ----------
    koopman_ : array (d, d)
        K_p = expm(generator_ dt), column convention, d = n_psi + n_u.
    generator_ : array (d, d)
        Projected generator G (its u rows are zero).
    spectral_radius_ : float
        max |eig(K_p)|.
    lift_ : Lift
        The fitted state lift.
    n_x_, n_u_, dt_, layout_, state_std_
        See :class:`anchortools.core.estimator.Predictor`; without trajectories ``dt_`` is ``dt``,
        ``layout_`` flat and ``state_std_`` None.
    """

    def __init__(self, vector_field, vector_field_params=None, lift=None, state_box=(-2.5, 2.5),
                 input_box=(0.0, 1.0), n_samples=10_000, weight="hermite", gram="diagonal", dt=None,
                 random_state=0, chunk_size=100_000):
        self.vector_field = vector_field
        self.vector_field_params = vector_field_params
        self.lift = lift
        self.state_box = state_box
        self.input_box = input_box
        self.n_samples = n_samples
        self.weight = weight
        self.gram = gram
        self.dt = dt
        self.random_state = random_state
        self.chunk_size = chunk_size

    _parameter_constraints = {
        "vector_field": Callable(),
        "lift": LIFT_CONSTRAINT,
        "n_samples": Interval(1, None, "left", integer=True),
        "weight": Options(("hermite", "uniform")),
        "gram": Options(("diagonal", "full")),
        "dt": Optional(Interval(0, None, "neither")),
        "random_state": Optional(Interval(0, None, "left", integer=True)),
        "chunk_size": Interval(1, None, "left", integer=True),
    }

    @single_threaded
    def fit(self, trajectories=None, equilibria=None):
        """Build K_p. Data are used only for (n_x, n_u, dt); they are optional when ``dt`` is set
        and the sizes follow from a CasADi vector field or array-valued boxes.

        Parameters
        ----------
        trajectories : Trajectories or list of Trajectories, optional
            Training trajectories; without them the model has no ``state_std_`` and cannot
            :meth:`score`, and ``layout_`` is flat.
        equilibria : ignored
            Accepted for the common ``fit`` signature.

        Returns
        -------
        self
        """
        if trajectories is not None or equilibria is not None:
            return super().fit(trajectories, equilibria)
        owner = type(self).__name__
        self._validate_params()
        _, dims = _as_vector_field(self.vector_field, self.vector_field_params, owner)
        if self.dt is None:
            raise ValueError(f"{owner}: dt is unknown; set dt or pass trajectories")
        if dims is not None:
            n_x, n_u = dims
        else:
            lo_x, lo_u = np.atleast_1d(self.state_box[0]), np.atleast_1d(self.input_box[0])
            n_x, n_u = lo_x.size, lo_u.size
            if n_x == 1 and np.ndim(self.state_box[0]) == 0:
                raise ValueError(f"{owner}: cannot infer n_x without trajectories; pass trajectories, a CasADi "
                                 f"vector field or array-valued boxes")
        self.n_x_, self.n_u_, self.dt_ = int(n_x), int(n_u), float(self.dt)
        self.layout_, self.state_std_ = StateLayout.flat(self.n_x_), None
        self._encode()
        return self

    def _fit(self, sets, equilibria):
        owner = type(self).__name__
        _, dims = _as_vector_field(self.vector_field, self.vector_field_params, owner)
        if self.dt is not None and not np.isclose(self.dt, self.dt_, rtol=1e-12, atol=0):
            raise ValueError(f"{owner}: dt={self.dt} disagrees with the trajectories' dt={self.dt_}")
        if dims is not None and dims != (self.n_x_, self.n_u_):
            raise ValueError(f"{owner}: the vector field has (n_x, n_u) = {dims}, the data {(self.n_x_, self.n_u_)}")
        self._encode()

    def _encode(self):
        """Monte Carlo Galerkin projection of the generator for the recorded n_x_, n_u_, dt_."""
        owner = type(self).__name__
        f, _ = _as_vector_field(self.vector_field, self.vector_field_params, owner)
        n_x, n_u, dt = self.n_x_, self.n_u_, self.dt_
        xlo, xhi = _box(owner, "state_box", self.state_box, n_x)
        ulo, uhi = _box(owner, "input_box", self.input_box, n_u)
        lift = fit_state_lift(self.lift, n_x, owner)
        degree = _lift_degree(lift)
        n_psi = lift.n_output_features_
        d = n_psi + n_u

        rng = np.random.default_rng(self.random_state)
        num = np.zeros((d, d))  # num[j, i] = <zdot_j, z_i>_w
        gram = np.zeros((d, d))  # <z_i, z_j>_w
        done = 0
        while done < self.n_samples:
            n = min(self.chunk_size, self.n_samples - done)
            x = rng.uniform(xlo, xhi, (n, n_x))
            u = rng.uniform(ulo, uhi, (n, n_u))
            xdot = np.asarray(f(x, u), dtype=float)
            if xdot.shape != (n, n_x):
                raise ValueError(f"{owner}: vector_field returned shape {xdot.shape}, expected {(n, n_x)}")
            if not np.isfinite(xdot).all():
                raise ValueError(f"{owner}: vector_field is not finite everywhere in the box")
            w = np.exp(-np.sum(x**2, axis=1)) if self.weight == "hermite" else np.ones(n)
            z = np.hstack([lift.transform(x), u])
            zdot = np.hstack([lift_time_derivative(lift, x, xdot, degree), np.zeros((n, n_u))])
            zw = z * w[:, None]
            num += zdot.T @ zw
            gram += z.T @ zw
            done += n
        if self.gram == "diagonal":
            diag = np.diag(gram)
            if np.any(diag <= 0):
                raise ValueError(f"{owner}: a basis function has zero weighted norm on the box; enlarge the box")
            G = num / diag[None, :]
        else:
            G = np.linalg.solve(gram.T, num.T).T  # num @ inv(gram)
        self.lift_ = lift
        self.generator_ = G
        K = expm(G * dt)
        self.spectral_radius_ = spectral_radius(K)
        self.koopman_ = K

    def score(self, trajectories) -> dict:
        """The paper's metrics of open-loop rollouts (see :meth:`anchortools.core.estimator.Predictor.score`).

        Parameters
        ----------
        trajectories : Trajectories
            Test trajectories.

        Returns
        -------
        dict
        """
        if getattr(self, "state_std_", 0) is None:
            raise ValueError(f"{type(self).__name__}.score needs a prior fitted on trajectories (fit(trajectories)); "
                             f"this one was built from dt alone and has no training deviations state_std_")
        return super().score(trajectories)

# ---------------------------------------------------------------------------- K_d
class EDMDKoopman(LiftedLinearPredictor):
    """Data-driven Koopman operator K_d by EDMD with the input appended linearly.

    Memoryless by default (the rollout re-lifts every step, so the internal state of the CasADi
    form is the state). With ``history=h`` > 0 the lift acts on the delay-embedded state
    ``z_k = [x_k; ...; x_{k-h}; u_{k-1}; ...; u_{k-h}]`` (delay EDMD,
    :mod:`anchortools.models.baselines._embedding`): ``K`` is fitted on the pairs
    ``([psi(z_k); u_k], [psi(z_{k+1}); u_k])``, its delay rows are then set to the exact shift, and
    the rollout predicts ``x_{k+1} = K[:n_x] [psi(z_k); u_k]`` and slides the past (with
    ``IdentityLift`` this is DMDc's companion form, with ridge). Saved arrays:
    ``operator/koopman`` (d, d), ``fit/n_pairs`` and ``state/std``; the lift is saved as its
    spec among the parameters.

    Parameters
    ----------
    lift : Lift, str or dict, default "hermite"
        State lift (or its name or spec) whose first n_x features are the state (n_z with a
        history); the default is ``HermiteLift(3)`` (None means the same). ``IdentityLift()``
        gives identity EDMDc (``[A B]`` by least squares).
    ridge : float, default 0.0
        0: plain least squares (pinv), as [17]. > 0: ridge on max-abs-scaled regressors
        (see :func:`edmd_operator`).
    history : int, default 0
        Past samples h the lift sees (0: memoryless).

    Attributes
    ----------
    koopman_ : array (d, d)
        d = (features of the lift on n_z columns) + n_u.
    spectral_radius_ : float
    lift_ : Lift
        The fitted lift (of the state, or of the embedded state).
    n_pairs_ : int
        Snapshot pairs used.
    n_x_, n_u_, dt_, layout_, state_std_
        See :class:`anchortools.core.estimator.Predictor`.
    """

    def __init__(self, lift="hermite", ridge=0.0, history=0):
        self.lift = lift
        self.ridge = ridge
        self.history = history

    _parameter_constraints = {"lift": LIFT_CONSTRAINT, "ridge": Interval(0, None, "left"), "history": HISTORY_CONSTRAINT}

    def _fit(self, sets, equilibria):
        owner = type(self).__name__
        z0, u0, _, z1 = self._embedded_pairs(sets)
        self.lift_ = fit_state_lift(self.lift, z0.shape[1], owner)
        alpha, beta = _lifted_pairs(self.lift_, z0, u0, z1)
        K = set_delay_rows(edmd_operator(alpha, beta, float(self.ridge)), self.n_x_, self.n_u_, self._history,
                           self.lift_.n_output_features_)
        self.n_pairs_ = z0.shape[0]
        self.spectral_radius_ = spectral_radius(K)
        self.koopman_ = K

    # ------------------------------------------------------------------ saved arrays (SavesArrays)
    def get_arrays(self) -> dict:
        """The fit as named arrays: ``operator/koopman`` (d, d), ``fit/n_pairs`` and the
        training deviations ``state/std``."""
        return self._operator_arrays()

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """Shapes of :meth:`get_arrays`: d = (features of the lift on n_z columns) + n_u.

        Parameters
        ----------
        params : dict
            JSON parameters (``lift``: a lift spec; ``history``).
        n_x, n_u : int
            State and input sizes.

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``; ValueError for a lift that does not fit.
        """
        n_z = embedded_size_of(params, n_x, n_u)
        lift = make_lift(params.get("lift", "hermite")).fit_width(n_z)
        return cls._operator_shapes(lift.n_output_features_ + n_u, n_x)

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
            Naming the array that does not fit (or a lift that does not return the state first).
        """
        # column-major, as edmd_operator returns it, so that the products round as in the fitted model
        arrays = {**arrays, "operator/koopman": np.asfortranarray(arrays["operator/koopman"], dtype=float)}
        n_z = embedded_size(n_x, n_u, self._history)
        self._set_operator_arrays(arrays, fit_state_lift(self.lift, n_z, type(self).__name__), n_x, n_u)
        return self


def _lifted_pairs(lift, x0, u0, x1):
    with np.errstate(all="ignore"):
        alpha = np.hstack([lift.transform(x0), u0])
        beta = np.hstack([lift.transform(x1), u0])
    if not (np.isfinite(alpha).all() and np.isfinite(beta).all()):
        raise ValueError("lifted snapshots overflow (states too large for the lift)")
    return alpha, beta


# ---------------------------------------------------------------------------- K_c
class ResidualKoopman(LiftedLinearPredictor):
    """Residual Koopman model K_c = K_p + gamma K_r of Bruder, Bombara & Wood (IJRR 2025).

    Parameters
    ----------
    prior : DirectEncodingKoopman
        The physics prior. An unfitted prior is cloned and fitted on the training data; a fitted
        one is used as is. Its lift defines the lifted space of every operator here.
    mode : {"faithful", "paper_described"}, default "faithful"
        See the module docstring.
    ridge : float or sequence of float, optional
        ``paper_described`` only: ridge penalty of K_r (on max-abs-scaled regressors, see
        :func:`edmd_operator`); a sequence is searched jointly with gamma by validation RMSE.
        Default 1e-6. Must be None or 0 in ``faithful`` mode (plain least squares).
    gamma_grid : sequence of float, optional
        ``paper_described`` only: candidate gammas (>= 0), default :data:`DEFAULT_GAMMA_GRID`.
    validation_fraction : float, default 0.1
        Share of the pairs, in (0, 1), taken from the end in time order, used to fit gamma when
        no separate ``validation`` set is passed to ``fit``.

    Attributes
    ----------
    koopman_ : array (d, d)
        K_c.
    koopman_prior_, koopman_residual_ : arrays (d, d)
        K_p and K_r.
    gamma_ : float
    ridge_ : float or None
        The ridge used (paper_described).
    validation_rmse_ : dict
        ``{(ridge, gamma): one-step state RMSE}`` on the validation pairs (paper_described), or
        ``{gamma_: RMSE}`` (faithful, for information).
    prior_ : DirectEncodingKoopman
        The fitted prior (use it for "K_p alone").
    data_model_ : EDMDKoopman
        EDMD on all training pairs, fit + validation (use it for "K_d alone"); it shares this
        model's ``n_x_``, ``n_u_``, ``dt_``, ``layout_`` and ``state_std_``.
    spectral_radius_, prior_spectral_radius_ : float
        max |eig| of K_c and of K_p.
    n_fit_pairs_, n_validation_pairs_ : int
    """

    def __init__(self, prior, mode="faithful", ridge=None, gamma_grid=None, validation_fraction=0.1):
        self.prior = prior
        self.mode = mode
        self.ridge = ridge
        self.gamma_grid = gamma_grid
        self.validation_fraction = validation_fraction

    _parameter_constraints = {
        "prior": InstanceOf(DirectEncodingKoopman),
        "mode": Options(("faithful", "paper_described")),
        "ridge": Optional(AnyOf((Interval(0, None, "left"), Sequence(Interval(0, None, "left"))))),
        "gamma_grid": Optional(Sequence(Interval(0, None, "left"))),
        "validation_fraction": Interval(0, 1, "neither"),
    }

    def _ridges(self, owner):
        if self.mode == "faithful":
            if self.ridge not in (None, 0, 0.0):
                raise ValueError(f"{owner}: ridge applies to mode='paper_described' only; faithful mode uses plain "
                                 f"least squares (got ridge={self.ridge!r})")
            return [0.0]
        values = [1e-6] if self.ridge is None else (list(self.ridge) if np.ndim(self.ridge) else [self.ridge])
        return [float(v) for v in values]

    def fit(self, trajectories, equilibria=None, *, validation=None):
        """Fit K_p (if needed), K_d, K_r and gamma.

        Parameters
        ----------
        trajectories : Trajectories or list of Trajectories
            Training data.
        equilibria : ignored
            Accepted for the common ``fit`` signature.
        validation : Trajectories or list of Trajectories, optional
            Separate data for gamma. When None, the last ``validation_fraction`` of the training
            pairs (time order) is held out for gamma ([17]'s 90/10 split).

        Returns
        -------
        self
        """
        return super().fit(trajectories, equilibria, validation=validation)

    def _fit(self, sets, equilibria, *, validation=None):
        owner = type(self).__name__
        ridges = self._ridges(owner)
        gammas = None
        if self.mode == "paper_described":
            gammas = [float(g) for g in (DEFAULT_GAMMA_GRID if self.gamma_grid is None else self.gamma_grid)]
        x0, u0, x1, dt = snapshot_pairs(sets)
        n_x, n_u = self.n_x_, self.n_u_
        try:
            check_is_fitted(self.prior, "koopman_")
            prior = self.prior
        except NotFittedError:
            prior = clone(self.prior).fit(sets)
        if (prior.n_x_, prior.n_u_) != (n_x, n_u) or not np.isclose(prior.dt_, dt, rtol=1e-12):
            raise ValueError(f"{owner}: prior has (n_x, n_u, dt) = {(prior.n_x_, prior.n_u_, prior.dt_)}, "
                             f"the data {(n_x, n_u, dt)}")
        lift = prior.lift_
        alpha, beta = _lifted_pairs(lift, x0, u0, x1)
        if validation is None:
            i_fit, i_val = time_ordered_split(alpha.shape[0], self.validation_fraction)
            a_fit, b_fit, a_val, b_val = alpha[i_fit], beta[i_fit], alpha[i_val], beta[i_val]
            a_all, b_all = alpha, beta
        else:
            try:
                vsets = check_fit_data(owner, validation, None, needs_equilibria=False)
            except ValueError as exc:
                raise ValueError(f"validation data: {exc}") from None
            v = vsets[0]
            if (v.n_x, v.n_u) != (n_x, n_u) or not np.isclose(v.dt, dt, rtol=1e-12):
                raise ValueError(f"{owner}: validation data disagree with the training data on (n_x, n_u, dt)")
            vx0, vu0, vx1, _ = snapshot_pairs(vsets)
            a_fit, b_fit = alpha, beta
            a_val, b_val = _lifted_pairs(lift, vx0, vu0, vx1)
            a_all, b_all = np.vstack([alpha, a_val]), np.vstack([beta, b_val])
        Kp = prior.koopman_

        data_model = EDMDKoopman(lift=prior.lift, ridge=0.0)
        for name in ("n_x_", "n_u_", "dt_", "layout_", "state_std_"):
            setattr(data_model, name, getattr(self, name))
        data_model.lift_ = lift
        data_model.n_pairs_ = a_all.shape[0]
        data_model.koopman_ = edmd_operator(a_all, b_all, 0.0)
        data_model.spectral_radius_ = spectral_radius(data_model.koopman_)

        def val_rmse(K):
            err = a_val @ K[:n_x].T - b_val[:, :n_x]
            return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))

        if self.mode == "faithful":
            Kr = edmd_operator(a_fit, b_fit, 0.0) - Kp
            pr = a_val @ Kr.T
            target = b_val - a_val @ Kp.T
            den = float(np.sum(pr**2))
            gamma = float(np.clip(np.sum(pr * target) / den, 0.0, 1.0)) if den > 0 else 0.0
            ridge = None
            table = {gamma: val_rmse(Kp + gamma * Kr)}
        else:
            target = b_fit - a_fit @ Kp.T
            best, table = None, {}
            for r in ridges:
                Kr_r = edmd_operator(a_fit, target, r)
                for g in gammas:
                    e = val_rmse(Kp + g * Kr_r)
                    table[(r, g)] = e
                    if np.isfinite(e) and (best is None or e < best[0]):
                        best = (e, r, g, Kr_r)
            if best is None:
                raise ValueError(f"{owner}: every (ridge, gamma) candidate gave a non-finite validation RMSE")
            _, ridge, gamma, Kr = best

        self.prior_ = prior
        self.data_model_ = data_model
        self.lift_ = lift
        self.koopman_prior_ = Kp
        self.koopman_residual_ = Kr
        self.gamma_ = float(gamma)
        self.ridge_ = ridge
        self.validation_rmse_ = table
        self.prior_spectral_radius_ = prior.spectral_radius_
        self.n_fit_pairs_, self.n_validation_pairs_ = a_fit.shape[0], a_val.shape[0]
        K = Kp + self.gamma_ * Kr
        self.spectral_radius_ = spectral_radius(K)
        self.koopman_ = K

    def summary(self) -> dict:
        """JSON-ready log entry: mode, gamma, ridge, spectral radii, pair counts, prior box/samples.

        Returns
        -------
        dict
        """
        check_is_fitted(self, "koopman_")
        p = self.prior_
        return {
            "mode": self.mode,
            "gamma": self.gamma_,
            "ridge": self.ridge_,
            "spectral_radius_Kc": self.spectral_radius_,
            "spectral_radius_Kp": self.prior_spectral_radius_,
            "spectral_radius_Kd": self.data_model_.spectral_radius_,
            "n_fit_pairs": self.n_fit_pairs_,
            "n_validation_pairs": self.n_validation_pairs_,
            "prior_state_box": [np.atleast_1d(b).astype(float).tolist() for b in p.state_box],
            "prior_input_box": [np.atleast_1d(b).astype(float).tolist() for b in p.input_box],
            "prior_n_samples": int(p.n_samples),
            "prior_random_state": p.random_state,
            "prior_weight": p.weight,
            "prior_gram": p.gram,
            "lift": self.lift_.to_spec(),
        }
