"""The baseline of the demo report: a contextual ProMP with the cap radius as context.

A reviewer's first question about Manipulation Manifolds is "what does a standard
movement-primitive method achieve on the same task?" (see the last section of
``/work/shared/notes/ukr-math.md``). The standard answer is a *contextual ProMP*:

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

:func:`leave_one_radius_out` computes the trainer's generalisation metric for it
(``services.trainer.evaluation.leave_one_radius_out``) the same way: without the
sequences of an inner radius ``r``, each held-out posture is phase-aligned by
projection onto the model's movement at radius ``r`` (the very
:meth:`shared.manifold.Manifold.project_phase` code: a 256-point phase grid plus a
parabolic refinement) and the RMS over postures and joints is reported [deg].
:func:`manifold_leave_one_radius_out` gives the manifold's numbers on the same
folds through the trainer's own ``build`` + ``evaluate``.

Example:
    >>> from shared.synthetic import make_dataset
    >>> ds = make_dataset(seed=0)
    >>> promp = ContextualProMP().fit(ds)
    >>> phase, q = promp.trajectory(2.25, steps=100)   # (100,), (100, 24) [rad]
    >>> errors = leave_one_radius_out(ds)              # {2.0: ..., 2.5: ..., 3.0: ...}
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from shared.dataset import Dataset
from shared.dataset import Sequence as DemoSequence
from shared.manifold import Manifold

FORMAT = "mm-contextual-promp"
FORMAT_VERSION = 1


class BaselineError(ValueError):
    """Bad input to the baseline; the message names the parameter."""


class PhaseModel(Protocol):
    """What the leave-one-radius-out metric needs of a model (a Manifold or a ProMP)."""

    def evaluate(self, phase: Any, radius_cm: Any) -> np.ndarray: ...

    def project_phase(self, postures: Any, radius_cm: float) -> tuple[np.ndarray, np.ndarray]: ...


def _sequences(data: Dataset | Iterable[DemoSequence], name: str = "dataset") -> list[DemoSequence]:
    if isinstance(data, Dataset):
        seqs = list(data.sequences)
    elif isinstance(data, DemoSequence):
        raise BaselineError(f"{name} must be a Dataset or a list of Sequences, got one Sequence")
    else:
        try:
            seqs = list(data)
        except TypeError:
            raise BaselineError(
                f"{name} must be a Dataset or a list of Sequences, got {type(data).__name__}"
            ) from None
    for i, s in enumerate(seqs):
        if not isinstance(s, DemoSequence):
            raise BaselineError(
                f"{name}[{i}] is a {type(s).__name__}, not a shared.dataset.Sequence"
            )
    if not seqs:
        raise BaselineError(f"{name} has no sequences")
    return seqs


def time_normalised_phase(seq: DemoSequence) -> np.ndarray:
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
    try:
        r = float(radius_cm)
    except (TypeError, ValueError):
        raise BaselineError(f"radius_cm must be a number, got {radius_cm!r}") from None
    if not (math.isfinite(r) and r > 0):
        raise BaselineError(f"radius_cm must be a positive finite number, got {radius_cm!r}")
    return r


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
        self.radii_: list[float] = []
        self.fit_time_s_: float = float("nan")

    # --- fitting ------------------------------------------------------------------------
    def _promp(self, n_dims: int):
        from movement_primitives.promp import ProMP

        return ProMP(n_dims=n_dims, n_weights_per_dim=self.n_weights_per_dim)

    def fit(self, data: Dataset | Iterable[DemoSequence]) -> ContextualProMP:
        """Fit to a Dataset or a list of Sequences (each with its ``radius_cm``)."""
        GMM = _gmm_class()
        t0 = time.perf_counter()
        seqs = _sequences(data, "data")
        dims = {s.postures.shape[1] for s in seqs}
        if len(dims) != 1:
            raise BaselineError(f"data: sequences have different posture sizes {sorted(dims)}")
        n_dims = dims.pop()
        short = [s.sequence_id for s in seqs if len(s) < 3]
        if short:
            raise BaselineError(f"data: sequences {short} have fewer than 3 postures")
        if len(seqs) < 2:
            raise BaselineError(f"data needs at least 2 sequences, got {len(seqs)}")
        promp = self._promp(n_dims)
        W = np.stack(
            [_promp_weights(promp, time_normalised_phase(s), s.postures, self.ridge) for s in seqs]
        )  # (S, n_dims * n_weights_per_dim)
        radius = np.array([float(s.radius_cm) for s in seqs])

        # PCA of the weights (a full-dimensional Gaussian needs more samples than we have).
        w_mean = W.mean(axis=0)
        _, sv, Vt = np.linalg.svd(W - w_mean, full_matrices=False)
        var = sv**2
        total = float(var.sum())
        explained = np.cumsum(var) / total if total > 0 else np.ones_like(var)
        k = int(np.searchsorted(explained, self.pca_variance) + 1)
        k = max(1, min(k, self.max_pca, len(seqs) - 1, Vt.shape[0]))
        basis = Vt[:k]  # (k, n_weights)
        scores = (W - w_mean) @ basis.T  # (S, k)

        # Standardise [radius, scores] so the GMM's EM and its regulariser see unit scales.
        Z = np.column_stack([radius, scores])
        z_mean = Z.mean(axis=0)
        z_std = Z.std(axis=0)
        z_std[z_std <= 1e-12] = 1.0
        Zs = (Z - z_mean) / z_std
        n_comp = min(self.n_components, len(set(radius.tolist())))
        gmm = GMM(n_components=n_comp, random_state=self.random_state)
        gmm.from_samples(Zs, init_params="kmeans++", oracle_approximating_shrinkage=self.shrinkage)
        # A small ridge keeps every component's covariance invertible.
        gmm.covariances = gmm.covariances + 1e-6 * np.eye(Zs.shape[1])[None]
        if not (np.all(np.isfinite(gmm.means)) and np.all(np.isfinite(gmm.covariances))):
            raise BaselineError("data: the GMM fit diverged (too few or degenerate sequences)")

        self.n_dims_ = n_dims
        self.radii_ = sorted(set(radius.tolist()))
        self.n_sequences_ = len(seqs)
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
    def weights(self, radius_cm: float) -> np.ndarray:
        """Conditional mean ProMP weights at ``radius_cm`` (Gaussian mixture regression)."""
        self._check_fitted()
        r = _check_radius(radius_cm)
        rs = (r - self.z_mean_[0]) / self.z_std_[0]
        scores_s = self.gmm_.predict(np.array([0]), np.array([[rs]]))[0]
        scores = scores_s * self.z_std_[1:] + self.z_mean_[1:]
        return self.w_mean_ + scores @ self.basis_

    def evaluate(self, phase: Any, radius_cm: Any) -> np.ndarray:
        """Posture(s) [rad] at ``phase`` (clipped to [0, 1]) and a scalar ``radius_cm``.

        Same shape convention as :meth:`shared.manifold.Manifold.evaluate`: (..., D).
        """
        self._check_fitted()
        r = np.asarray(radius_cm, dtype=np.float64)
        if r.ndim != 0:
            raise BaselineError("radius_cm must be a scalar (the model is conditioned on it)")
        p = np.asarray(phase, dtype=np.float64)
        if not np.all(np.isfinite(p)):
            raise BaselineError("phase contains NaN or infinity")
        flat = np.clip(p.reshape(-1), 0.0, 1.0)
        out = self._trajectory_at(flat, self.weights(float(r)))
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
        return phase, self.evaluate(phase, _check_radius(radius_cm))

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
        if m.w_mean_.shape != (m.n_dims_ * m.n_weights_per_dim,) or m.z_mean_.shape != (k + 1,):
            raise BaselineError("doc: array shapes do not match n_dims and n_weights_per_dim")
        m._promp_model = m._promp(m.n_dims_)
        return m


# --- leave-one-radius-out ---------------------------------------------------------------------
def _held_out_rms_deg(model: PhaseModel, held: list[DemoSequence], radius_cm: float) -> float:
    """The trainer's per-fold number: phase-align by projection at ``radius_cm``, RMS [deg]."""
    from services.trainer.evaluation import _rms_deg

    errs = []
    for s in held:
        phase, _ = model.project_phase(s.postures, radius_cm)
        errs.append(s.postures - model.evaluate(phase, radius_cm))
    return _rms_deg(np.vstack(errs))


