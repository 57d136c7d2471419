"""DAPG's demonstrations: both vendored files agree; nothing but numpy arrays is unpickled."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from shared import dapg
from shared.tasks import door_opening as door

PICKLE = door.DEMONSTRATIONS_DIR / "door-v0_demos.pickle"
NPZ = door.DEMONSTRATIONS_DIR / "door-v0-human-demos.npz"


def test_the_pickle_and_the_npz_hold_the_same_25_demonstrations() -> None:
    a, b = dapg.load(PICKLE), dapg.load(NPZ)
    assert len(a) == len(b) == 25
    assert sum(len(d) for d in a) == 6729
    assert min(len(d) for d in a) >= 223 and max(len(d) for d in a) <= 300
    for x, y in zip(a, b, strict=True):
        for name in ("observations", "actions", "rewards", "init_qpos", "door_pos"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=name)


class _Exploit:
    """Pickles to a call of os.system: what a hostile demonstrations file would hold."""

    def __reduce__(self):
        return (os.system, ("touch /tmp/mm-dapg-pwned",))


def test_a_pickle_that_would_run_code_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "evil.pickle"
    path.write_bytes(pickle.dumps([{"observations": _Exploit()}]))
    marker = Path("/tmp/mm-dapg-pwned")
    marker.unlink(missing_ok=True)
    with pytest.raises(dapg.DapgError, match=r"refusing to load (posix|os)\.system"):
        dapg.load(path)
    assert not marker.exists()


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda raw: raw[: len(raw) // 2], "not a readable demonstrations pickle"),
        (lambda raw: b"", "not a readable demonstrations pickle"),
        (lambda raw: pickle.dumps({"not": "a list"}), "expected a non-empty list"),
        (lambda raw: pickle.dumps([{"observations": np.zeros((3, 39))}]), "no init_state_dict"),
    ],
    ids=["truncated", "empty", "wrong-container", "missing-fields"],
)
def test_broken_pickles_name_the_problem(tmp_path: Path, mutate, message: str) -> None:
    path = tmp_path / "bad.pickle"
    path.write_bytes(mutate(PICKLE.read_bytes()))
    with pytest.raises(dapg.DapgError, match=message):
        dapg.load(path)


def _npz(path: Path, **override: np.ndarray) -> Path:
    with np.load(NPZ) as raw:
        arrays = {k: raw[k] for k in raw.files}
    arrays.update(override)
    np.savez(path, **arrays)
    return path


def test_wrong_shapes_non_finite_values_and_truncation_are_refused(tmp_path: Path) -> None:
    with np.load(NPZ) as raw:
        obs, lengths = raw["observations"], raw["lengths"]
    bad = obs.copy()
    bad[5, 3] = np.nan
    with pytest.raises(dapg.DapgError, match="demonstration 0: observations contains NaN"):
        dapg.load(_npz(tmp_path / "nan.npz", observations=bad))
    with pytest.raises(dapg.DapgError, match=r"observations has shape \(\d+, 38\), want Tx39"):
        dapg.load(_npz(tmp_path / "shape.npz", observations=obs[:, :38]))
    with pytest.raises(dapg.DapgError, match="lengths do not match"):
        dapg.load(_npz(tmp_path / "short.npz", lengths=lengths + 1))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(NPZ.read_bytes()[:100_000])
    with pytest.raises(dapg.DapgError, match="not a readable npz"):
        dapg.load(cut)
    with pytest.raises(dapg.DapgError, match="unknown demonstrations format"):
        dapg.load(tmp_path / "demos.csv")
    with pytest.raises(dapg.DapgError, match="cannot read"):
        dapg.load(tmp_path / "missing.npz")
