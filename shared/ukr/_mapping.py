"""The manifold mapping f(x) of Eq. (2), its Jacobian, and the projection y -> x*.

Everything here is precomputed once per fitted model (:class:`_Mapping`) and is
vectorised over a batch of query points: a batch costs one thin GEMM against
``[Z, 1, -|Z|^2/2]`` for the kernel and one against a fixed basis for the
reconstruction, its Jacobian and the second-order moments.  A single query keeps only
the training samples that carry weight (see :meth:`_Mapping._kernel`).
"""

from __future__ import annotations

import math

import numpy as np

from ._objective import _GAUSS_FLOOR, _GAUSS_MARGIN, _Embedding, wrap_periodic

_F64 = np.dtype(np.float64)
_CHUNK = 256  # query rows per block of predict() and project(): bounds (chunk, N) arrays
_PROJ_MAX_ITER = 50
_PROJ_FTOL = 1e-10  # relative decrease of the squared residual
_PROJ_XTOL = 1e-6  # step size, in kernel widths (1 on regular dims, w T on periodic ones)
_PROJ_RADIUS = 0.5  # initial trust radius, in kernel widths
_PROJ_MAX_RADIUS = 1.0  # the local model means little beyond a kernel width
_NEGLIGIBLE = 37.0  # single queries drop Gaussian weights below exp(-37) of the largest


