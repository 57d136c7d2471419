"""The :class:`UKR` estimator (scikit-learn conventions, no scikit-learn dependency)."""

from __future__ import annotations

import copy
import inspect
import math
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

import numpy as np
from scipy.optimize import minimize

from . import _serialise
from ._blas import limit_blas_threads
from ._exceptions import NotFittedError
from ._mapping import _Mapping
from ._objective import DEFAULT_PERIODIC_WIDTH, _Embedding, _Problem, wrap_periodic
from ._penalties import constancy_penalty, order_penalty
from ._validation import (
    DIM_TUPLE,
    DTYPES,
    INITS,
    KERNELS,
    NONE,
    ORDER_KINDS,
    PERIOD_MAP,
    POSITIVE,
    RANDOM_STATE,
    Interval,
    Options,
    StrOptions,
    check_array,
    check_dims,
    check_periodic,
    check_periodic_width,
    check_sequence_ids,
    validate_parameter,
)

__all__ = ["UKR"]

_WIDTH_GRID = np.geomspace(0.01, 0.5, 16)  # periodic widths (fractions of the period) searched
_N_SCALES = 24  # latent scale factors searched for a PCA / random initialisation


class _ParamsMixin:
    """``get_params`` / ``set_params`` / ``repr`` from the ``__init__`` signature."""

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [p.name for p in sig.parameters.values() if p.kind == p.KEYWORD_ONLY]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Return the hyper-parameters as a dict (``deep`` is accepted for compatibility)."""
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any):
        """Set hyper-parameters (validated at the next ``fit``); returns ``self``."""
        valid = self._param_names()
        for name, value in params.items():
            if name not in valid:
                raise ValueError(
                    f"Invalid parameter {name!r} for {type(self).__name__}; valid: {valid}"
                )
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        defaults = {
            p.name: p.default for p in inspect.signature(type(self).__init__).parameters.values()
        }

        def is_default(value, default) -> bool:
            try:
                return type(value) is type(default) and bool(value == default)
            except ValueError:  # e.g. an array
                return False

        changed = [
            f"{k}={v!r}" for k, v in self.get_params().items() if not is_default(v, defaults[k])
        ]
        return f"{type(self).__name__}({', '.join(changed)})"

    def _validate_params(self) -> None:
        for name, constraints in self._parameter_constraints.items():
            validate_parameter(name, getattr(self, name), constraints, type(self).__name__)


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


class UKR(_ParamsMixin):
    """Unsupervised Kernel Regression manifold (Steffen, Haschke and Ritter, IROS 2008).

    Learns latent positions ``X_`` for the observed samples ``Y`` by minimising the
    leave-K-out cross-validated reconstruction error of the Nadaraya-Watson mapping
    ``f(x) = sum_i y_i K(x - x_i) / sum_j K(x - x_j)`` (Eqs. (2)-(4) of the paper), with
    L-BFGS on the exact analytic gradient (:func:`shared.ukr.objective`).

    Bandwidth and regularisation.  The kernel bandwidth is fixed at 1 in latent units.
    On a regular (non-periodic) latent dimension, scaling the latent positions is the
    same as changing the bandwidth, so *the latent scale is the regulariser*: spreading
    the points apart means less smoothing, pulling them together more.  Leave-K-out
    cross-validation makes both extremes expensive (without it, ``K = 0``, the error is
    minimised by collapsing the bandwidth), so the optimiser settles the scale itself.
    The initial scale matters because the objective is not convex: a given ``X0`` is used
    as is, and a PCA/random initialisation is rescaled by the factor (from a logarithmic
    grid) that minimises the cross-validation error.  Fixed dimensions keep the scale the
    caller gave them (e.g. a radius dimension in units chosen to set its smoothing).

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
        Latent dimension ``q``; ``None`` takes it from ``X0``, or 2 when ``X0`` is not given.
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
        each sequence.  Requires ``X0``.
    init : {"pca", "random"}, default="pca"
        Initialisation when ``X0`` is not given: principal components of ``Y`` (a
        periodic dimension takes the angle of two components), or random positions;
        whitened, then rescaled by the best factor of a grid (see above).
    max_iter : int, default=200
        Maximum number of L-BFGS iterations; 0 keeps ``X0`` (builds a model from given
        latent positions without training, as in the paper's manual construction).
    tol : float, default=1e-7
        L-BFGS stops when the relative decrease of the objective, normalised by its
        initial value, falls below ``tol``.
    dtype : {"float64", "float32"}, default="float64"
        Precision of the ``N x N`` work arrays during ``fit``.
    random_state : int, numpy.random.Generator or None, default=None
        Seed for ``init="random"`` (the only random step).
    blas_threads : int or None, default=1
        OpenBLAS threads used inside ``fit``, ``transform`` and ``inverse_transform``
        (restored afterwards; process-wide while a call runs, see
        :func:`shared.ukr.limit_blas_threads`).  On this project's shared 2-core machine
        two threads were several times slower than one whenever other processes were
        busy (``bench/bench_ukr.py`` reports both).  ``None`` leaves BLAS alone.

    Attributes
    ----------
    X_ : ndarray of shape (n_samples, n_components)
        Fitted latent positions (periodic coordinates in ``[0, period)``).
    Y_ : ndarray of shape (n_samples, n_features)
        Training data.
    sequence_ids_ : ndarray of shape (n_samples,) or None
        Sequence label of each training sample.
    n_features_in_ : int
        ``D``.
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
    >>> model = UKR(n_components=1).fit(Y, X0=4 * t[:, None])
    >>> model.X_.shape
    (80, 1)
    >>> Y_hat = model.inverse_transform(model.X_)
    >>> bool(np.sqrt(((Y_hat - Y) ** 2).sum(1)).mean() < 0.05)
    True
    >>> x, residual = model.transform(Y[10], return_residuals=True)
    >>> x.shape, bool(residual < 0.05)
    ((1,), True)
    """

    _parameter_constraints: dict[str, list[Any]] = {
        "n_components": [Interval(Integral, 1, None), NONE],
        "kernel": [StrOptions(KERNELS)],
        "leave_out": [Interval(Integral, 0, None)],
        "periodic": [PERIOD_MAP, NONE],
        "periodic_width": [POSITIVE, Options(lambda v: isinstance(v, dict), "a dict"), NONE],
        "lambda_order": [Interval(Real, 0, None)],
        "lambda_constancy": [Interval(Real, 0, None)],
        "order_dims": [DIM_TUPLE, NONE],
        "constancy_dims": [DIM_TUPLE, NONE],
        "order_kind": [StrOptions(ORDER_KINDS)],
        "fixed_dims": [DIM_TUPLE],
        "init": [StrOptions(INITS)],
        "max_iter": [Interval(Integral, 0, None)],
        "tol": [Interval(Real, 0, None, closed="neither")],
        "dtype": [StrOptions(DTYPES)],
        "random_state": [RANDOM_STATE],
        "blas_threads": [Interval(Integral, 1, None), NONE],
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
        random_state: int | np.random.Generator | None = None,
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

    # -- fit ---------------------------------------------------------------------------------
    def fit(self, Y, X0=None, sequence_ids=None) -> UKR:
        """Optimise the latent positions of the samples ``Y``.

        Parameters
        ----------
        Y : array-like of shape (n_samples, n_features)
            Observed samples (e.g. hand postures), rows in chronological order within
            each sequence.
        X0 : array-like of shape (n_samples, n_components), default=None
            Initial latent positions, used at their given scale.  ``None``: ``init``.
        sequence_ids : array-like of shape (n_samples,), default=None
            Integer sequence label of each sample (leave-K-out masks and penalties act
            within sequences); ``None`` means one single sequence.

        Returns
        -------
        self : UKR
            The fitted estimator.
        """
        self._validate_params()
        with limit_blas_threads(self.blas_threads):
            return self._fit(Y, X0, sequence_ids)

    def _fit(self, Y, X0, sequence_ids) -> UKR:
        Y = check_array(Y, "Y", ndim=2, min_rows=2)
        n, _ = Y.shape
        ids = check_sequence_ids(sequence_ids, n)
        if X0 is not None:
            X0 = check_array(X0, "X0", ndim=2)
            if X0.shape[0] != n:
                raise ValueError(f"X0 must have {n} rows (one per sample of Y), got {X0.shape}")
        settings = self._resolve_settings(X0)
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
            if settings.fixed_dims:
                raise ValueError("fixed_dims requires X0 (the values to keep fixed)")
            X = self._initial_latent(Y, settings, problem)
        else:
            X = wrap_periodic(X0.copy(), settings.periodic)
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

    def fit_transform(self, Y, X0=None, sequence_ids=None) -> np.ndarray:
        """Fit and return the fitted latent positions ``X_`` (a copy)."""
        return self.fit(Y, X0=X0, sequence_ids=sequence_ids).X_.copy()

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
            if needed > len(S) or S[needed - 1] <= 1e-12 * S[0]:
                raise ValueError(
                    f"init='pca' needs {needed} non-degenerate principal components of Y; "
                    "pass X0 instead"
                )
            scores = U[:, :needed] * math.sqrt(n)  # whitened principal components
            k = 0
            for d in sorted(periodic):
                angle = np.arctan2(scores[:, k + 1], scores[:, k])
                X[:, d] = angle / (2.0 * math.pi) * periodic[d]
                k += 2
            X[:, regular] = scores[:, k:]
        else:
            rng = np.random.default_rng(self.random_state)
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
        self._fitted_params = copy.deepcopy(self.get_params())  # what to_dict() stores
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

    def _check_is_fitted(self) -> _Mapping:
        mapping = getattr(self, "_mapping", None)
        if mapping is None:
            raise NotFittedError(
                f"This {type(self).__name__} instance is not fitted yet; call 'fit' first"
            )
        return mapping

    # -- mapping -------------------------------------------------------------------------------
    def inverse_transform(self, X) -> np.ndarray:
        """The manifold mapping ``f(x)`` of Eq. (2) (no leave-out) for latent points.

        Parameters
        ----------
        X : array-like of shape (n_points, n_components) or (n_components,)
            Latent points; periodic coordinates may take any value.  Outside the latent
            extent the mapping is evaluated as is (Nadaraya-Watson extrapolates towards
            the nearest training samples).

        Returns
        -------
        Y : ndarray of shape (n_points, n_features) or (n_features,)
        """
        mapping = self._check_is_fitted()
        single = np.ndim(X) == 1
        X = check_array(np.atleast_2d(X) if single else X, "X", ndim=2, n_cols=self.n_components_)
        with limit_blas_threads(self.blas_threads):
            out = mapping.predict(X)
        return out[0] if single else out

    def transform(self, Y, return_residuals: bool = False):
        """Project postures into the latent space: ``x* = argmin_x ||y - f(x)||^2``.

        Each posture starts at the latent position of its best training reconstruction
        ``argmin_i ||y - f(x_i)||`` and is refined by projected Levenberg-Marquardt steps
        with the analytic Jacobian, bounded to ``[latent_min_, latent_max_]`` on regular
        dimensions (periodic coordinates are returned in ``[0, period)``).

        Parameters
        ----------
        Y : array-like of shape (n_postures, n_features) or (n_features,)
            Postures.
        return_residuals : bool, default=False
            Also return the residuals.

        Returns
        -------
        X : ndarray of shape (n_postures, n_components) or (n_components,)
            Latent points.
        residuals : ndarray of shape (n_postures,) or float
            Only if ``return_residuals``: the Euclidean norm ``||y - f(x*)||`` (in the
            units of ``Y``, e.g. radians of joint angle), not divided by ``D``.
        """
        mapping = self._check_is_fitted()
        single = np.ndim(Y) == 1
        Y = check_array(np.atleast_2d(Y) if single else Y, "Y", ndim=2, n_cols=self.n_features_in_)
        with limit_blas_threads(self.blas_threads):
            X, residuals = mapping.project(Y)
        if single:
            X, residuals = X[0], float(residuals[0])
        return (X, residuals) if return_residuals else X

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