def leave_one_radius_out_with(
    data: Dataset | Iterable[DemoSequence],
    fit: Callable[[list[DemoSequence]], PhaseModel],
) -> dict[float, float]:
    """The trainer's leave-one-radius-out loop for any model: ``{inner radius: RMS [deg]}``.

    ``fit(train_sequences)`` returns a model with ``evaluate(phase, radius_cm)`` and
    ``project_phase(postures, radius_cm)`` (a :class:`Manifold`, a :class:`ContextualProMP`).
    The folds, the alignment and the RMS are those of
    ``services.trainer.evaluation.leave_one_radius_out``.
    """
    seqs = _sequences(data)
    radii = sorted({float(s.radius_cm) for s in seqs})
    if len(radii) < 3:
        raise BaselineError(f"dataset needs at least 3 radii for leave-one-radius-out, got {radii}")
    out: dict[float, float] = {}
    for r in radii[1:-1]:
        train = [s for s in seqs if float(s.radius_cm) != r]
        held = [s for s in seqs if float(s.radius_cm) == r]
        out[r] = _held_out_rms_deg(fit(train), held, r)
    return out


def leave_one_radius_out(
    dataset: Dataset | Iterable[DemoSequence],
    *,
    n_weights_per_dim: int = 12,
    n_components: int = 2,
    random_state: int = 0,
    **kwargs: Any,
) -> dict[float, float]:
    """Leave-one-radius-out RMS error [deg] of the contextual ProMP, per inner radius.

    Computed exactly like the trainer's ``loro_rms_deg_r<r>`` (see the module docstring);
    ``kwargs`` go to :class:`ContextualProMP`.
    """
    ContextualProMP(n_weights_per_dim, n_components, random_state=random_state, **kwargs)

    def fit(train: list[DemoSequence]) -> ContextualProMP:
        return ContextualProMP(
            n_weights_per_dim, n_components, random_state=random_state, **kwargs
        ).fit(train)

    return leave_one_radius_out_with(dataset, fit)


