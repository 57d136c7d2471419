"""The demonstration dataset: sequences of physics-corrected hand postures.

One ``.npz`` file that any tool can read with numpy alone
(``np.load(path, allow_pickle=False)``); docs/dataset.md describes every array.
Per sample (``N`` rows, all sequences concatenated in order):

* ``postures``   (N, 24) float64, joint angles [rad] in ``JOINT_NAMES`` order
* ``sequence``   (N,)    int64, index into the per-sequence arrays
* ``time_s``     (N,)    float64, sample time within its sequence [s]
* ``cap_angle``  (N,)    float64, cap angle at the sample [rad], unwrapped, 0 at start

Per sequence (``S`` entries): ``seq_id`` int64, ``seq_radius_cm`` float64,
``seq_seed`` int64, ``seq_source`` str, ``seq_turned_deg`` float64.
Metadata: ``joint_names`` (24,) str, ``meta`` a JSON string with ``format``,
``format_version``, ``task``, ``seed``, ``demonstrator_version``, ``created``.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from shared.errors import InputError
from shared.hand_model import JOINT_NAMES, N_JOINTS
from shared.keys import DEFAULT_TASK
from shared.util import atomic_write_bytes

FORMAT = "mm-dataset"
FORMAT_VERSION = 1


class DatasetError(InputError):
    """A dataset file or sequence that is malformed; the message names the field."""


@dataclass(frozen=True)
class Demonstration:
    """One demonstration: a movement cycle sampled to ``n`` postures."""

    sequence_id: int
    radius_cm: float
    postures: np.ndarray  # (n, 24) [rad]
    time_s: np.ndarray  # (n,) [s]
    cap_angle: np.ndarray  # (n,) [rad]
    seed: int = 0
    source: str = "scripted"

    def __post_init__(self) -> None:
        postures = np.asarray(self.postures, dtype=np.float64)
        n = len(postures)
        if postures.ndim != 2 or postures.shape[1] != N_JOINTS:
            raise DatasetError(
                f"sequence {self.sequence_id}: postures must have shape (n, {N_JOINTS}), "
                f"got {postures.shape}"
            )
        if n < 2:
            raise DatasetError(f"sequence {self.sequence_id}: needs at least 2 postures, got {n}")
        for name in ("time_s", "cap_angle"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (n,):
                raise DatasetError(
                    f"sequence {self.sequence_id}: {name} must have shape ({n},), got {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise DatasetError(f"sequence {self.sequence_id}: {name} contains NaN or inf")
            object.__setattr__(self, name, arr)
        if not np.all(np.isfinite(postures)):
            bad = int(np.argwhere(~np.isfinite(postures))[0, 0])
            raise DatasetError(f"sequence {self.sequence_id}: posture {bad} contains NaN or inf")
        if not np.all(np.diff(self.time_s) > 0):
            raise DatasetError(f"sequence {self.sequence_id}: time_s must be strictly increasing")
        if not (np.isfinite(self.radius_cm) and self.radius_cm > 0):
            raise DatasetError(f"sequence {self.sequence_id}: radius_cm must be positive")
        object.__setattr__(self, "postures", postures)

    @property
    def turned_deg(self) -> float:
        """Cap angle gained over the sequence [deg]."""
        return float(np.degrees(self.cap_angle[-1] - self.cap_angle[0]))

    def __len__(self) -> int:
        return len(self.postures)


@dataclass
class Dataset:
    sequences: list[Demonstration]
    task: str = DEFAULT_TASK
    seed: int | None = None
    demonstrator_version: str = ""
    created: str = field(default_factory=lambda: datetime.now(UTC).isoformat(timespec="seconds"))

    def __post_init__(self) -> None:
        ids = [s.sequence_id for s in self.sequences]
        if len(set(ids)) != len(ids):
            raise DatasetError("sequence ids must be unique")

    # --- views used by the trainer --------------------------------------------------
    @property
    def radii(self) -> list[float]:
        return sorted({s.radius_cm for s in self.sequences})

    def by_radius(self) -> dict[float, list[Demonstration]]:
        groups: dict[float, list[Demonstration]] = {}
        for s in self.sequences:
            groups.setdefault(s.radius_cm, []).append(s)
        return dict(sorted(groups.items()))

    def stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(postures (N, 24), sequence index (N,), radius per sample (N,))."""
        postures = np.concatenate([s.postures for s in self.sequences])
        index = np.concatenate([np.full(len(s), i) for i, s in enumerate(self.sequences)])
        radius = np.concatenate([np.full(len(s), s.radius_cm) for s in self.sequences])
        return postures, index, radius

    def summary(self) -> list[dict[str, Any]]:
        """Per radius: sequences, postures, cap degrees turned (min / mean)."""
        rows = []
        for radius, seqs in self.by_radius().items():
            turned = [s.turned_deg for s in seqs]
            rows.append(
                {
                    "radius_cm": radius,
                    "sequences": len(seqs),
                    "postures": sum(len(s) for s in seqs),
                    "postures_min": min(len(s) for s in seqs),
                    "postures_max": max(len(s) for s in seqs),
                    "turned_deg_min": float(min(turned)),
                    "turned_deg_mean": float(np.mean(turned)),
                }
            )
        return rows

    # --- file format ----------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        if not self.sequences:
            raise DatasetError("a dataset needs at least one sequence")
        postures, index, _ = self.stacked()
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "task": self.task,
            "seed": self.seed,
            "demonstrator_version": self.demonstrator_version,
            "created": self.created,
        }
        return {
            "postures": postures,
            "sequence": index.astype(np.int64),
            "time_s": np.concatenate([s.time_s for s in self.sequences]),
            "cap_angle": np.concatenate([s.cap_angle for s in self.sequences]),
            "seq_id": np.array([s.sequence_id for s in self.sequences], dtype=np.int64),
            "seq_radius_cm": np.array([s.radius_cm for s in self.sequences], dtype=np.float64),
            "seq_seed": np.array([s.seed for s in self.sequences], dtype=np.int64),
            "seq_source": np.array([s.source for s in self.sequences], dtype=str),
            "seq_turned_deg": np.array([s.turned_deg for s in self.sequences], dtype=np.float64),
            "joint_names": np.array(JOINT_NAMES, dtype=str),
            "meta": np.array(json.dumps(meta, sort_keys=True)),
        }

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez_compressed(buf, **self.to_arrays())
        return buf.getvalue()

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write atomically (temp file in the same folder, then rename)."""
        return atomic_write_bytes(path, self.to_bytes())

    @classmethod
    def from_bytes(cls, data: bytes, *, name: str = "<bytes>") -> Dataset:
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise DatasetError(f"{name}: not a readable dataset file ({exc})") from None
        return cls.from_arrays(arrays, name=name)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Dataset:
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise DatasetError(f"{path}: {exc.strerror}") from None
        return cls.from_bytes(data, name=str(path))

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray], *, name: str = "<arrays>") -> Dataset:
        required = (
            "postures", "sequence", "time_s", "cap_angle", "seq_id", "seq_radius_cm",
            "seq_seed", "seq_source", "joint_names", "meta",
        )  # fmt: skip
        missing = [k for k in required if k not in a]
        if missing:
            raise DatasetError(f"{name}: missing array(s) {', '.join(missing)}")
        try:
            meta = json.loads(str(a["meta"]))
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{name}: meta is not JSON ({exc})") from None
        if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
            raise DatasetError(
                f"{name}: unsupported format {meta.get('format')!r} "
                f"version {meta.get('format_version')!r} (expected {FORMAT} {FORMAT_VERSION})"
            )
        if tuple(a["joint_names"].tolist()) != JOINT_NAMES:
            raise DatasetError(f"{name}: joint_names differ from the hand model's joint order")
        index = a["sequence"]
        n_seq = len(a["seq_id"])
        for k in ("seq_radius_cm", "seq_seed", "seq_source"):
            if len(a[k]) != n_seq:
                raise DatasetError(f"{name}: {k} has {len(a[k])} entries, seq_id has {n_seq}")
        n = len(a["postures"])
        for k in ("sequence", "time_s", "cap_angle"):
            if len(a[k]) != n:
                raise DatasetError(f"{name}: {k} has {len(a[k])} rows, postures has {n}")
        if n and (index.min() < 0 or index.max() >= n_seq or np.any(np.diff(index) < 0)):
            raise DatasetError(f"{name}: sequence index must be sorted and within 0..{n_seq - 1}")
        sequences = []
        for i in range(n_seq):
            rows = index == i
            sequences.append(
                Demonstration(
                    sequence_id=int(a["seq_id"][i]),
                    radius_cm=float(a["seq_radius_cm"][i]),
                    postures=a["postures"][rows],
                    time_s=a["time_s"][rows],
                    cap_angle=a["cap_angle"][rows],
                    seed=int(a["seq_seed"][i]),
                    source=str(a["seq_source"][i]),
                )
            )
        return cls(
            sequences=sequences,
            task=str(meta.get("task", DEFAULT_TASK)),
            seed=meta.get("seed"),
            demonstrator_version=str(meta.get("demonstrator_version", "")),
            created=str(meta.get("created", "")),
        )


def as_demonstrations(
    data: Dataset | Iterable[Demonstration], name: str = "dataset"
) -> list[Demonstration]:
    """The demonstrations of a Dataset or of an iterable of them; DatasetError otherwise."""
    if isinstance(data, Dataset):
        seqs = list(data.sequences)
    elif isinstance(data, Demonstration):
        raise DatasetError(f"{name} must be a Dataset or a list of Demonstrations, got one")
    else:
        try:
            seqs = list(data)
        except TypeError:
            raise DatasetError(
                f"{name} must be a Dataset or a list of Demonstrations, got {type(data).__name__}"
            ) from None
    for i, s in enumerate(seqs):
        if not isinstance(s, Demonstration):
            raise DatasetError(
                f"{name}[{i}] is a {type(s).__name__}, not a shared.dataset.Demonstration"
            )
    if not seqs:
        raise DatasetError(f"{name} has no sequences")
    return seqs