def _solve_small(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve the stacked ``q x q`` systems ``A x = b`` (closed form for q <= 2)."""
    q = b.shape[1]
    if q == 1:
        return b / A[:, 0, :]
    if q == 2:
        a, bb, c, d = A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1]
        det = a * d - bb * c
        return np.stack([(d * b[:, 0] - bb * b[:, 1]) / det, (a * b[:, 1] - c * b[:, 0]) / det], 1)
    return np.linalg.solve(A, b[..., None])[..., 0]


class _Mapping:
    """Nadaraya-Watson mapping of a fitted model (no leave-out: this is Eq. (2))."""

    def __init__(
        self,
        X: np.ndarray,
        Y: np.ndarray,
        *,
        kernel: str,
        embedding: _Embedding,
        latent_min: np.ndarray,
        latent_max: np.ndarray,
    ):
        self.kernel = kernel
        self.embedding = embedding
        self.X = X
        self.N, self.D = Y.shape
        self.q = X.shape[1]
        Z = embedding.embed(X)
        self.center = Z.mean(axis=0)
        Z -= self.center
        self.m = m = Z.shape[1]
        self.mean = Y.mean(axis=0)
        Yc = Y - self.mean
        self.right_t = np.ascontiguousarray(
            np.hstack([Z, np.ones((self.N, 1)), -0.5 * np.einsum("ij,ij->i", Z, Z)[:, None]]).T
        )
        self.Z = Z
        self.Z_t = np.ascontiguousarray(Z.T)
        self._neg_half_sq = -0.5 * np.einsum("ij,ij->i", Z, Z)
        # One GEMM against basis = [Yc | Yc (x) Z | 1 | Z | Z (x) Z] gives, divided by the
        # kernel sum s: f(x), sum b y z^T, 1, zbar = sum b z and sum b z z^T.  The tail
        # [1 | Z | Z (x) Z] also serves the second-order moments, and a single query needs
        # one row gather of it.
        D = self.D
        yz = (Yc[:, :, None] * Z[:, None, :]).reshape(self.N, D * m)
        zz = (Z[:, :, None] * Z[:, None, :]).reshape(self.N, m * m)
        self.basis = np.hstack([Yc, yz, np.ones((self.N, 1)), Z, zz])
        self._one = D + D * m  # column of ones; z at _one + 1 ...; z z^T after it
        self.basis_f = np.hstack([Yc, np.ones((self.N, 1))])  # [Yc | 1] for f alone
        self.Yc_t = np.ascontiguousarray(Yc.T)
        self.regular = embedding.regular_dims
        self.lo = latent_min[self.regular]
        self.hi = latent_max[self.regular]
        self.width = np.ones(self.q)  # kernel width per latent dimension, in latent units
        for d in embedding.periodic_dims:
            self.width[d] = embedding.widths[int(d)] * embedding.periodic[int(d)]
        self._width_list = self.width.tolist()
        self._bounds_list = [(None, None)] * self.q  # (lo, hi) of regular dims, for _step_one
        for k, d in enumerate(self.regular):
            self._bounds_list[d] = (float(self.lo[k]), float(self.hi[k]))
        self._floor = _GAUSS_FLOOR[_F64]
        self._z_min, self._z_max = Z.min(axis=0), Z.max(axis=0)
        self._bad_s = math.exp(_GAUSS_FLOOR[_F64] + _GAUSS_MARGIN[_F64])
        self.F_train = self.predict(X, centred=True)
        self.F_sq = np.einsum("ij,ij->i", self.F_train, self.F_train)

    # -- kernel rows ---------------------------------------------------------------------
    def _kernel(self, Xq: np.ndarray):
        """Kernel rows for queries ``Xq (n, q)``: ``(Zq, W, T, rows)``.

        ``T = (1 - d)_+`` for the quartic kernel (else None).  For a single query only the
        training samples that matter are kept, ``rows`` (else None, meaning all): for the
        Gaussian those within ``exp(-37)`` of the largest weight (the rest change no result
        by more than ``N exp(-37) ~ 1e-13`` relative), with the exponent shifted by its
        maximum (every formula uses ``W / s``, so no underflow can occur); for the quartic
        those inside the support.
        """
        Zq = self.embedding.embed(Xq)
        Zq -= self.center
        n = Zq.shape[0]
        if n == 1:  # -d/2 up to the query's own -|z|^2/2, which the Gaussian shift cancels
            half = Zq[0] @ self.Z_t
            half += self._neg_half_sq
            if self.kernel == "gaussian":
                top = half.max()
                rows = np.flatnonzero(half >= top - _NEGLIGIBLE)
                return Zq, np.exp(half[rows] - top)[None, :], None, rows
            T = 1.0 + 2.0 * half - float(Zq[0] @ Zq[0])  # 1 - d
            rows = np.flatnonzero(T > 0.0)
            if rows.size:
                T = T[None, rows]
                return Zq, T * T, T, rows
            L = 0.5 * (T - 1.0)[None, :]  # no sample in the support: dense fallback below
        else:
            left = np.empty((n, self.m + 2))
            left[:, : self.m] = Zq
            left[:, self.m] = -0.5 * np.einsum("ij,ij->i", Zq, Zq)
            left[:, self.m + 1] = 1.0
            L = left @ self.right_t  # -d/2, (n, N)
            if self.kernel == "gaussian":
                if self._may_underflow(Zq):  # clamp against denormals
                    np.maximum(L, self._floor, out=L)
                return Zq, np.exp(L, out=L), None, None
        L *= 2.0
        L += 1.0
        T = np.maximum(L, 0.0, out=L)
        return Zq, T * T, T, None

    def _may_underflow(self, Zq: np.ndarray) -> bool:
        extent = np.maximum(Zq.max(axis=0), self._z_max) - np.minimum(Zq.min(axis=0), self._z_min)
        return 0.5 * float(extent @ extent) > -self._floor

    def _fix_rows(self, s: np.ndarray, Zq: np.ndarray, W: np.ndarray, T) -> np.ndarray:
        """Repair rows with a vanishing kernel sum (see ``_Problem._fix_degenerate_columns``).

        Returns the indices of repaired rows; ``W`` (and ``T``) are modified in place.
        """
        bad = np.flatnonzero(s < self._bad_s if self.kernel == "gaussian" else s <= 0.0)
        for r in bad:
            neg_half_d = self.Z @ Zq[r] + self._neg_half_sq - 0.5 * Zq[r] @ Zq[r]
            if self.kernel == "gaussian":
                W[r] = np.exp(neg_half_d - neg_half_d.max())
            else:  # nearest training sample: the limit as the last one leaves the support
                W[r] = 0.0
                W[r, int(np.argmax(neg_half_d))] = 1.0
                T[r] = 0.0
        return bad

    # -- f(x) ------------------------------------------------------------------------------
    def predict(self, Xq: np.ndarray, *, centred: bool = False) -> np.ndarray:
        """``f(Xq)`` for ``Xq (n, q)``; returns ``(n, D)``."""
        out = np.empty((Xq.shape[0], self.D))
        for start in range(0, Xq.shape[0], _CHUNK):
            block = slice(start, start + _CHUNK)
            Zq, W, T, rows = self._kernel(Xq[block])
            basis_f = self.basis_f if rows is None else self.basis_f[rows]
            G = W @ basis_f
            if rows is None:
                bad = self._fix_rows(G[:, self.D], Zq, W, T)
                if bad.size:
                    G[bad] = W[bad] @ basis_f
            out[block] = G[:, : self.D] / G[:, self.D : self.D + 1]
        if not centred:
            out += self.mean
        return out

    def derivatives(self, Xq: np.ndarray, yc: np.ndarray | None = None):
        """Centred ``f(Xq)`` ``(n, D)`` and its Jacobian ``df/dx`` ``(n, D, q)``.

        With ``yc`` (centred targets ``(n, D)``) returns instead, for the cost
        ``c = ||f(x) - y||^2``: ``f``, the Jacobian, the residual ``r = f - y``, ``c``,
        half its gradient ``J^T r`` ``(n, q)`` and half its exact Hessian
        ``J^T J + sum_k r_k d2f_k`` ``(n, q, q)``.

        In embedded coordinates, with ``e_i = z_i - z``, ``a_i = -2 k'(d_i) / s``,
        ``c_i = 4 k''(d_i) / s``, ``sigma = sum_i a_i e_i`` and ``rho_i = r . y_i``:
        ``df/dz = sum_i a_i y_i e_i^T - f sigma^T`` and ``sum_k r_k d2f_k =
        sum_i c_i rho_i e_i e_i^T - (sum_i a_i rho_i) I - m sigma^T - sigma m^T
        - (r . f) (sum_i c_i e_i e_i^T - (sum_i a_i) I - 2 sigma sigma^T)`` with
        ``m = sum_i a_i rho_i e_i``.  For the Gaussian kernel ``a = c = b`` and these
        reduce to ``df/dz = sum_i b_i y_i (z_i - zbar)^T`` and
        ``sum_i b_i (rho_i - r . f) (z_i - zbar)(z_i - zbar)^T``.
        """
        D, m, one = self.D, self.m, self._one
        Zq, W, T, rows = self._kernel(Xq)
        basis = self.basis if rows is None else self.basis[rows]
        Gw = W @ basis
        if rows is None:
            bad = self._fix_rows(Gw[:, one], Zq, W, T)
            if bad.size:
                Gw[bad] = W[bad] @ basis
        inv_s = 1.0 / Gw[:, one]
        Gb = Gw * inv_s[:, None]  # sums weighted by b = W / s
        fc = Gb[:, :D]
        zbar = Gb[:, one + 1 : one + 1 + m]
        if T is None:
            Jz = Gb[:, D:one].reshape(-1, D, m) - fc[:, :, None] * zbar[:, None, :]
        else:
            Ga = (T @ basis) * (4.0 * inv_s)[:, None]  # sums weighted by a = 4 T / s
            sigma = Ga[:, one + 1 : one + 1 + m] - Ga[:, one, None] * Zq
            Jz = (
                Ga[:, D:one].reshape(-1, D, m)
                - Ga[:, :D, None] * Zq[:, None, :]
                - fc[:, :, None] * sigma[:, None, :]
            )
        if yc is None:
            return fc, self.embedding.pull_back(Jz, Xq)
        r = fc - yc
        cost = np.einsum("ij,ij->i", r, r)
        gz = (r[:, None, :] @ Jz)[:, 0, :]
        rho = r @ self.Yc_t if rows is None else (basis[:, :D] @ r[0])[None, :]  # r . y_i
        rho_bar = np.einsum("ij,ij->i", r, fc)
        if T is None:
            rho -= rho_bar[:, None]
            rho *= W
            rho *= inv_s[:, None]  # b_i (rho_i - r . f)
            M = rho @ basis[:, one + 1 :]  # sums over [z | z z^T]
            tz = M[:, :m, None] * zbar[:, None, :]
            S = M[:, m:].reshape(-1, m, m) - tz - tz.transpose(0, 2, 1)
        else:
            S = self._second_order_general(Zq, T, inv_s, rho, rho_bar, Ga, sigma, basis[:, one:])
        Hz = Jz.transpose(0, 2, 1) @ Jz + S
        emb = self.embedding
        return (
            fc,
            emb.pull_back(Jz, Xq),
            r,
            cost,
            emb.pull_back(gz, Xq),
            emb.pull_back_hessian(Hz, gz, Xq),
        )

    def _second_order_general(self, Zq, T, inv_s, rho, rho_bar, Ga, sigma, basis2) -> np.ndarray:
        """``sum_k r_k d2f_k`` in embedded coordinates for the quartic kernel (see above)."""
        n, m = Zq.shape
        a = T * (4.0 * inv_s)[:, None]
        c = (T > 0) * (8.0 * inv_s)[:, None]  # k'' = 2 inside the support
        moments = np.concatenate([a * rho, c * rho, c]) @ basis2  # sums over [1 | z | z z^T]
        M_ar, M_cr, M_c = moments[:n], moments[n : 2 * n], moments[2 * n :]
        zzq = Zq[:, :, None] * Zq[:, None, :]

        def around_z(M):  # sum_i w_i e_i e_i^T from [sum w, sum w z, sum w z z^T]
            zs = Zq[:, :, None] * M[:, None, 1 : 1 + m]
            return (
                M[:, 1 + m :].reshape(-1, m, m)
                - zs
                - zs.transpose(0, 2, 1)
                + M[:, 0, None, None] * zzq
            )

        eye = np.eye(m)
        first = M_ar[:, 1 : 1 + m] - M_ar[:, :1] * Zq  # sum_i a_i rho_i e_i
        outer = first[:, :, None] * sigma[:, None, :]
        a_sum = Ga[:, self._one, None, None]
        curv = around_z(M_c) - a_sum * eye - 2.0 * sigma[:, :, None] * sigma[:, None, :]
        return (
            around_z(M_cr)
            - M_ar[:, 0, None, None] * eye
            - outer
            - outer.transpose(0, 2, 1)
            - rho_bar[:, None, None] * curv
        )

    # -- projection --------------------------------------------------------------------------
    #
    # x* = argmin_x ||y - f(x)||^2 within the latent extent.  Each posture starts at the
    # latent position of its best training reconstruction, then takes trust-region Newton
    # steps on the exact Hessian: a Gauss-Newton model converges only linearly here,
    # because the residual of a noisy posture is not small against the curvature of the
    # manifold.  Steps are measured in kernel widths; the trust radius starts at 0.5, is
    # capped at 1 (the local model means little further out), shrinks to a quarter of a
    # failed step and doubles after a good one.  A coordinate on a bound whose descent
    # points outwards is held there.  A posture stops when its next step is shorter than
    # 1e-6 kernel widths or predicts a relative decrease below 1e-10, when an accepted
    # step decreased the cost by less than that, or after 50 steps.
    #
    # The same iteration is written twice: vectorised over a batch (``_project_batch``),
    # and in plain Python floats for one posture (``_project_one``), where numpy's
    # per-call overhead would otherwise dominate (the controller projects one posture at a
    # time).  Both use the same formulas in the same order; a test checks they agree.

    def project(self, Yq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project postures ``Yq (n, D)``; returns ``x* (n, q)`` and ``||y - f(x*)|| (n,)``."""
        yc = Yq - self.mean
        if yc.shape[0] == 1:
            x, residual = self._project_one(yc[0])
            return x[None, :], np.array([residual])
        if yc.shape[0] <= _CHUNK:
            return self._project_batch(yc)
        # Postures are projected independently: blocks of _CHUNK bound the (chunk, N)
        # temporaries of the kernel rows whatever the batch size.
        x = np.empty((yc.shape[0], self.q))
        residual = np.empty(yc.shape[0])
        for start in range(0, yc.shape[0], _CHUNK):
            block = slice(start, start + _CHUNK)
            x[block], residual[block] = self._project_batch(yc[block])
        return x, residual

    def _start(self, yc: np.ndarray) -> np.ndarray:
        """Latent positions of the best training reconstructions of ``yc (n, D)``."""
        nearest = np.argmin(self.F_sq[None, :] - 2.0 * (yc @ self.F_train.T), axis=1)
        return self.X[nearest].copy()

    def _clip(self, X: np.ndarray) -> np.ndarray:
        X[:, self.regular] = np.clip(X[:, self.regular], self.lo, self.hi)
        return X

    def _pinned(self, X: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Coordinates held by their bound: at ``lo`` with ``g > 0`` or at ``hi`` with ``g < 0``."""
        pinned = np.zeros(X.shape, dtype=bool)
        xr, gr = X[:, self.regular], g[:, self.regular]
        pinned[:, self.regular] = ((xr <= self.lo) & (gr > 0)) | ((xr >= self.hi) & (gr < 0))
        return pinned

    def _steps(self, x, g, H, radius):
        """Trust-region Newton steps for a batch: ``(x_new, length, predicted decrease)``."""
        q, w = self.q, self.width
        A = _shift_to_positive(H * (w[:, None] * w[None, :]))
        rhs = -g * w
        pinned = self._pinned(x, g)
        if pinned.any():
            diag = np.arange(q)
            A = np.where(pinned[:, :, None] | pinned[:, None, :], 0.0, A)
            A[:, diag, diag] += pinned
            rhs = np.where(pinned, 0.0, rhs)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            step = _solve_small(A, rhs)
        step = np.where(np.isfinite(step), step, 0.0)
        length = np.abs(step).max(axis=1)
        step *= (np.minimum(length, radius) / np.where(length > 0, length, 1.0))[:, None]
        xn = self._clip(x + step * w)
        delta = xn - x
        predicted = -2.0 * np.einsum("ij,ij->i", g, delta) - np.einsum(
            "ij,ijk,ik->i", delta, H, delta
        )
        return xn, np.abs(delta / w).max(axis=1), predicted

    def _project_batch(self, yc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = yc.shape[0]
        x = self._start(yc)
        _, _, _, cost, g, H = self.derivatives(x, yc)
        radius = np.full(n, _PROJ_RADIUS)
        active = np.arange(n)
        for _ in range(_PROJ_MAX_ITER):
            xn, length, predicted = self._steps(x[active], g[active], H[active], radius[active])
            go = (length > _PROJ_XTOL) & (predicted > _PROJ_FTOL * cost[active])
            active, xn, length, predicted = active[go], xn[go], length[go], predicted[go]
            if not active.size:
                break
            ca, ra = cost[active], radius[active]
            _, _, _, cn, gn, Hn = self.derivatives(xn, yc[active])
            accept = cn < ca
            with np.errstate(divide="ignore", invalid="ignore"):
                gain = np.where(predicted > 0, (ca - cn) / predicted, 0.0)
            radius[active] = np.where(
                ~accept | (gain < 0.25),
                0.25 * length,
                np.where(
                    (gain > 0.75) & (length >= 0.99 * ra), np.minimum(2 * ra, _PROJ_MAX_RADIUS), ra
                ),
            )
            upd = active[accept]
            x[upd], g[upd], H[upd], cost[upd] = xn[accept], gn[accept], Hn[accept], cn[accept]
            active = active[~(accept & (ca - cn <= _PROJ_FTOL * ca))]
        wrap_periodic(x, self.embedding.periodic)
        return x, np.sqrt(cost)

    def _project_one(self, yc: np.ndarray) -> tuple[np.ndarray, float]:
        """``_project_batch`` for a single posture ``yc (D,)``, bookkeeping in Python floats."""
        Yc = yc[None, :]
        x0 = self._start(Yc)
        _, _, _, c0, g0, H0 = self.derivatives(x0, Yc)
        x, c, g, H = x0[0].tolist(), float(c0[0]), g0[0].tolist(), H0[0].tolist()
        radius = _PROJ_RADIUS
        for _ in range(_PROJ_MAX_ITER):
            xn, length, predicted = self._step_one(x, g, H, radius)
            if not (length > _PROJ_XTOL and predicted > _PROJ_FTOL * c):
                break
            _, _, _, cn_, gn, Hn = self.derivatives(np.array([xn]), Yc)
            cn = float(cn_[0])
            accept = cn < c
            gain = (c - cn) / predicted
            if not accept or gain < 0.25:
                radius = 0.25 * length
            elif gain > 0.75 and length >= 0.99 * radius:
                radius = min(2 * radius, _PROJ_MAX_RADIUS)
            if accept:
                converged = c - cn <= _PROJ_FTOL * c
                x, c, g, H = xn, cn, gn[0].tolist(), Hn[0].tolist()
                if converged:
                    break
        out = wrap_periodic(np.array([x]), self.embedding.periodic)[0]
        return out, math.sqrt(c)

    def _step_one(self, x: list, g: list, H: list, radius: float):
        """``_steps`` for one posture, in Python floats (same formulas, same order)."""
        q, w = self.q, self._width_list
        A = [[H[i][j] * (w[i] * w[j]) for j in range(q)] for i in range(q)]
        if q == 1:
            lmin = A[0][0]
        elif q == 2:
            lmin = 0.5 * (A[0][0] + A[1][1]) - math.hypot(0.5 * (A[0][0] - A[1][1]), A[0][1])
        else:
            lmin = float(np.linalg.eigvalsh(np.array(A))[0])
        scale = max(abs(v) for row in A for v in row) + 1e-300
        if not lmin > 1e-8 * scale:
            mu = 1e-6 * scale - lmin
            for i in range(q):
                A[i][i] += mu
        rhs = [-g[i] * w[i] for i in range(q)]
        for i, (lo, hi) in enumerate(self._bounds_list):
            if lo is not None and ((x[i] <= lo and g[i] > 0) or (x[i] >= hi and g[i] < 0)):
                for j in range(q):
                    A[i][j] = A[j][i] = 0.0
                A[i][i] = 1.0
                rhs[i] = 0.0
        if q == 1:
            step = [rhs[0] / A[0][0]] if A[0][0] != 0 else [0.0]
        elif q == 2:
            a, b, cc, d = A[0][0], A[0][1], A[1][0], A[1][1]
            det = a * d - b * cc
            step = (
                [(d * rhs[0] - b * rhs[1]) / det, (a * rhs[1] - cc * rhs[0]) / det]
                if det != 0
                else [0.0, 0.0]
            )
        else:
            step = np.linalg.solve(np.array(A), np.array(rhs)).tolist()
        step = [v if math.isfinite(v) else 0.0 for v in step]
        length = max(abs(v) for v in step)
        if length > radius:
            step = [v * (radius / length) for v in step]
        xn = [x[i] + step[i] * w[i] for i in range(q)]
        for i, (lo, hi) in enumerate(self._bounds_list):
            if lo is not None:
                xn[i] = min(max(xn[i], lo), hi)
        delta = [xn[i] - x[i] for i in range(q)]
        Hd = [sum(H[i][j] * delta[j] for j in range(q)) for i in range(q)]
        predicted = -2.0 * sum(g[i] * delta[i] for i in range(q)) - sum(
            delta[i] * Hd[i] for i in range(q)
        )
        return xn, max(abs(delta[i] / w[i]) for i in range(q)), predicted


def _shift_to_positive(H: np.ndarray) -> np.ndarray:
    """``H + mu I`` with the smallest ``mu >= 0`` making the stack safely positive definite."""
    q = H.shape[1]
    if q == 1:
        lmin = H[:, 0, 0]
    elif q == 2:
        lmin = 0.5 * (H[:, 0, 0] + H[:, 1, 1]) - np.hypot(
            0.5 * (H[:, 0, 0] - H[:, 1, 1]), H[:, 0, 1]
        )
    else:
        lmin = np.linalg.eigvalsh(H)[:, 0]
    scale = np.abs(H).max(axis=(1, 2)) + 1e-300
    mu = np.where(lmin > 1e-8 * scale, 0.0, 1e-6 * scale - lmin)
    out = H.copy()
    idx = np.arange(q)
    out[:, idx, idx] += mu[:, None]
    return out
