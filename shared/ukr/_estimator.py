"""The :class:`UKR` estimator, a scikit-learn transformer."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

import numpy as np
from scipy.optimize import minimize
from sklearn.base import (
    BaseEstimator,
    ClassNamePrefixFeaturesOutMixin,
    TransformerMixin,
    _fit_context,
)
from sklearn.exceptions import NotFittedError as _SklearnNotFittedError
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_array, check_is_fitted, validate_data

from . import _serialise
from ._blas import limit_blas_threads
from ._exceptions import NotFittedError
from ._mapping import _Mapping
from ._objective import DEFAULT_PERIODIC_WIDTH, _Embedding, _Problem, wrap_periodic
from ._penalties import constancy_penalty, order_penalty
from ._validation import (
    DIMS,
    DTYPE,
    INITS,
    KERNEL,
    LEAVE_OUT,
    ORDER_KIND,
    PERIODIC,
    PERIODIC_WIDTH,
    check_dims,
    check_periodic,
    check_periodic_width,
    check_sequence_ids,
)

__all__ = ["UKR"]

_WIDTH_GRID = np.geomspace(0.01, 0.5, 16)  # periodic widths (fractions of the period) searched
_N_SCALES = 24  # latent scale factors searched for a PCA / random initialisation


@dataclass(frozen=True)
class _Settings:
    """Hyper-parameters resolved against the latent dimension ``q``."""

    q: int
    periodic: dict[int, float]
    order_dims: tuple[int, ...]
    constancy_dims: tuple[int, ...]
    fixed_dims: tuple[int, ...]


class _FitProblem:
    """Total fit objective ``R_cv(X) + lambda_order E_order + lambda_constancy E_constancy``."""

    def __init__(self, problem: _Problem, ids, settings: _Settings, est: UKR):
        self.problem = problem
        self.ids = ids
        self.s = settings
        self.lambda_order = float(est.lambda_order)
        self.lambda_constancy = float(est.lambda_constancy)
        self.order_kind = est.order_kind

    def _penalties(self, X: np.ndarray):
        if self.lambda_order > 0 and self.s.order_dims:
            v, g = order_penalty(
                X, self.ids, dims=self.s.order_dims, periodic=self.s.periodic, kind=self.order_kind
            )
            yield self.lambda_order * v, self.lambda_order * g
        if self.lambda_constancy > 0 and self.s.constancy_dims:
            v, g = constancy_penalty(X, self.ids, dims=self.s.constancy_dims)
            yield self.lambda_constancy * v, self.lambda_constancy * g

    def __call__(self, X: np.ndarray) -> tuple[float, np.ndarray]:
        value, grad = self.problem(X)
        for v, g in self._penalties(X):
            value += v
            grad += g
        return value, grad

    def values(self, X: np.ndarray) -> tuple[float, float]:
        """``(total objective, cross-validation error alone)`` without gradients."""
        cv = self.problem(X, with_gradient=False)
        return cv + sum(v for v, _ in self._penalties(X)), cv


def _is_plain_matrix(X: Any, n_cols: int) -> bool:
    """Whether ``X`` is a finite float64 ndarray of shape ``(n >= 1, n_cols)``.

    Such an input passes scikit-learn's ``check_array`` / ``validate_data(reset=False)``
    unchanged, so ``transform`` and ``inverse_transform`` skip them for it: with
    scikit-learn 1.9 they cost about 300 us per call on this project's machine (most of
    it in dataframe detection), as much as projecting one posture, which the controller
    does every step.  Every other input goes through scikit-learn's validation.
    """
    return (
        type(X) is np.ndarray
        and X.dtype == np.float64
        and X.ndim == 2
        and X.shape[0] >= 1
        and X.shape[1] == n_cols
        and bool(np.isfinite(X).all())
    )


class UKR(ClassNamePrefixFeaturesOutMixin, TransformerMixin, BaseEstimator):
    """Unsupervised Kernel Regression manifold (Steffen, Haschke and Ritter, IROS 2008).

    Learns latent positions ``X_`` for the observed samples by minimising the
    leave-K-out cross-validated reconstruction error of the Nadaraya-Watson mapping
    ``f(x) = sum_i y_i K(x - x_i) / sum_j K(x - x_j)`` (Eqs. (2)-(4) of the paper), with
    L-BFGS on the exact analytic gradient (:func:`shared.ukr.objective`).

    A scikit-learn transformer: ``transform`` projects samples into the latent space,
    ``inverse_transform`` is the manifold mapping ``f``, ``score`` the held-out
    reconstruction error, so the estimator can be cloned, put in a ``Pipeline`` and
    tuned by ``GridSearchCV``.  Names: scikit-learn's input ``X`` (n_samples,
    n_features) holds the observed samples, which the paper and the fitted attributes
    call ``Y`` (``Y_``); the latent positions are the paper's ``X`` (``X0``, ``X_``).

    Bandwidth and regularisation.  The kernel bandwidth is fixed at 1 in latent units.
    On a regular (non-periodic) latent dimension, scaling the latent positions is the
    same as changing the bandwidth, so *the latent scale is the regulariser*: spreading
    the points apart means less smoothing, pulling them together more.  Leave-K-out
    cross-validation makes both extremes expensive (without it, ``K = 0``, the error is
    minimised by collapsing the bandwidth), so the optimiser settles the scale itself.
    The initial scale matters because the objective is not convex: a given ``X0``
    (``init="given"``) is used as is, and a PCA/random initialisation is rescaled by the
    factor (from a logarithmic grid) that minimises the cross-validation error.  Fixed
    dimensions keep the scale the caller gave them (e.g. a radius dimension in units
    chosen to set its smoothing).

    Periodic dimensions.  ``periodic={d: T}`` puts dimension ``d`` on a circle of period
    ``T``: the squared-distance term becomes ``(2 / s_p^2) (1 - cos(2 pi (x_i - x_j) / T))``
    (so ``x`` and ``x + T`` coincide, closing the 100% -> 0% jump of a cyclic movement).
    The period fixes the scale, so the latent scale cannot regularise this dimension;
    its width is the hyper-parameter ``s_p = 2 pi w``, with ``w`` (``periodic_width``)
    the kernel width as a fraction of the period: for small differences the term is
    ``((x_i - x_j) / (w T))^2``, i.e. a Gaussian of standard deviation ``w T``.  With
    ``periodic_width=None``, ``w`` is chosen at the start of ``fit`` from a logarithmic
    grid on ``[0.01, 0.5]`` as the value minimising the cross-validation error of the
    initial latent positions (one periodic dimension at a time), then kept fixed; the
    value used is ``periodic_width_``.

    Parameters
    ----------
    n_components : int, default=None
        Latent dimension ``q``; ``None`` takes it from ``X0`` with ``init="given"``,
        else 2.
    kernel : {"gaussian", "quartic"}, default="gaussian"
        ``exp(-d/2)`` or ``(1 - d)^2`` on ``d < 1`` (finite support), ``d`` the squared
        latent distance.
    leave_out : int, default=1
        ``K`` of the leave-K-out estimator: the reconstruction of a sample excludes the
        samples of the same sequence whose position differs by less than ``K``
        (1: leave-one-out, 0: nothing excluded).
    periodic : dict of {int: float}, default=None
        Periodic latent dimensions and their periods, e.g. ``{0: 1.0}`` for a time
        dimension on which 0% and 100% coincide.
    periodic_width : float, dict of {int: float} or None, default=None
        Width ``w`` of the periodic dimensions as a fraction of the period (see above);
        ``None``: chosen by cross-validation at the start of ``fit``.
    lambda_order : float, default=0.0
        Weight of :func:`shared.ukr.order_penalty` on ``order_dims`` (chronological order
        within each sequence).
    lambda_constancy : float, default=0.0
        Weight of :func:`shared.ukr.constancy_penalty` on ``constancy_dims`` (constant
        parameter within each sequence).  Penalties are sums over samples while the
        reconstruction error is a mean, so useful weights scale like ``1 / N``.
    order_dims : sequence of int, default=None
        Latent dimensions that advance with time; ``None`` means ``(0,)``.
    constancy_dims : sequence of int, default=None
        Latent dimensions constant within a sequence; ``None`` means all dimensions not
        in ``order_dims``.  Must not be periodic.
    order_kind : {"one_sided", "uniform"}, default="one_sided"
        Penalise backward steps only, or every deviation from the sequence's mean step.
    fixed_dims : sequence of int, default=()
        Latent dimensions kept at their ``X0`` values during ``fit`` (L-BFGS optimises
        only the other coordinates), e.g. a radius dimension tied to the known radius of
        each sequence.  Requires ``init="given"``.
    init : {"pca", "random", "given"}, default="pca"
        Initial latent positions: principal components of the samples (a periodic
        dimension takes the angle of two components) or random positions, whitened,
        then rescaled by the best factor of a grid (see above); or ``"given"``: the
        keyword argument ``X0`` of ``fit``, used at its scale.
    max_iter : int, default=200
        Maximum number of L-BFGS iterations; 0 keeps the initial positions (with
        ``init="given"``: builds a model from given latent positions without training,
        as in the paper's manual construction).
    tol : float, default=1e-7
        L-BFGS stops when the relative decrease of the objective, normalised by its
        initial value, falls below ``tol``.
    dtype : {"float64", "float32"}, default="float64"
        Precision of the ``N x N`` work arrays during ``fit``; inputs, fitted
        attributes and outputs are always float64.
    random_state : int, numpy.random.RandomState, numpy.random.Generator or None, \
default=None
        Seed for ``init="random"`` (the only random step); an int seeds
        ``numpy.random.default_rng``.
    blas_threads : int or None, default=1
        OpenBLAS threads used inside ``fit``, ``transform``, ``inverse_transform`` and
        ``score`` (restored afterwards; process-wide while a call runs, see
        :func:`shared.ukr.limit_blas_threads`).  On this project's shared 2-core machine
        two threads were several times slower than one whenever other processes were
        busy (``bench/bench_ukr.py`` reports both).  ``None`` leaves BLAS alone.

    Attributes
    ----------
    X_ : ndarray of shape (n_samples, n_components)
        Fitted latent positions (periodic coordinates in ``[0, period)``).
    Y_ : ndarray of shape (n_samples, n_features)
        Training samples (a copy of ``X`` as float64).
    sequence_ids_ : ndarray of shape (n_samples,) or None
        Sequence label of each training sample.
    n_features_in_ : int
        ``D``.
    feature_names_in_ : ndarray of shape (n_features_in_,)
        Column names, only when ``fit`` was given a DataFrame with string column names
        (not stored by :meth:`to_dict`).
    n_components_ : int
        ``q``.
    latent_min_, latent_max_ : ndarray of shape (n_components,)
        Latent extent (``0`` and the period on periodic dimensions); ``transform`` is
        bounded to it.
    periodic_width_ : dict of {int: float}
        Width ``w`` used for each periodic dimension.
    n_iter_ : int
        L-BFGS iterations run.
    objective_ : float
        Final value of the minimised objective (including penalties).
    cv_error_ : float
        Final leave-K-out reconstruction error ``R(X_)`` alone.
    objective_history_ : ndarray of shape (n_iter_ + 1,)
        Objective at the start and after each iteration.

    See Also
    --------
    shared.ukr.objective : the reconstruction error and its gradient.
    shared.ukr.load : read a model written by :meth:`save`.
    sklearn.manifold.Isomap : another non-linear embedding with ``transform``.

    References
    ----------
    J. Steffen, R. Haschke, H. Ritter, "Towards Dextrous Manipulation Using Manipulation
    Manifolds", IROS 2008.  S. Klanke, H. Ritter, "Variants of Unsupervised Kernel
    Regression: General Cost Functions", Neurocomputing 2007.

    Examples
    --------
    >>> import numpy as np
    >>> from shared.ukr import UKR
    >>> rng = np.random.default_rng(0)
    >>> t = np.sort(rng.uniform(0, 3, 80))
    >>> Y = np.column_stack([np.cos(t), np.sin(t), t]) + 0.01 * rng.normal(size=(80, 3))
    >>> model = UKR(n_components=1, init="given").fit(Y, X0=4 * t[:, None])
    >>> model.X_.shape
    (80, 1)
    >>> Y_hat = model.inverse_transform(model.X_)
    >>> bool(np.sqrt(((Y_hat - Y) ** 2).sum(1)).mean() < 0.05)
    True
    >>> x, residual = model.transform(Y[10:11], return_residuals=True)
    >>> x.shape, bool(residual[0] < 0.05)
    ((1, 1), True)
    >>> bool(-model.score(Y) < 1e-3)  # mean squared reconstruction error per coordinate
    True
    """

    _parameter_constraints: dict[str, list[Any]] = {
        "n_components": [Interval(Integral, 1, None, closed="left"), None],
        "kernel": KERNEL,
        "leave_out": LEAVE_OUT,
        "periodic": PERIODIC,
        "periodic_width": PERIODIC_WIDTH,
        "lambda_order": [Interval(Real, 0, None, closed="left")],
        "lambda_constancy": [Interval(Real, 0, None, closed="left")],
        "order_dims": [*DIMS, None],
        "constancy_dims": [*DIMS, None],
        "order_kind": ORDER_KIND,
        "fixed_dims": DIMS,
        "init": [StrOptions(set(INITS))],
        "max_iter": [Interval(Integral, 0, None, closed="left")],
        "tol": [Interval(Real, 0, None, closed="neither")],
        "dtype": DTYPE,
        "random_state": ["random_state", np.random.Generator],
        "blas_threads": [Interval(Integral, 1, None, closed="left"), None],
    }

    def __init__(
        self,
        *,
        n_components: int | None = None,
        kernel: str = "gaussian",
        leave_out: int = 1,
        periodic: dict[int, float] | None = None,
        periodic_width: float | dict[int, float] | None = None,
        lambda_order: float = 0.0,
        lambda_constancy: float = 0.0,
        order_dims: tuple[int, ...] | None = None,
        constancy_dims: tuple[int, ...] | None = None,
        order_kind: str = "one_sided",
        fixed_dims: tuple[int, ...] = (),
        init: str = "pca",
        max_iter: int = 200,
        tol: float = 1e-7,
        dtype: str = "float64",
        random_state: int | np.random.RandomState | np.random.Generator | None = None,
        blas_threads: int | None = 1,
    ):
        self.n_components = n_components
        self.kernel = kernel
        self.leave_out = leave_out
        self.periodic = periodic
        self.periodic_width = periodic_width
        self.lambda_order = lambda_order
        self.lambda_constancy = lambda_constancy
        self.order_dims = order_dims
        self.constancy_dims = constancy_dims
        self.order_kind = order_kind
        self.fixed_dims = fixed_dims
        self.init = init
        self.max_iter = max_iter
        self.tol = tol
        self.dtype = dtype
        self.random_state = random_state
        self.blas_threads = blas_threads

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()  # a transformer (TransformerMixin)
        # A latent-variable model: unsupervised, y is ignored (neither regressor nor
        # classifier); the model is its training data and latents, so it must be fitted.
        tags.target_tags.required = False
        tags.requires_fit = True
        # fit is a deterministic function of (X, X0, sequence_ids, parameters); the only
        # random step, init="random", draws from random_state.
        tags.non_deterministic = False
        # Dense 2-D float data; NaN and infinity are rejected.
        tags.input_tags.two_d_array = True
        tags.input_tags.sparse = False
        tags.input_tags.allow_nan = False
        # Inputs are converted to float64, outputs are float64 whatever came in.
        tags.transformer_tags.preserves_dtype = ["float64"]
        return tags

    # -- fit ---------------------------------------------------------------------------------
    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X, y=None, *, X0=None, sequence_ids=None) -> UKR:
        """Optimise the latent positions of the samples ``X``.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Observed samples (e.g. hand postures), rows in chronological order within
            each sequence.
        y : None
            Ignored (unsupervised); present for scikit-learn's API.
        X0 : array-like of shape (n_samples, n_components), default=None
            Initial latent positions, used at their given scale; required with
            ``init="given"`` and refused with any other ``init``.
        sequence_ids : array-like of shape (n_samples,), default=None
            Integer sequence label of each sample (leave-K-out masks and penalties act
            within sequences); ``None`` means one single sequence.  As a per-sample fit
            parameter it is sliced by scikit-learn's cross-validation, like ``X0``.

        Returns
        -------
        self : UKR
            The fitted estimator.
        """
        with limit_blas_threads(self.blas_threads):
            return self._fit(X, X0, sequence_ids)

    def _fit(self, X, X0, sequence_ids) -> UKR:
        Y = validate_data(self, X, dtype=np.float64, copy=True, ensure_min_samples=2)
        n, _ = Y.shape
        ids = check_sequence_ids(sequence_ids, n)
        if self.init == "given":
            if X0 is None:
                raise ValueError(
                    "init='given' requires the keyword argument X0 of fit (initial latent "
                    "positions, shape (n_samples, n_components))"
                )
            X0 = check_array(X0, dtype=np.float64, copy=True, input_name="X0")
            if X0.shape[0] != n:
                raise ValueError(f"X0 must have {n} rows (one per sample of X), got {X0.shape}")
        elif X0 is not None:
            raise ValueError(
                f"X0 was passed to fit but init={self.init!r}; X0 is used only with "
                "init='given' (set init='given' or drop X0)"
            )
        settings = self._resolve_settings(X0)
        if settings.fixed_dims and self.init != "given":
            raise ValueError(
                f"fixed_dims={settings.fixed_dims} requires init='given' (X0 holds the values "
                f"to keep fixed), got init={self.init!r}"
            )
        widths = check_periodic_width(self.periodic_width, settings.periodic)

        def make_problem(dtype) -> _Problem:
            return _Problem(
                Y,
                kernel=self.kernel,
                leave_out=int(self.leave_out),
                sequence_ids=ids,
                embedding=self._embedding(settings, widths),
                dtype=dtype,
            )

        problem = make_problem(np.dtype(self.dtype))
        if X0 is None:
            X = self._initial_latent(Y, settings, problem)
        else:
            X = wrap_periodic(X0, settings.periodic)
        widths = self._search_widths(X, settings, problem, widths)
        problem.set_embedding(self._embedding(settings, widths))
        X, n_iter, history = self._optimise(_FitProblem(problem, ids, settings, self), X, settings)
        wrap_periodic(X, settings.periodic)
        if problem.dtype != np.float64:  # report the final values in full precision
            problem = make_problem(np.float64)
        final, cv_error = _FitProblem(problem, ids, settings, self).values(X)
        self._set_fitted(
            X=X,
            Y=Y,
            sequence_ids=ids,
            periodic_width=widths,
            n_iter=n_iter,
            objective=final,
            cv_error=cv_error,
            history=np.asarray(history, dtype=np.float64),
        )
        return self

    def fit_transform(self, X, y=None, *, X0=None, sequence_ids=None) -> np.ndarray:
        """Fit, then project ``X``: the same as ``fit(X, ...).transform(X)``.

        The projections are those every other sample gets from :meth:`transform`, so a
        downstream step of a ``Pipeline`` sees the same kind of features at fit and at
        predict time.  They are close to, but not the same as, the fitted latent
        positions ``X_``, which minimise the leave-K-out error (each sample
        reconstructed *without* itself) while ``transform`` minimises ``||x - f(z)||``
        with the full mapping; use ``X_`` for the fitted positions themselves.

        Parameters are those of :meth:`fit`.

        Returns
        -------
        X_new : ndarray of shape (n_samples, n_components)
            Latent points.
        """
        return self.fit(X, X0=X0, sequence_ids=sequence_ids).transform(X)

    def _resolve_settings(self, X0: np.ndarray | None) -> _Settings:
        if X0 is not None:
            q = X0.shape[1]
            if self.n_components is not None and self.n_components != q:
                raise ValueError(
                    f"n_components={self.n_components} does not match X0 with {q} column(s)"
                )
        else:
            q = 2 if self.n_components is None else int(self.n_components)
        periodic = check_periodic(self.periodic, q)
        order_dims = (
            (0,) if self.order_dims is None else check_dims(self.order_dims, "order_dims", q)
        )
        if self.constancy_dims is None:
            constancy_dims = tuple(a for a in range(q) if a not in order_dims)
        else:
            constancy_dims = check_dims(self.constancy_dims, "constancy_dims", q)
        if self.lambda_constancy > 0 and set(constancy_dims) & set(periodic):
            raise ValueError(
                f"constancy_dims {constancy_dims} must not include periodic dimensions "
                f"{sorted(periodic)}"
            )
        fixed_dims = check_dims(self.fixed_dims, "fixed_dims", q)
        return _Settings(q, periodic, order_dims, constancy_dims, fixed_dims)

    @staticmethod
    def _embedding(settings: _Settings, widths: dict[int, float | None]) -> _Embedding:
        resolved = {d: (DEFAULT_PERIODIC_WIDTH if w is None else w) for d, w in widths.items()}
        return _Embedding(settings.q, settings.periodic, resolved)

    def _random_generator(self):
        if isinstance(self.random_state, np.random.Generator | np.random.RandomState):
            return self.random_state
        return np.random.default_rng(self.random_state)

    def _initial_latent(self, Y, settings: _Settings, problem: _Problem) -> np.ndarray:
        """Whitened PCA (or random) positions, rescaled by the best factor of a grid."""
        n = Y.shape[0]
        q, periodic = settings.q, settings.periodic
        regular = [a for a in range(q) if a not in periodic]
        X = np.empty((n, q))
        if self.init == "pca":
            needed = len(regular) + 2 * len(periodic)
            Yc = Y - Y.mean(axis=0)
            U, S, _ = np.linalg.svd(Yc, full_matrices=False)
            floor = 1e-12 * S[0] if S.size else 0.0
            if needed > len(S) or S[needed - 1] <= floor:
                rank = int(np.count_nonzero(floor < S))
                raise ValueError(
                    f"init='pca' needs {needed} non-degenerate principal components of X "
                    f"({len(regular)} regular + 2 per periodic dimension), but X with "
                    f"{Y.shape[1]} feature(s) (shape {Y.shape}) has {rank}; use "
                    "init='random', or init='given' with X0"
                )
            scores = U[:, :needed] * math.sqrt(n)  # whitened principal components
            k = 0
            for d in sorted(periodic):
                angle = np.arctan2(scores[:, k + 1], scores[:, k])
                X[:, d] = angle / (2.0 * math.pi) * periodic[d]
                k += 2
            X[:, regular] = scores[:, k:]
        else:
            rng = self._random_generator()
            X[:, regular] = rng.normal(size=(n, len(regular)))
            for d in periodic:
                X[:, d] = rng.uniform(0.0, periodic[d], size=n)
        wrap_periodic(X, periodic)
        if regular:
            factors = np.geomspace(0.1, 10.0 * n ** (1.0 / len(regular)), _N_SCALES)
            errors = []
            for c in factors:
                Xc = X.copy()
                Xc[:, regular] *= c
                errors.append(problem(Xc, with_gradient=False))
            X[:, regular] *= factors[int(np.argmin(errors))]
        return X

    def _search_widths(self, X, settings: _Settings, problem: _Problem, widths) -> dict[int, float]:
        """Choose each unset periodic width by cross-validation at the positions ``X``."""
        resolved = {d: (DEFAULT_PERIODIC_WIDTH if w is None else w) for d, w in widths.items()}
        for d in sorted(d for d, w in widths.items() if w is None):
            errors = []
            for w in _WIDTH_GRID:
                trial = {**resolved, d: float(w)}
                problem.set_embedding(_Embedding(settings.q, settings.periodic, trial))
                errors.append(problem(X, with_gradient=False))
            resolved[d] = float(_WIDTH_GRID[int(np.argmin(errors))])
        return resolved

    def _optimise(self, total: _FitProblem, X0: np.ndarray, settings: _Settings):
        free = np.ones(X0.shape, dtype=bool)
        free[:, list(settings.fixed_dims)] = False
        value0, _ = total.values(X0)
        history = [value0]
        if self.max_iter == 0 or not free.any():
            return X0, 0, history
        scale = 1.0 / value0 if value0 > 0 else 1.0
        template = X0.copy()

        def fun(v: np.ndarray) -> tuple[float, np.ndarray]:
            template[free] = v
            value, grad = total(template)
            return value * scale, grad[free] * scale

        def callback(intermediate_result) -> None:
            history.append(float(intermediate_result.fun) / scale)

        res = minimize(
            fun,
            X0[free],
            jac=True,
            method="L-BFGS-B",
            callback=callback,
            options={"maxiter": int(self.max_iter), "ftol": float(self.tol), "gtol": 1e-12},
        )
        X = X0.copy()
        X[free] = res.x
        return X, int(res.nit), history

    # -- fitted state --------------------------------------------------------------------------
    def _set_fitted(
        self, *, X, Y, sequence_ids, periodic_width, n_iter, objective, cv_error, history
    ):
        q = X.shape[1]
        periodic = check_periodic(self.periodic, q)
        self._fitted_params = copy.deepcopy(self.get_params(deep=False))  # what to_dict() stores
        lo, hi = X.min(axis=0), X.max(axis=0)
        for d, period in periodic.items():
            lo[d], hi[d] = 0.0, period
        self.X_ = X
        self.Y_ = Y
        self.sequence_ids_ = sequence_ids
        self.n_features_in_ = Y.shape[1]
        self.n_components_ = q
        self.latent_min_ = lo
        self.latent_max_ = hi
        self.periodic_width_ = {int(d): float(w) for d, w in periodic_width.items()}
        self.n_iter_ = int(n_iter)
        self.objective_ = float(objective)
        self.cv_error_ = float(cv_error)
        self.objective_history_ = history
        self._mapping = _Mapping(
            X,
            Y,
            kernel=self.kernel,
            embedding=_Embedding(q, periodic, self.periodic_width_),
            latent_min=lo,
            latent_max=hi,
        )

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "_mapping")

    def _fitted_mapping(self) -> _Mapping:
        """The fitted mapping, or :class:`shared.ukr.NotFittedError` (scikit-learn's message)."""
        try:
            check_is_fitted(self)
        except _SklearnNotFittedError as exc:
            raise NotFittedError(str(exc)) from None
        return self._mapping

    @property
    def _n_features_out(self) -> int:
        """Output width for ``get_feature_names_out`` (``ukr0``, ``ukr1``, ...)."""
        return self.n_components_

    def get_feature_names_out(self, input_features=None) -> np.ndarray:
        """Names of the latent dimensions: ``ukr0``, ``ukr1``, ...

        Parameters
        ----------
        input_features : array-like of str or None, default=None
            Only checked against ``feature_names_in_`` / ``n_features_in_``.

        Returns
        -------
        feature_names_out : ndarray of str objects of shape (n_components_,)
        """
        self._fitted_mapping()  # shared.ukr.NotFittedError before fit
        return super().get_feature_names_out(input_features)

    # -- mapping -------------------------------------------------------------------------------
    def inverse_transform(self, X) -> np.ndarray:
        """The manifold mapping ``f(x)`` of Eq. (2) (no leave-out) for latent points.

        Parameters
        ----------
        X : array-like of shape (n_points, n_components)
            Latent points; periodic coordinates may take any value.  Outside the latent
            extent the mapping is evaluated as is (Nadaraya-Watson extrapolates towards
            the nearest training samples).

        Returns
        -------
        X_original : ndarray of shape (n_points, n_features)
            Points of the manifold in the sample space.
        """
        mapping = self._fitted_mapping()
        if not _is_plain_matrix(X, self.n_components_):
            X = check_array(X, dtype=np.float64, input_name="X")
        if X.shape[1] != self.n_components_:
            raise ValueError(
                f"X has {X.shape[1]} latent dimension(s), but {type(self).__name__} is "
                f"expecting {self.n_components_} (n_components_) as input"
            )
        with limit_blas_threads(self.blas_threads):
            return mapping.predict(X)

    def _project(self, X) -> tuple[np.ndarray, np.ndarray]:
        mapping = self._fitted_mapping()
        if _is_plain_matrix(X, self.n_features_in_) and not hasattr(self, "feature_names_in_"):
            Y = X  # what validate_data(reset=False) would return, without its overhead
        else:
            Y = validate_data(self, X, dtype=np.float64, reset=False)
        with limit_blas_threads(self.blas_threads):
            return mapping.project(Y)

    def transform(self, X, *, return_residuals: bool = False):
        """Project samples into the latent space: ``x* = argmin_x ||y - f(x)||^2``.

        Each sample starts at the latent position of its best training reconstruction
        ``argmin_i ||y - f(x_i)||`` and is refined by trust-region Newton steps with
        the exact Hessian, bounded to ``[latent_min_, latent_max_]`` on regular
        dimensions (periodic coordinates are returned in ``[0, period)``).  Samples are
        projected independently; a batch of one row takes a faster scalar path.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Samples (e.g. postures); one sample is a ``(1, n_features)`` array.
        return_residuals : bool, default=False
            Also return the residuals.

        Returns
        -------
        X_new : ndarray of shape (n_samples, n_components)
            Latent points.
        residuals : ndarray of shape (n_samples,)
            Only if ``return_residuals``: the Euclidean norm ``||y - f(x*)||`` (in the
            units of ``X``, e.g. radians of joint angle), not divided by ``D``.
        """
        latent, residuals = self._project(X)
        return (latent, residuals) if return_residuals else latent

    def score(self, X, y=None) -> float:
        """Negative mean squared reconstruction error of ``X`` through the manifold.

        Every sample is projected (:meth:`transform`) and mapped back
        (:meth:`inverse_transform`): the score is
        ``-(1 / (n D)) sum_n ||x_n - f(transform(x_n))||^2``, the error per coordinate
        in squared units of ``X``.  Higher is better (0 is a perfect reconstruction), so
        ``GridSearchCV`` without ``scoring`` selects the hyper-parameters whose manifold
        reconstructs held-out samples best.  On the training samples it is optimistic:
        they are part of the mapping.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Samples, e.g. held-out postures.
        y : None
            Ignored.

        Returns
        -------
        score : float
        """
        _, residuals = self._project(X)
        return -float(np.mean(residuals * residuals)) / self.n_features_in_

    # -- serialisation (format: docs/ukr.md) --------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The fitted model as a JSON-able dict of plain lists (``"format": "mm-ukr"``)."""
        return _serialise.to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> UKR:
        """Rebuild a fitted model from :meth:`to_dict` output; raises ``UKRFormatError``."""
        return _serialise.from_dict(data, cls)

    def to_bytes(self) -> bytes:
        """The fitted model in the ``.npz`` file format of :meth:`save`, in memory."""
        return _serialise.to_bytes(self)

    @classmethod
    def from_bytes(cls, data: bytes) -> UKR:
        """Read :meth:`to_bytes` output; raises ``UKRFormatError``."""
        return _serialise.from_bytes(data, cls)

    def save(self, path) -> None:
        """Write the fitted model to one ``.npz`` file atomically (temp file, then rename)."""
        _serialise.save(self, path)

    @classmethod
    def load(cls, path) -> UKR:
        """Read a model written by :meth:`save`; raises ``UKRFormatError``."""
        return _serialise.load(path, cls)
