"""The baseline of the demo report: a contextual ProMP with the cap radius as context.

A reviewer's first question about Manipulation Manifolds is "what does a standard
movement-primitive method achieve on the same task?". The standard answer is a
*contextual ProMP*:

1. every demonstration is **time-normalised** to phase 0..1 (its first sample is
   phase 0, its last phase 1: no temporal alignment between demonstrations);
2. a ProMP (``movement_primitives.promp.ProMP``, normalised Gaussian basis functions,
   ``n_weights_per_dim`` per joint) is fitted to each demonstration by ridge regression,
   giving one weight vector per demonstration (24 x ``n_weights_per_dim`` numbers);
3. the weight vectors are reduced to their principal components (at most one fewer
   than the demonstrations: a 240-D Gaussian cannot be estimated from 20 samples) and
   a Gaussian mixture (``gmr.GMM``, ``n_components`` small, seeded) is fitted to
   ``[radius, PCA scores]``;
4. for a new radius the GMM is **conditioned on the radius** (Gaussian mixture
   regression); the conditional mean weights give the movement
   ``trajectory(radius_cm, steps) -> (phase, postures (steps, 24))``.

The model has the ``evaluate(phase, radius_cm)`` / ``project_phase`` pair of a
:class:`shared.manifold.Manifold` (the very ``project_phase`` code: a 256-point phase grid
plus a parabolic refinement), so :func:`shared.evaluation.leave_one_radius_out` measures
it exactly like the manifolds (``services/demo/baseline.py`` does, side by side).

Example:
    >>> from shared.synthetic import make_dataset
    >>> ds = make_dataset(seed=0)
    >>> promp = ContextualProMP().fit(ds)
    >>> phase, q = promp.trajectory(2.25, steps=100)   # (100,), (100, 24) [rad]
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Iterable
from typing import Any

import numpy as np

from shared.dataset import Dataset, Demonstration, as_demonstrations
from shared.errors import InputError
from shared.manifold import Manifold
from shared.util import positive_float

FORMAT = "mm-contextual-promp"
FORMAT_VERSION = 1


class BaselineError(InputError):
    """Bad input to the baseline; the message names the parameter."""


def time_normalised_phase(seq: Demonstration) -> np.ndarray:
    """Phase 0..1 of each sample of ``seq``: its time, normalised to the first and last sample."""
    t = np.asarray(seq.time_s, dtype=np.float64)
    return (t - t[0]) / (t[-1] - t[0])


def _check_int(value: Any, name: str, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise BaselineError(f"{name} must be an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        bound = f">= {lo}" if hi is None else f"within {lo}..{hi}"
        raise BaselineError(f"{name} must be {bound}, got {value}")
    return int(value)


def _check_radius(radius_cm: Any) -> float:
    return positive_float(radius_cm, "radius_cm", BaselineError)


def _gmm_class() -> type:
    """``gmr.GMM``; gmr 2.0.3's ``mvn.py`` has an invalid escape sequence in a docstring,
    which Python reports when it compiles the file (first import only): a
    DeprecationWarning up to 3.11, a SyntaxWarning from 3.12."""
    with warnings.catch_warnings():
        for category in (DeprecationWarning, SyntaxWarning):
            warnings.filterwarnings("ignore", message=r"invalid escape sequence", category=category)
        from gmr import GMM
    return GMM


def _basis(promp: Any, phase: np.ndarray) -> np.ndarray:
    """The ProMP's normalised Gaussian basis at ``phase`` in [0, 1]: (n, n_weights_per_dim).

    The library's ``_rbfs_1d_sequence`` divides its argument in place by its maximum (it
    assumes sequences from 0 to 1): it gets a copy with 1 appended, which is dropped.
    """
    T = np.append(np.asarray(phase, dtype=np.float64), 1.0)
    return promp._rbfs_1d_sequence(T).T[:-1]


def _promp_weights(promp: Any, phase: np.ndarray, postures: np.ndarray, ridge: float) -> np.ndarray:
    """``ProMP.weights(T, Y, lmbda=ridge)``, solved per joint.

    The library builds the block-diagonal (24 n_w x 24 n) design matrix and takes a
    pseudo-inverse of its (24 n_w)^2 normal matrix; the blocks are all the same 1-D
    basis, so one n_w x n_w solve gives the same weights (tested) far faster.
    Layout as the library's: joint-major, ``w[d * n_w + j]``.
    """
    Phi = _basis(promp, phase)  # (n, n_w)
    A = Phi.T @ Phi + ridge * np.eye(Phi.shape[1])
    W = np.linalg.lstsq(A, Phi.T @ postures, rcond=None)[0]  # (n_w, D)
    return W.T.ravel()


class ContextualProMP:
    """A ProMP per demonstration, a GMM over [radius, weights], conditioned on the radius.

    Args:
        n_weights_per_dim: Gaussian basis functions per joint (the ProMP's resolution).
        n_components: mixture components of the GMM (1 = a linear-Gaussian model of the
            weights in the radius; more = a smooth piecewise blend). Capped at the number
            of distinct training radii.
        max_pca: at most this many principal components of the weights enter the GMM
            (also capped at demonstrations - 1).
        pca_variance: keep the fewest components that explain this fraction of the
            weights' variance (before the caps).
        ridge: ridge regularisation of the per-demonstration weight regression.
        random_state: seed of the GMM's initialisation (EM is deterministic after it).

    The model is not periodic: phase 0 is the first and phase 1 the last posture of a
    (time-normalised) demonstration.
    """

    #: like the paper manifold: phases 0 .. 1 inclusive, no wrap-around.
    is_periodic = False

    def __init__(
        self,
        n_weights_per_dim: int = 12,
        n_components: int = 2,
        *,
        max_pca: int = 8,
        pca_variance: float = 0.999,
        ridge: float = 1e-6,
        shrinkage: bool = False,
        random_state: int = 0,
    ) -> None:
        self.n_weights_per_dim = _check_int(n_weights_per_dim, "n_weights_per_dim", 2, 100)
        self.n_components = _check_int(n_components, "n_components", 1, 20)
        self.max_pca = _check_int(max_pca, "max_pca", 1)
        if not (isinstance(pca_variance, int | float) and 0 < pca_variance <= 1):
            raise BaselineError(f"pca_variance must be within (0, 1], got {pca_variance!r}")
        self.pca_variance = float(pca_variance)
        if not (isinstance(ridge, int | float) and math.isfinite(ridge) and ridge >= 0):
            raise BaselineError(f"ridge must be a finite number >= 0, got {ridge!r}")
        self.ridge = float(ridge)
        if not isinstance(shrinkage, bool):
            raise BaselineError(f"shrinkage must be True or False, got {shrinkage!r}")
        self.shrinkage = shrinkage
        self.random_state = _check_int(random_state, "random_state", 0)
        self.n_dims_: int | None = None
        self.n_context_ = 1
        self.radii_: list[float] = []
        self.fit_time_s_: float = float("nan")

    # --- fitting ------------------------------------------------------------------------
    def _promp(self, n_dims: int):
        from movement_primitives.promp import ProMP

        return ProMP(n_dims=n_dims, n_weights_per_dim=self.n_weights_per_dim)

    def fit(self, data: Dataset | Iterable[Demonstration]) -> ContextualProMP:
        """Fit to a Dataset or a list of Sequences (each with its ``radius_cm``)."""
        t0 = time.perf_counter()
        seqs = as_demonstrations(data, "data")
        dims = {s.postures.shape[1] for s in seqs}
        if len(dims) != 1:
            raise BaselineError(f"data: sequences have different posture sizes {sorted(dims)}")
        short = [s.sequence_id for s in seqs if len(s) < 3]
        if short:
            raise BaselineError(f"data: sequences {short} have fewer than 3 postures")
        if len(seqs) < 2:
            raise BaselineError(f"data needs at least 2 sequences, got {len(seqs)}")
        radius = np.array([float(s.radius_cm) for s in seqs])
        self.fit_contexts(
            [time_normalised_phase(s) for s in seqs], [s.postures for s in seqs], radius[:, None]
        )
        self.fit_time_s_ = time.perf_counter() - t0
        return self

    def fit_contexts(
        self, phases: list[np.ndarray], postures: list[np.ndarray], contexts: np.ndarray
    ) -> ContextualProMP:
        """Fit to movements given as phases (T_i,) in [0, 1] and postures (T_i, D), one
        context vector each (``contexts`` (S, c): the radius, a door position)."""
        GMM = _gmm_class()
        t0 = time.perf_counter()
        contexts = np.asarray(contexts, dtype=np.float64)
        if contexts.ndim != 2 or len(contexts) != len(postures) or len(phases) != len(postures):
            raise BaselineError("contexts must be (S, c), one row per movement")
        if len(postures) < 2:
            raise BaselineError(f"data needs at least 2 sequences, got {len(postures)}")
        n_dims = int(np.asarray(postures[0]).shape[1])
        promp = self._promp(n_dims)
        W = np.stack(
            [_promp_weights(promp, np.asarray(ph), np.asarray(q), self.ridge)
             for ph, q in zip(phases, postures, strict=True)]
        )  # fmt: skip  # (S, n_dims * n_weights_per_dim)
        n_context = contexts.shape[1]

        # PCA of the weights (a full-dimensional Gaussian needs more samples than we have).
        w_mean = W.mean(axis=0)
        _, sv, Vt = np.linalg.svd(W - w_mean, full_matrices=False)
        var = sv**2
        total = float(var.sum())
        explained = np.cumsum(var) / total if total > 0 else np.ones_like(var)
        k = int(np.searchsorted(explained, self.pca_variance) + 1)
        k = max(1, min(k, self.max_pca, len(postures) - 1, Vt.shape[0]))
        basis = Vt[:k]  # (k, n_weights)
        scores = (W - w_mean) @ basis.T  # (S, k)

        # Standardise [context, scores] so the GMM's EM and its regulariser see unit scales.
        Z = np.column_stack([contexts, scores])
        z_mean = Z.mean(axis=0)
        z_std = Z.std(axis=0)
        z_std[z_std <= 1e-12] = 1.0
        Zs = (Z - z_mean) / z_std
        n_comp = min(self.n_components, len(np.unique(contexts, axis=0)))
        gmm = GMM(n_components=n_comp, random_state=self.random_state)
        gmm.from_samples(Zs, init_params="kmeans++", oracle_approximating_shrinkage=self.shrinkage)
        # A small ridge keeps every component's covariance invertible.
        gmm.covariances = gmm.covariances + 1e-6 * np.eye(Zs.shape[1])[None]
        if not (np.all(np.isfinite(gmm.means)) and np.all(np.isfinite(gmm.covariances))):
            raise BaselineError("data: the GMM fit diverged (too few or degenerate sequences)")

        self.n_dims_ = n_dims
        self.n_context_ = n_context
        self.radii_ = sorted(set(contexts[:, 0].tolist())) if n_context == 1 else []
        self.n_sequences_ = len(postures)
        self.w_mean_ = w_mean
        self.basis_ = basis
        self.z_mean_ = z_mean
        self.z_std_ = z_std
        self.gmm_ = gmm
        self._promp_model = promp
        self.fit_time_s_ = time.perf_counter() - t0
        return self

    def _check_fitted(self) -> None:
        if self.n_dims_ is None:
            raise BaselineError("the ContextualProMP is not fitted (call fit first)")

    # --- conditioning ---------------------------------------------------------------------
    def weights(self, context: Any) -> np.ndarray:
        """Conditional mean ProMP weights at a context (the radius [cm], or a vector of
        ``n_context_`` values) by Gaussian mixture regression."""
        self._check_fitted()
        c = self.n_context_
        if c == 1:
            x = np.array([_check_radius(np.asarray(context, dtype=np.float64).reshape(-1)[0])])
        else:
            x = np.asarray(context, dtype=np.float64).reshape(-1)
            if x.shape != (c,) or not np.all(np.isfinite(x)):
                raise BaselineError(f"context must be {c} finite values, got {context!r}")
        xs = (x - self.z_mean_[:c]) / self.z_std_[:c]
        scores_s = self.gmm_.predict(np.arange(c), xs[None, :])[0]
        scores = scores_s * self.z_std_[c:] + self.z_mean_[c:]
        return self.w_mean_ + scores @ self.basis_

    def evaluate(self, phase: Any, radius_cm: Any) -> np.ndarray:
        """Posture(s) [rad] at ``phase`` (clipped to [0, 1]) and a scalar ``radius_cm``.

        Same shape convention as :meth:`shared.manifold.Manifold.evaluate`: (..., D).
        """
        self._check_fitted()
        r = np.asarray(radius_cm, dtype=np.float64)
        if self.n_context_ == 1 and r.ndim != 0:
            raise BaselineError("radius_cm must be a scalar (the model is conditioned on it)")
        if r.size != self.n_context_:
            raise BaselineError(
                f"the context must be {self.n_context_} values (the model is conditioned on it)"
            )
        p = np.asarray(phase, dtype=np.float64)
        if not np.all(np.isfinite(p)):
            raise BaselineError("phase contains NaN or infinity")
        flat = np.clip(p.reshape(-1), 0.0, 1.0)
        out = self._trajectory_at(flat, self.weights(r))
        return out.reshape(*p.shape, self.n_dims_)

    def _trajectory_at(self, phase: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """``ProMP.trajectory_from_weights`` at arbitrary phases in [0, 1], per joint."""
        Phi = _basis(self._promp_model, phase)  # (n, n_weights_per_dim)
        return Phi @ weights.reshape(self.n_dims_, self.n_weights_per_dim).T

    #: The exact phase alignment of the trainer's metric (256-point grid + parabolic
    #: refinement), run on this model's :meth:`evaluate`.
    project_phase = Manifold.project_phase

    def trajectory(self, radius_cm: float, steps: int = 100) -> tuple[np.ndarray, np.ndarray]:
        """One movement at ``radius_cm``: (phase (steps,) 0..1 inclusive, postures (steps, D))."""
        steps = _check_int(steps, "steps", 2)
        phase = np.linspace(0.0, 1.0, steps)
        self._check_fitted()
        context = _check_radius(radius_cm) if self.n_context_ == 1 else radius_cm
        return phase, self.evaluate(phase, context)

    # --- serialisation ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """A JSON-able document (lists of floats)."""
        self._check_fitted()
        g = self.gmm_
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "params": {
                "n_weights_per_dim": self.n_weights_per_dim,
                "n_components": self.n_components,
                "max_pca": self.max_pca,
                "pca_variance": self.pca_variance,
                "ridge": self.ridge,
                "shrinkage": self.shrinkage,
                "random_state": self.random_state,
            },
            "n_dims": self.n_dims_,
            "n_context": self.n_context_,
            "radii_cm": list(self.radii_),
            "n_sequences": self.n_sequences_,
            "w_mean": self.w_mean_.tolist(),
            "basis": self.basis_.tolist(),
            "z_mean": self.z_mean_.tolist(),
            "z_std": self.z_std_.tolist(),
            "gmm": {
                "priors": g.priors.tolist(),
                "means": g.means.tolist(),
                "covariances": g.covariances.tolist(),
            },
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> ContextualProMP:
        GMM = _gmm_class()
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
            raise BaselineError(f"doc: format must be {FORMAT!r}, got {got!r}")
        if doc.get("format_version") != FORMAT_VERSION:
            raise BaselineError(f"doc: unsupported format_version {doc.get('format_version')!r}")
        try:
            m = cls(**doc["params"])
            m.n_dims_ = int(doc["n_dims"])
            m.n_context_ = int(doc.get("n_context", 1))
            m.radii_ = [float(r) for r in doc["radii_cm"]]
            m.n_sequences_ = int(doc["n_sequences"])
            m.w_mean_ = np.asarray(doc["w_mean"], dtype=np.float64)
            m.basis_ = np.asarray(doc["basis"], dtype=np.float64)
            m.z_mean_ = np.asarray(doc["z_mean"], dtype=np.float64)
            m.z_std_ = np.asarray(doc["z_std"], dtype=np.float64)
            g = doc["gmm"]
            m.gmm_ = GMM(
                n_components=len(g["priors"]),
                priors=g["priors"],
                means=g["means"],
                covariances=g["covariances"],
                random_state=m.random_state,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise BaselineError(f"doc: malformed contextual ProMP document ({exc})") from None
        k = m.basis_.shape[0]
        if m.w_mean_.shape != (m.n_dims_ * m.n_weights_per_dim,) or m.z_mean_.shape != (
            k + m.n_context_,
        ):
            raise BaselineError("doc: array shapes do not match n_dims and n_weights_per_dim")
        m._promp_model = m._promp(m.n_dims_)
        return m


__all__ = [
    "BaselineError",
    "ContextualProMP",
    "time_normalised_phase",
]
