"""The UKR reconstruction error with leave-K-out cross-validation and its exact gradient.

Notation (rows are samples): latent positions ``X`` of shape ``(N, q)``, data ``Y`` of
shape ``(N, D)``.  The kernel matrix is ``W_ij = k(d_ij) M_ij`` with bandwidth 1, where
``d_ij`` is the squared latent distance and ``M`` the leave-K-out mask; column ``j``
reconstructs sample ``j``:

    f_j = sum_i y_i W_ij / s_j,   s_j = sum_i W_ij,   R(X) = (1/N) sum_j ||y_j - f_j||^2,

which is Eq. (3) of Steffen et al. (IROS 2008) evaluated with the leave-K-out
estimator of their Eq. (4).

Periodic latent dimensions are embedded on a circle: with phase ``phi = 2 pi x / T``
the distance term ``(x_i - x_j)^2`` becomes ``(2 / s_p^2) (1 - cos(phi_i - phi_j))``,
which equals the squared Euclidean distance between the points
``(cos phi, sin phi) / s_p``.  Every periodic dimension therefore becomes two
Euclidean coordinates and a single code path serves both kinds of dimension.
``s_p = 2 pi w`` where ``w`` (``periodic_width``) is the kernel width as a fraction of
the period: for small differences the term is ``((x_i - x_j) / (w T))^2``.

Implementation (:class:`_Problem`): the matrix form of the gradient, organised so that
every ``N x N`` array is touched as few times as possible (about seven passes, five of
them inside BLAS calls), with reusable work buffers:

1. ``-d/2`` in one GEMM of augmented coordinates ``[z, -|z|^2/2, 1] [z, 1, -|z|^2/2]^T``;
2. the kernel in place (clamped far below the float range when the latent extent makes
   that necessary, so no denormals appear);
3. the mask written at its ``O(N K)`` entries only;
4. ``W^T [Y, 1]`` (one GEMM) gives the reconstructions and the column sums together;
5. ``[Y, 1] [E, -c]^T / s`` (one GEMM) gives ``(y_i - f_j) . e_j / s_j`` for all pairs;
6. its product with ``W`` (Gaussian) or ``(1 - d)_+`` (quartic);
7. two thin GEMMs against ``[Z, 1]`` give the gradient.

Column ``j`` of every ``N x N`` array depends only on column ``j`` of the kernel matrix,
so the same steps run one block of columns at a time in one pass.  Up to N = 1024 there
is one block (the computation above, bit for bit); above it the blocks are groups of
nearby samples (tiles), each against only the rows within the kernel's reach, found by a
:class:`scipy.spatial.cKDTree` (see :class:`_Problem`), or plain column blocks where the
latent points are too close together for tiles to pay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ._validation import (
    DTYPE,
    KERNEL,
    LEAVE_OUT,
    check_array,
    check_periodic,
    check_periodic_width,
    check_sequence_ids,
    validate_parameter_constraints,
)

__all__ = ["objective", "objective_reference"]

#: Default kernel width of a periodic dimension, as a fraction of its period.
DEFAULT_PERIODIC_WIDTH = 0.1

# Below this value of -d/2 the Gaussian kernel is clamped (exp(-600) ~ 1e-261 in float64,
# exp(-60) ~ 1e-26 in float32).  Columns whose largest entry is not at least
# exp(floor + margin) are recomputed exactly with a shifted exponent, so the clamp never
# changes a result by more than N * exp(-margin) relative.
_GAUSS_FLOOR = {np.dtype(np.float64): -600.0, np.dtype(np.float32): -60.0}
_GAUSS_MARGIN = {np.dtype(np.float64): 40.0, np.dtype(np.float32): 25.0}


# ---------------------------------------------------------------------------------------
# Latent embedding (periodic dimensions on circles)
# ---------------------------------------------------------------------------------------
def wrap_periodic(X: np.ndarray, periodic: dict[int, float]) -> np.ndarray:
    """Map the periodic coordinates of ``X (n, q)`` into ``[0, period)`` in place."""
    for d, period in periodic.items():
        col = np.mod(X[:, d], period)
        col[col >= period] = 0.0  # np.mod(-1e-17, 1.0) == 1.0
        X[:, d] = col
    return X


class _Embedding:
    """Map latent points ``X (n, q)`` to Euclidean coordinates ``Z (n, m)``.

    Regular dimensions are copied; periodic dimension ``p`` with period ``T_p`` and width
    ``w_p`` becomes ``(cos phi, sin phi) / s_p`` with ``phi = 2 pi x / T_p`` and
    ``s_p = 2 pi w_p``.
    """

    def __init__(self, q: int, periodic: dict[int, float], widths: dict[int, float]):
        self.q = q
        self.periodic = dict(periodic)
        self.widths = {d: float(widths[d]) for d in periodic}
        self.periodic_dims = np.array(sorted(periodic), dtype=np.intp)
        self.regular_dims = np.array([a for a in range(q) if a not in periodic], dtype=np.intp)
        self.omega = np.array([2.0 * math.pi / periodic[d] for d in self.periodic_dims])
        self.inv_sp = np.array([1.0 / (2.0 * math.pi * self.widths[d]) for d in self.periodic_dims])
        self.n_regular = len(self.regular_dims)
        self.m = self.n_regular + 2 * len(self.periodic_dims)

    def embed(self, X: np.ndarray) -> np.ndarray:
        if not len(self.periodic_dims):
            return np.array(X, dtype=np.float64)  # a copy the caller may modify
        Z = np.empty((X.shape[0], self.m))
        nr = self.n_regular
        Z[:, :nr] = X[:, self.regular_dims]
        phi = X[:, self.periodic_dims] * self.omega
        Z[:, nr::2] = np.cos(phi) * self.inv_sp
        Z[:, nr + 1 :: 2] = np.sin(phi) * self.inv_sp
        return Z

    def pull_back(self, gz: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Chain rule: derivatives w.r.t. ``Z`` (last axis ``m``) -> w.r.t. ``X`` (``q``).

        ``gz`` has shape ``(..., n, m)`` aligned with ``X (n, q)`` on the sample axis, or
        ``(n, D, m)`` for Jacobians (then ``X`` is ``(n, q)`` and broadcasting is used).
        """
        if not len(self.periodic_dims):
            return gz  # Z = X
        out = np.empty((*gz.shape[:-1], self.q))
        nr = self.n_regular
        out[..., self.regular_dims] = gz[..., :nr]
        phi = X[:, self.periodic_dims] * self.omega
        scale = self.omega * self.inv_sp
        sin, cos = np.sin(phi) * scale, np.cos(phi) * scale
        if gz.ndim == 3:  # Jacobian (n, D, m): broadcast over D
            sin, cos = sin[:, None, :], cos[:, None, :]
        out[..., self.periodic_dims] = -sin * gz[..., nr::2] + cos * gz[..., nr + 1 :: 2]
        return out

    def pull_back_hessian(self, Hz: np.ndarray, gz: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Second-order chain rule: ``H_x = P^T H_z P + sum_k g_z,k d2z_k/dx2``.

        ``Hz (n, m, m)`` and ``gz (n, m)`` are derivatives of a scalar w.r.t. ``Z``;
        ``P = dZ/dX``.  On a periodic dimension ``d2z/dx2 = -omega^2 z`` (uncentred).
        """
        if not len(self.periodic_dims):
            return Hz  # Z = X
        n, nr = X.shape[0], self.n_regular
        phi = X[:, self.periodic_dims] * self.omega
        scale = self.omega * self.inv_sp
        P = np.zeros((n, self.m, self.q))
        P[:, np.arange(nr), self.regular_dims] = 1.0
        for k, d in enumerate(self.periodic_dims):
            P[:, nr + 2 * k, d] = -np.sin(phi[:, k]) * scale[k]
            P[:, nr + 2 * k + 1, d] = np.cos(phi[:, k]) * scale[k]
        H = P.transpose(0, 2, 1) @ Hz @ P
        for k, d in enumerate(self.periodic_dims):
            zc, zs = np.cos(phi[:, k]) * self.inv_sp[k], np.sin(phi[:, k]) * self.inv_sp[k]
            H[:, d, d] -= self.omega[k] ** 2 * (zc * gz[:, nr + 2 * k] + zs * gz[:, nr + 2 * k + 1])
        return H


# ---------------------------------------------------------------------------------------
# Sequence structure: leave-K-out mask and consecutive pairs
# ---------------------------------------------------------------------------------------
class _Sequences:
    """Group samples by sequence id; position = order of appearance within the sequence.

    ``sequence_ids=None`` means the whole data set is one sequence (so the position of a
    sample is its row index).
    """

    def __init__(self, sequence_ids: np.ndarray | None, n: int):
        self.n = n
        if sequence_ids is None:
            self.order = np.arange(n)
            self.group_sorted = np.zeros(n, dtype=np.int64)
        else:
            self.order = np.argsort(sequence_ids, kind="stable")
            _, self.group_sorted = np.unique(sequence_ids[self.order], return_inverse=True)
        self.n_groups = int(self.group_sorted[-1]) + 1 if n else 0
        self.group = np.empty(n, dtype=np.int64)
        self.group[self.order] = self.group_sorted

    def pairs_within(self, offset: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``(a, b)`` of the same sequence with ``pos(b) - pos(a) == offset``."""
        if offset == 0:
            return self.order, self.order
        same = self.group_sorted[offset:] == self.group_sorted[:-offset]
        return self.order[:-offset][same], self.order[offset:][same]

    def masked_pairs(self, leave_out: int) -> tuple[np.ndarray, np.ndarray]:
        """All ``(i, j)`` with ``M_ij = 0``: same sequence and ``|pos_i - pos_j| < K``."""
        rows, cols = [], []
        for offset in range(min(leave_out, self.n)):
            a, b = self.pairs_within(offset)
            rows += [a, b] if offset else [a]
            cols += [b, a] if offset else [b]
        if not rows:
            empty = np.empty(0, dtype=np.intp)
            return empty, empty
        return np.concatenate(rows), np.concatenate(cols)


def _check_mask_leaves_partners(rows: np.ndarray, n: int, leave_out: int) -> None:
    counts = np.bincount(rows, minlength=n)
    if n and counts.max() >= n:
        raise ValueError(
            f"leave_out={leave_out} excludes every sample from the reconstruction of some "
            f"sample (N = {n}); use a smaller leave_out or more sequences"
        )


# ---------------------------------------------------------------------------------------
# The fast evaluator
# ---------------------------------------------------------------------------------------
# Up to _DENSE_MAX_N samples the objective is computed as one N x N block, exactly as
# before.  Above it (method "auto") the columns are grouped into tiles of nearby samples,
# each computed against the rows that can reach it, while the tiles hold at most
# _TILE_MAX_FILL N^2 entries; otherwise the dense computation runs in blocks of columns.
# Work buffers hold at most _BLOCK_BYTES each.  Every path gives the dense result up to
# rounding (see _Problem).
_DENSE_MAX_N = 1024
_BLOCK_BYTES = 32 * 2**20
_MIN_BLOCK = 64
_TILE_MAX_FILL = 0.5
_TILE_CELL = 0.5  # grid cells of half the kernel radius ...
_TILE_MIN_OCCUPANCY = 32  # ... samples per grid cell (on average) before cells are enlarged
# Tiles hold every Gaussian pair with d/2 <= 50 (the rest weigh below exp(-50) ~ 2e-22)
# and every quartic pair in the support (d < 1).
_GAUSS_CUTOFF = 50.0
_EPS = 2.0**-52


@dataclass
class _Evaluation:
    """Arrays of one evaluation shared by its blocks of columns."""

    Z: np.ndarray
    half_sq: np.ndarray
    left: np.ndarray  # [z, -|z|^2/2, 1] in dtype
    right: np.ndarray  # [z, 1, -|z|^2/2] in dtype
    Z1: np.ndarray  # [z, 1] in dtype
    clamp: bool
    F: np.ndarray
    no_grad: np.ndarray
    HZ: np.ndarray
    HtZ: np.ndarray
    with_gradient: bool


class _Problem:
    """Evaluate ``R(X)`` and ``dR/dX`` repeatedly for fixed data ``Y`` and settings.

    ``method`` chooses how; every method gives the dense result up to rounding:

    * ``"dense"``: one ``N x N`` block; two ``N x N`` work buffers of ``dtype``,
      allocated once and reused, so an L-BFGS run does not page-fault fresh memory on
      every call;
    * ``"blocked"``: the same computation one block of columns at a time, with work
      buffers of ``N x block_size`` (default: at most 32 MB each); still one pass per
      evaluation, since column ``j`` of every ``N x N`` array depends only on column
      ``j`` of the kernel matrix and ``HZ``/``HtZ`` are sums over columns and rows;
    * ``"tiles"``: the columns are grouped by a grid over the embedded coordinates
      (where periodic distances are Euclidean); each group is computed like a block of
      columns, but only against the rows a :class:`scipy.spatial.cKDTree` finds within
      the kernel radius of it.  The quartic kernel is exactly zero beyond them; the
      Gaussian drops weights below ``exp(-50)``, and every column whose kernel sum is
      below ``N exp(-50) / eps`` (where the dropped mass could exceed ``eps`` relative)
      is recomputed against all rows;
    * ``"auto"`` (default): ``"dense"`` up to ``N = 1024`` (bit for bit the computation
      of earlier versions), above it ``"tiles"`` while the tiles hold at most half of
      the ``N^2`` entries, else ``"blocked"``.
    """

    def __init__(
        self,
        Y: np.ndarray,
        *,
        kernel: str,
        leave_out: int,
        sequence_ids: np.ndarray | None,
        embedding: _Embedding,
        dtype: Any = np.float64,
        method: str = "auto",
        block_size: int | None = None,
        cell_size: float | None = None,
    ):
        self.N, self.D = Y.shape
        self.kernel = kernel
        self.leave_out = leave_out
        self.embedding = embedding
        self.dtype = np.dtype(dtype)
        self.method = method
        self.Yc = Y - Y.mean(axis=0)
        self.Y1_64 = np.hstack([self.Yc, np.ones((self.N, 1))])
        self.Y1 = self.Y1_64.astype(self.dtype)
        rows, cols = _Sequences(sequence_ids, self.N).masked_pairs(leave_out)
        _check_mask_leaves_partners(rows, self.N, leave_out)
        by_col = np.argsort(cols, kind="stable")
        self._mask_rows_c = rows[by_col]
        self._mask_ptr = np.searchsorted(cols[by_col], np.arange(self.N + 1))
        if block_size is None:
            if method == "dense" or (method == "auto" and self.N <= _DENSE_MAX_N):
                block_size = self.N
            else:
                block_size = max(_MIN_BLOCK, _BLOCK_BYTES // (self.N * self.dtype.itemsize))
        self.block_size = int(min(self.N, block_size))
        self._buffers: tuple[np.ndarray, np.ndarray] | None = None
        self.radius = 1.0 if kernel == "quartic" else math.sqrt(2.0 * _GAUSS_CUTOFF)
        self.cell_size = cell_size
        self._loc = np.full(self.N, -1, dtype=np.intp)
        # Tiles drop (Gaussian) weights below exp(-50): a column whose kernel sum is below
        # this is recomputed against all rows.
        self._tile_floor = self.N * math.exp(-_GAUSS_CUTOFF) / _EPS if kernel == "gaussian" else 0
        self.last_method = ""  # what the last call used, and its share of N^2 (benchmark)
        self.last_fill = 1.0

    def set_embedding(self, embedding: _Embedding) -> None:
        self.embedding = embedding

    def _masked_rows_of(self, j: int) -> np.ndarray:
        return self._mask_rows_c[self._mask_ptr[j] : self._mask_ptr[j + 1]]

    def _work(self, nr: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Two C-contiguous ``(nr, b)`` work buffers (views of two reused flat arrays)."""
        size = nr * b
        if self._buffers is None or self._buffers[0].size < size:
            n = max(size, self.N * self.block_size)
            self._buffers = (np.empty(n, self.dtype), np.empty(n, self.dtype))
        return (
            self._buffers[0][:size].reshape(nr, b),
            self._buffers[1][:size].reshape(nr, b),
        )

    def __call__(self, X: np.ndarray, *, with_gradient: bool = True):
        N, D, dt = self.N, self.D, self.dtype
        Z = self.embedding.embed(X)
        Z -= Z.mean(axis=0)  # distances are translation invariant; centring keeps GEMM accurate
        m = Z.shape[1]
        half_sq = 0.5 * np.einsum("ij,ij->i", Z, Z)
        left = np.empty((N, m + 2), dt)
        right = np.empty((N, m + 2), dt)
        left[:, :m] = Z
        left[:, m] = -half_sq
        left[:, m + 1] = 1.0
        right[:, :m] = Z
        right[:, m] = 1.0
        right[:, m + 1] = -half_sq
        Z1 = np.empty((N, m + 1), dt)
        Z1[:, :m] = Z
        Z1[:, m] = 1.0
        clamp = False
        if self.kernel == "gaussian":
            extent = Z.max(axis=0) - Z.min(axis=0)  # bounds every latent distance
            clamp = 0.5 * float(extent @ extent) > -_GAUSS_FLOOR[dt]
        ev = _Evaluation(
            Z=Z,
            half_sq=half_sq,
            left=left,
            right=right,
            Z1=Z1,
            clamp=clamp,
            F=np.empty((N, D)),
            no_grad=np.zeros(N, dtype=bool),
            HZ=np.zeros((N, m + 1)),
            HtZ=np.zeros((N, m + 1)),
            with_gradient=with_gradient,
        )
        tiles = self._tiles(Z) if self.method in ("auto", "tiles") else None
        B = self.block_size
        if tiles is None:
            self.last_method, self.last_fill = "dense" if B == N else "blocked", 1.0
            for a in range(0, N, B):
                self._columns(ev, slice(a, min(N, a + B)))
        else:
            self.last_method = "tiles"
            skipped = [self._columns(ev, cols, rows) for cols, rows in tiles]
            bad = np.sort(np.concatenate(skipped))
            for a in range(0, bad.size, B):
                self._columns(ev, bad[a : a + B])
        E = ev.F - self.Yc
        value = float(np.einsum("ij,ij->", E, E)) / N
        if not with_gradient:
            return value
        alpha = 1.0 if self.kernel == "gaussian" else 4.0  # -2 k' = alpha V
        HZ, HtZ = ev.HZ, ev.HtZ
        gz = (-2.0 * alpha / N) * (Z * (HZ[:, m] + HtZ[:, m])[:, None] - HZ[:, :m] - HtZ[:, :m])
        return value, self.embedding.pull_back(gz, X)

    # -- blocks of columns -----------------------------------------------------------------
    def _mask_in(self, cols, b: int, rows: np.ndarray | None) -> np.ndarray:
        """Flat indices, in the ``(rows, b)`` block of columns ``cols``, of masked entries."""
        if isinstance(cols, slice):
            lo, hi = self._mask_ptr[cols.start], self._mask_ptr[cols.stop]
            r = self._mask_rows_c[lo:hi]
            c = np.repeat(np.arange(b), np.diff(self._mask_ptr[cols.start : cols.stop + 1]))
        else:  # the masked rows of each column, concatenated
            start = self._mask_ptr[cols]
            lengths = self._mask_ptr[cols + 1] - start
            c = np.repeat(np.arange(b), lengths)
            first = np.cumsum(lengths) - lengths
            r = self._mask_rows_c[np.arange(c.size) - first[c] + start[c]]
        if rows is not None:  # rows -> positions within rows, dropping the others
            r = self._loc[r]
            keep = r >= 0
            r, c = r[keep], c[keep]
        return r * b + c

    def _columns(self, ev: _Evaluation, cols, rows: np.ndarray | None = None) -> np.ndarray:
        """Columns ``cols`` (a slice or sorted indices) against all rows or ``rows``.

        Sets their reconstructions and adds their terms to ``HZ`` / ``HtZ``.  Against a
        subset of rows, columns whose kernel sum is below the tile floor are left out and
        returned (to be recomputed against all rows); otherwise nothing is returned.
        """
        D, dt = self.D, self.dtype
        idx = np.arange(self.N)[cols] if isinstance(cols, slice) else cols
        b = idx.size
        if rows is None:
            nr, left, Y1, Z1r = self.N, ev.left, self.Y1, ev.Z1
        else:
            nr, left, Y1, Z1r = rows.size, ev.left[rows], self.Y1[rows], ev.Z1[rows]
            self._loc[rows] = np.arange(nr)
        buf1, buf2 = self._work(nr, b)
        np.matmul(left, ev.right[cols].T, out=buf1)  # buf1 = -d/2
        flat1 = buf1.reshape(-1)
        masked = self._mask_in(cols, b, rows)
        if rows is not None:
            self._loc[rows] = -1
        if self.kernel == "gaussian":
            if ev.clamp:
                np.maximum(buf1, _GAUSS_FLOOR[dt], out=buf1)
            np.exp(buf1, out=buf1)
            flat1[masked] = 0.0
            W = V = buf1  # V: -2 k'(d) / alpha, here k' = -W/2 and alpha = 1
        else:
            buf1 *= 2.0
            buf1 += 1.0
            np.maximum(buf1, 0.0, out=buf1)  # T = (1 - d)_+
            flat1[masked] = 0.0
            np.multiply(buf1, buf1, out=buf2)
            W, V = buf2, buf1  # k' = -2 T, so -2 k' = 4 T
        U = (W.T @ Y1).astype(np.float64)  # (b, D + 1): [W^T Y, s]
        s = U[:, D].copy()
        Fb = np.empty((b, D))
        skipped = np.empty(0, dtype=np.intp)
        if rows is None:
            ng = self._fix_degenerate_columns(U, s, Fb, ev.Z, ev.half_sq, W, idx)
            good = ~ng
            Fb[good] = U[good, :D] / s[good, None]
            ev.F[cols] = Fb
            ev.no_grad[cols] = ng
        else:
            good = s >= self._tile_floor if self._tile_floor else s > 0.0
            skipped = idx[~good]
            Fb[good] = U[good, :D] / s[good, None]
            Fb[~good] = 0.0
            ev.F[idx[good]] = Fb[good]
        if not ev.with_gradient:
            return skipped
        Eb = Fb - self.Yc[cols]
        c = np.einsum("ij,ij->i", Eb, Fb)
        Et = np.empty((b, D + 1))
        inv_s = np.where(good, 1.0 / np.where(good, s, 1.0), 0.0)
        Et[:, :D] = Eb * inv_s[:, None]
        Et[:, D] = -c * inv_s
        P = buf2
        np.matmul(Y1, Et.T.astype(dt), out=P)  # P_ij = (y_i - f_j) . e_j / s_j
        P *= V
        if rows is None:
            ev.HZ += (P @ ev.Z1[cols]).astype(np.float64)
        else:
            ev.HZ[rows] += (P @ ev.Z1[cols]).astype(np.float64)
        ev.HtZ[cols] += (P.T @ Z1r).astype(np.float64)
        return skipped

    def _fix_degenerate_columns(
        self,
        U: np.ndarray,
        s: np.ndarray,
        F: np.ndarray,
        Z: np.ndarray,
        half_sq: np.ndarray,
        W: np.ndarray,
        idx: np.ndarray,
    ) -> np.ndarray:
        """Handle columns whose kernel sum vanishes (or underflows); return a no-gradient mask.

        ``U``, ``s``, ``F`` and the columns of ``W`` belong to the samples ``idx``.
        Gaussian: the column is recomputed exactly with a shifted exponent (softmax), so
        the value and gradient stay exact.  Quartic: no unmasked sample lies in the kernel
        support, the reconstruction is the nearest unmasked sample (the limit of Eq. (4)
        as the last neighbour leaves the support) and the term is locally constant.
        """
        no_grad = np.zeros(idx.size, dtype=bool)
        if self.kernel == "gaussian":
            bad = np.flatnonzero(s < math.exp(_GAUSS_FLOOR[self.dtype] + _GAUSS_MARGIN[self.dtype]))
        else:
            bad = np.flatnonzero(s <= 0.0)
        for k in bad:
            j = idx[k]
            neg_half_d = Z @ Z[j] - half_sq - half_sq[j]
            neg_half_d[self._masked_rows_of(j)] = -np.inf
            if self.kernel == "gaussian":
                w = np.exp(neg_half_d - neg_half_d.max())
                W[:, k] = w
                U[k] = w @ self.Y1_64
                s[k] = U[k, self.D]
            else:
                nearest = int(np.argmax(neg_half_d))
                U[k, : self.D] = self.Yc[nearest]
                s[k] = 1.0
                F[k] = self.Yc[nearest]
                no_grad[k] = True
        return no_grad

    # -- tiles -------------------------------------------------------------------------------
    def _tiles(self, Z: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]] | None:
        """Groups of nearby columns and the rows within reach; None if dense is cheaper.

        A grid over ``Z`` (cells of half the kernel radius, enlarged until they hold
        ``_TILE_MIN_OCCUPANCY`` samples on average) groups the columns; the rows of a
        group are those within ``radius + spread`` of its centre, ``spread`` being its
        farthest member from the centre, so they include every row within ``radius`` of
        any member.
        """
        N = self.N
        if self.method == "auto" and N <= _DENSE_MAX_N:
            return None
        lo = Z.min(axis=0)
        g = self.cell_size or _TILE_CELL * self.radius
        for _ in range(8):
            cell = np.floor((Z - lo) / g).astype(np.int64)
            dims = cell.max(axis=0) + 1
            if float(np.prod(dims.astype(np.float64))) > 2.0**62:
                g *= 2.0
                continue
            key = np.ravel_multi_index(tuple(cell.T), tuple(dims))
            _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
            if self.cell_size or _TILE_MIN_OCCUPANCY * counts.size <= N:
                break
            g *= math.sqrt(_TILE_MIN_OCCUPANCY * counts.size / N)
        order = np.argsort(inverse, kind="stable")
        starts = np.cumsum(counts) - counts
        Zs = Z[order]
        centre = 0.5 * (
            np.minimum.reduceat(Zs, starts, axis=0) + np.maximum.reduceat(Zs, starts, axis=0)
        )
        off = Zs - np.repeat(centre, counts, axis=0)
        spread = np.sqrt(np.maximum.reduceat(np.einsum("ij,ij->i", off, off), starts))
        near = cKDTree(Z).query_ball_point(centre, self.radius + spread, return_sorted=True)
        sizes = np.fromiter((len(n) for n in near), dtype=np.int64, count=len(near))
        self.last_fill = float(sizes @ counts) / (float(N) * N)
        if self.method == "auto" and self.last_fill > _TILE_MAX_FILL:
            return None
        tiles = []
        for k, members in enumerate(np.split(order, starts[1:])):
            rows = np.asarray(near[k], dtype=np.intp)
            cols = np.sort(members)
            chunk = max(1, _BLOCK_BYTES // (rows.size * self.dtype.itemsize))
            tiles += [(cols[a : a + chunk], rows) for a in range(0, cols.size, chunk)]
        return tiles


# ---------------------------------------------------------------------------------------
# Public functions
# ---------------------------------------------------------------------------------------
def _prepare(X, Y, kernel, leave_out, sequence_ids, periodic, periodic_width, caller):
    Y = check_array(Y, "Y", ndim=2, min_rows=2)
    X = check_array(X, "X", ndim=2, min_rows=2)
    if X.shape[0] != Y.shape[0]:
        raise ValueError(f"X and Y must have the same number of rows, got {X.shape} and {Y.shape}")
    validate_parameter_constraints(
        {"kernel": KERNEL, "leave_out": LEAVE_OUT},
        {"kernel": kernel, "leave_out": leave_out},
        caller_name=caller,
    )
    leave_out = int(leave_out)
    ids = check_sequence_ids(sequence_ids, X.shape[0])
    q = X.shape[1]
    periodic = check_periodic(periodic, q, caller)
    widths = check_periodic_width(periodic_width, periodic, caller)
    widths = {d: (DEFAULT_PERIODIC_WIDTH if w is None else w) for d, w in widths.items()}
    return X, Y, kernel, leave_out, ids, periodic, widths


def objective(
    X,
    Y,
    *,
    kernel: str = "gaussian",
    leave_out: int = 1,
    sequence_ids=None,
    periodic=None,
    periodic_width=DEFAULT_PERIODIC_WIDTH,
    dtype: str = "float64",
) -> tuple[float, np.ndarray]:
    """UKR reconstruction error with leave-K-out cross-validation, and its exact gradient.

    Computes ``R(X) = (1/N) sum_m ||y_m - f_m(x_m; X)||^2`` (Eq. (3) of Steffen et al.,
    IROS 2008, with the leave-K-out estimator ``f_m`` of their Eq. (4)) and ``dR/dX`` in
    matrix form: ``O(N^2 (q + D))`` time and ``O(N^2)`` memory up to ``N = 1024``; above,
    in blocks of columns (at most 32 MB per work buffer), and, where the latent points
    are spread beyond the kernel's reach, only against the rows within it (exact for
    the quartic kernel, Gaussian weights below ``exp(-50)`` dropped with a per-column
    guarantee of at most ``eps`` relative).  The kernel bandwidth
    is fixed at 1: scaling ``X`` is the same as changing the bandwidth.

    Parameters
    ----------
    X : array-like of shape (n_samples, n_components)
        Latent positions.
    Y : array-like of shape (n_samples, n_features)
        Observed data (e.g. hand postures), one sample per row.
    kernel : {"gaussian", "quartic"}, default="gaussian"
        ``k(d) = exp(-d/2)`` or ``k(d) = (1 - d)^2`` for ``d < 1`` (else 0), where ``d`` is
        the squared latent distance.
    leave_out : int, default=1
        ``K``: the reconstruction of sample ``m`` excludes the samples of the *same
        sequence* whose position differs from that of ``m`` by less than ``K`` (``K = 1``
        is leave-one-out, ``K = 0`` excludes nothing).  The position of a sample is its
        order of appearance among the rows of its sequence.
    sequence_ids : array-like of shape (n_samples,), default=None
        Integer sequence label of each sample; ``None`` means one single sequence.
    periodic : dict of {int: float}, default=None
        Periodic latent dimensions and their periods, e.g. ``{0: 1.0}``.
    periodic_width : float or dict of {int: float}, default=0.1
        Kernel width ``w`` of each periodic dimension as a fraction of its period; the
        distance term is ``(2 / s_p^2) (1 - cos(2 pi (x_i - x_j) / T))`` with
        ``s_p = 2 pi w``.
    dtype : {"float64", "float32"}, default="float64"
        Precision of the ``N x N`` work arrays.  ``float32`` is faster and half the
        memory, with a relative gradient error of about ``1e-5``.

    Returns
    -------
    value : float
        ``R(X)``.
    gradient : ndarray of shape (n_samples, n_components)
        ``dR/dX``.

    Notes
    -----
    Where the kernel sum of a column vanishes (the quartic kernel with no unmasked
    sample in its support), the reconstruction is the nearest unmasked sample, the limit
    of Eq. (4) as the last neighbour leaves the support, and that term has zero gradient.

    See Also
    --------
    objective_reference : the same quantity computed the plain way.

    Examples
    --------
    >>> import numpy as np
    >>> from shared.ukr import objective
    >>> t = np.linspace(0.0, 4.0, 30)[:, None]
    >>> Y = np.hstack([np.cos(t), np.sin(t)])
    >>> value, grad = objective(t, Y, leave_out=1)
    >>> grad.shape
    (30, 1)
    """
    validate_parameter_constraints({"dtype": DTYPE}, {"dtype": dtype}, caller_name="objective")
    X, Y, kernel, leave_out, ids, periodic, widths = _prepare(
        X, Y, kernel, leave_out, sequence_ids, periodic, periodic_width, "objective"
    )
    problem = _Problem(
        Y,
        kernel=kernel,
        leave_out=leave_out,
        sequence_ids=ids,
        embedding=_Embedding(X.shape[1], periodic, widths),
        dtype=np.dtype(dtype),
    )
    return problem(X)


def objective_reference(
    X,
    Y,
    *,
    kernel: str = "gaussian",
    leave_out: int = 1,
    sequence_ids=None,
    periodic=None,
    periodic_width=DEFAULT_PERIODIC_WIDTH,
) -> tuple[float, np.ndarray]:
    """Plain float64 implementation of :func:`objective` (the matrix form, written directly).

    Follows the notes' columns-as-samples formulas literally: dense distance and mask
    matrices, ``B = K / 1^T K``, ``Mm = Y^T (Y B - Y)``, ``P = -2 k'(D) / s`` masked,
    ``Q = P o (Mm - 1 1^T (Mm o B))``, ``S = Q + Q^T`` and
    ``dR/dx_l = -(1/N) sum_j S_lj d'(x_l - x_j)`` with ``d'`` the derivative of the
    per-dimension distance term.  It exists as the baseline the fast version is
    benchmarked and tested against.  It does not handle columns with a zero kernel sum.

    Parameters and returns are those of :func:`objective` (without ``dtype``).
    """
    X, Y, kernel, leave_out, ids, periodic, widths = _prepare(
        X, Y, kernel, leave_out, sequence_ids, periodic, periodic_width, "objective_reference"
    )
    N, q = X.shape
    dist = np.zeros((N, N))
    deriv = []  # d(distance term)/d(x_l - x_j) per latent dimension
    for a in range(q):
        diff = X[:, a][:, None] - X[:, a][None, :]
        if a in periodic:
            omega = 2.0 * math.pi / periodic[a]
            sp2 = (2.0 * math.pi * widths[a]) ** 2
            dist += (2.0 / sp2) * (1.0 - np.cos(omega * diff))
            deriv.append((2.0 * omega / sp2) * np.sin(omega * diff))
        else:
            dist += diff**2
            deriv.append(2.0 * diff)
    mask = np.ones((N, N))
    rows, cols = _Sequences(ids, N).masked_pairs(leave_out)
    mask[rows, cols] = 0.0
    if kernel == "gaussian":
        k = np.exp(-dist / 2.0)
        dk = -0.5 * k
    else:
        inside = dist < 1.0
        k = np.where(inside, (1.0 - dist) ** 2, 0.0)
        dk = np.where(inside, -2.0 * (1.0 - dist), 0.0)
    Kmat = k * mask
    s = Kmat.sum(axis=0)
    B = Kmat / s
    Yc = Y.T  # columns are samples
    Mm = Yc.T @ (Yc @ B - Yc)
    P = -2.0 * dk / s * mask
    ones = np.ones((N, 1))
    Q = P * (Mm - ones @ (ones.T @ (Mm * B)))
    S = Q + Q.T
    grad = np.empty((N, q))
    for a in range(q):
        grad[:, a] = -(1.0 / N) * (S * deriv[a]).sum(axis=1)
    E = Yc @ B - Yc
    return float((E**2).sum() / N), grad