@dataclass
class ManifoldLORO:
    """The manifold counterpart on the same folds, from the trainer's own evaluation."""

    method: str
    loro: dict[float, float]
    train_time_s: float
    loro_time_s: float
    metrics: dict[str, float]


def manifold_leave_one_radius_out(
    dataset: Dataset | Iterable[DemoSequence],
    method: str,
    config: Any = None,
    *,
    max_iter: int | None = None,
) -> ManifoldLORO:
    """Build the manifold with the trainer and evaluate it the trainer's way.

    This is ``services.trainer.construction.build`` + ``services.trainer.evaluation.evaluate``
    (including its choice of keeping the full model's radius scale for the structured
    folds), so the numbers are the ones the trainer stores with the manifold.
    """
    from services.trainer.construction import METHODS, build
    from services.trainer.evaluation import evaluate

    if method not in METHODS:
        raise BaselineError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    seqs = _sequences(dataset)
    if len({float(s.radius_cm) for s in seqs}) < 3:
        raise BaselineError("dataset needs at least 3 radii for leave-one-radius-out")
    c = build(seqs, method, config, max_iter=max_iter)
    ev = evaluate(c, seqs, config=config, max_iter=max_iter)
    return ManifoldLORO(
        method=method,
        loro=dict(ev.loro),
        train_time_s=float(c.train_time_s),
        loro_time_s=float(ev.metrics.get("loro_time_s", float("nan"))),
        metrics=dict(ev.metrics),
    )


