"""DAPG's human door-opening demonstrations: the upstream pickle (safely) or the npz.

The upstream file (``door-v0_demos.pickle``, hand_dapg) is a list of dicts of numpy
arrays. A pickle can run code, so :func:`load_pickle` uses an unpickler that admits only
the classes numpy arrays are made of and refuses every other global by name; the npz is
read with ``allow_pickle=False``. Both give the same :class:`DapgDemos`, checked for
shapes and finiteness; anything else raises :class:`DapgError` naming the file and what
is wrong.
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.errors import InputError

OBS_DIM = 39
ACTION_DIM = 28
QPOS_DIM = 30
MAX_BYTES = 256 * 2**20  # refuse anything larger before reading it

#: the only globals a numpy-array pickle needs (numpy 1.x and 2.x module paths)
_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
}


class DapgError(InputError):
    """A demonstrations file that cannot be read as DAPG door demonstrations."""


@dataclass(frozen=True)
class DapgDemo:
    """One demonstration: per env step (10 ms) its observation, action and reward."""

    observations: np.ndarray  # (T, 39)
    actions: np.ndarray  # (T, 28), normalised to [-1, 1] (values beyond are clipped)
    rewards: np.ndarray  # (T,)
    init_qpos: np.ndarray  # (30,)
    init_qvel: np.ndarray  # (30,)
    door_pos: np.ndarray  # (3,) door body position [m]: the task's parameter

    def __len__(self) -> int:
        return len(self.actions)


class _NumpyOnly(pickle.Unpickler):
    def find_class(self, module: str, name: str):  # noqa: ANN201 - pickle's signature
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise DapgError(f"refusing to load {module}.{name}: only numpy arrays are allowed")


def _checked(path: Path, i: int, obs, act, rew, qpos, qvel, door) -> DapgDemo:
    arrays = {}
    for name, value, shape in (
        ("observations", obs, (None, OBS_DIM)),
        ("actions", act, (None, ACTION_DIM)),
        ("rewards", rew, (None,)),
        ("init qpos", qpos, (QPOS_DIM,)),
        ("init qvel", qvel, (QPOS_DIM,)),
        ("door_body_pos", door, (3,)),
    ):
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiu":
            raise DapgError(f"{path}: demonstration {i}: {name} is not a numeric array")
        arr = value.astype(np.float64)
        if arr.ndim != len(shape) or any(
            w is not None and w != d for w, d in zip(shape, arr.shape, strict=True)
        ):
            want = "x".join("T" if w is None else str(w) for w in shape)
            raise DapgError(f"{path}: demonstration {i}: {name} has shape {arr.shape}, want {want}")
        if not np.all(np.isfinite(arr)):
            raise DapgError(f"{path}: demonstration {i}: {name} contains NaN or infinity")
        arrays[name] = arr
    n = {len(arrays[k]) for k in ("observations", "actions", "rewards")}
    if len(n) != 1 or 0 in n:
        raise DapgError(
            f"{path}: demonstration {i}: observations, actions, rewards differ in length"
        )
    return DapgDemo(
        arrays["observations"], arrays["actions"], arrays["rewards"],
        arrays["init qpos"], arrays["init qvel"], arrays["door_body_pos"],
    )  # fmt: skip


def _size_checked(path: Path) -> Path:
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise DapgError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if size > MAX_BYTES:
        raise DapgError(f"{path}: {size} bytes is more than the {MAX_BYTES} allowed")
    return path


def load_pickle(path: str | Path) -> list[DapgDemo]:
    """The upstream pickle, with nothing but numpy arrays admitted."""
    path = _size_checked(Path(path))
    try:
        with path.open("rb") as f:
            raw = _NumpyOnly(f).load()
    except DapgError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError,
            ImportError, IndexError, KeyError, MemoryError, RecursionError) as exc:  # fmt: skip
        raise DapgError(
            f"{path}: not a readable demonstrations pickle ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(raw, list) or not raw:
        raise DapgError(
            f"{path}: expected a non-empty list of demonstrations, got {type(raw).__name__}"
        )
    demos = []
    for i, d in enumerate(raw):
        init = d.get("init_state_dict") if isinstance(d, dict) else None
        if not isinstance(init, dict):
            raise DapgError(f"{path}: demonstration {i} has no init_state_dict")
        demos.append(_checked(
            path, i, d.get("observations"), d.get("actions"), d.get("rewards"),
            init.get("qpos"), init.get("qvel"), init.get("door_body_pos"),
        ))  # fmt: skip
    return demos


def load_npz(path: str | Path) -> list[DapgDemo]:
    """The plain-array copy (``door-v0-human-demos.npz``)."""
    path = _size_checked(Path(path))
    names = ("observations", "actions", "rewards", "lengths", "init_qpos", "init_qvel",
             "init_door_body_pos")  # fmt: skip
    try:
        # our own handle: np.load leaks its file when the zip is broken
        with path.open("rb") as f, np.load(f, allow_pickle=False) as raw:
            missing = [n for n in names if n not in raw.files]
            if missing:
                raise DapgError(f"{path}: missing arrays {', '.join(missing)}")
            a = {n: raw[n] for n in names}
    except DapgError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise DapgError(f"{path}: not a readable npz ({type(exc).__name__}: {exc})") from None
    lengths = a["lengths"]
    if lengths.ndim != 1 or lengths.dtype.kind not in "iu" or np.any(lengths <= 0):
        raise DapgError(f"{path}: lengths must be positive integers")
    if int(lengths.sum()) != len(a["actions"]) or len(a["init_qpos"]) != len(lengths):
        raise DapgError(f"{path}: lengths do not match the arrays (truncated?)")
    ends = np.cumsum(lengths)
    starts = ends - lengths
    return [
        _checked(path, i, a["observations"][s:e], a["actions"][s:e], a["rewards"][s:e],
                 a["init_qpos"][i], a["init_qvel"][i], a["init_door_body_pos"][i])
        for i, (s, e) in enumerate(zip(starts, ends, strict=True))
    ]  # fmt: skip


def load(path: str | Path) -> list[DapgDemo]:
    """Either file, by its suffix (``.pickle``/``.pkl`` or ``.npz``)."""
    path = Path(path)
    if path.suffix in (".pickle", ".pkl"):
        return load_pickle(path)
    if path.suffix == ".npz":
        return load_npz(path)
    raise DapgError(f"{path}: unknown demonstrations format (want .pickle or .npz)")


__all__ = ["DapgDemo", "DapgError", "load", "load_npz", "load_pickle"]