# --- turning success, side by side ---------------------------------------------------------
def _cycle_s(seqs: list[DemoSequence]) -> float:
    return float(np.mean([s.time_s[-1] - s.time_s[0] for s in seqs]))


def turning_comparison(
    session: Any,
    dataset: Dataset | Iterable[DemoSequence],
    *,
    cycles: int = 3,
    steps: int = 100,
    hand: str = "rh",
    held_out: bool = True,
    demonstrator: bool = True,
    promp_kwargs: dict[str, Any] | None = None,
    manifold_methods: tuple[str, ...] = ("paper", "structured"),
    max_iter: int | None = None,
) -> list[dict[str, Any]]:
    """Open-loop turning of each model's movement at the true radius, through the physics.

    For every radius of the dataset, the models fitted on all of it (``trained``); with
    ``held_out`` also, for every inner radius ``r``, the models fitted without the
    sequences of ``r`` (``held out``: the generalisation that LORO measures in joint
    space). Each movement is played with :func:`shared.playback.play` for ``cycles``
    cycles of the mean demonstration duration at that radius. ``demonstrator`` adds the
    scripted demonstrator's own cycle (``CapTurnCycle``) as a reference.

    The dataset should be one recorded through the physics (``manifolds record``):
    the synthetic datasets are not movements of the simulated hand.
    Rows: ``radius_cm, model, fit ("trained" / "held out" / "-"), turned_deg_per_cycle
    (mean), turned_deg_min (worst cycle), grasp_fraction, clamped_deg``.
    """
    from services.trainer.construction import build
    from shared.playback import play

    seqs = _sequences(dataset)
    by_radius: dict[float, list[DemoSequence]] = {}
    for s in seqs:
        by_radius.setdefault(float(s.radius_cm), []).append(s)
    radii = sorted(by_radius)
    kwargs = dict(promp_kwargs or {})

    def models(train: list[DemoSequence]) -> dict[str, Any]:
        out: dict[str, Any] = {"promp": ContextualProMP(**kwargs).fit(train)}
        for method in manifold_methods:
            out[method] = build(train, method, max_iter=max_iter).manifold
        return out

    rows: list[dict[str, Any]] = []

    def run(name: str, fit: str, r: float, phase: np.ndarray | None, q: np.ndarray) -> None:
        res = play(
            session, q, r, phases=phase, cycles=cycles, cycle_s=_cycle_s(by_radius[r]), hand=hand
        )
        rows.append(
            {
                "radius_cm": r,
                "model": name,
                "fit": fit,
                "turned_deg_per_cycle": res.mean_turned_deg,
                "turned_deg_min": min(res.turned_deg_per_cycle),
                "grasp_fraction": res.grasp_fraction,
                "clamped_deg": res.clamped_deg,
            }
        )

    full = models(seqs)
    for r in radii:
        if demonstrator:
            from shared.capturn import CapTurnCycle

            _, q = CapTurnCycle(cap_radius_cm=r).postures(rate_hz=50)
            run("demonstrator", "-", r, np.arange(len(q)) / len(q), q)
        for name, model in full.items():
            phase, q = model.trajectory(r, steps)
            run(name, "trained", r, phase, q)
    if held_out:
        for r in radii[1:-1]:
            for name, model in models([s for s in seqs if float(s.radius_cm) != r]).items():
                phase, q = model.trajectory(r, steps)
                run(name, "held out", r, phase, q)
    return rows


__all__ = [
    "BaselineError",
    "ContextualProMP",
    "ManifoldLORO",
    "PhaseModel",
    "leave_one_radius_out",
    "leave_one_radius_out_with",
    "manifold_leave_one_radius_out",
    "time_normalised_phase",
    "turning_comparison",
]
