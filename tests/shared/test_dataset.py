"""The dataset file: round trip, numpy-only readability, atomic write, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from shared.dataset import Dataset, DatasetError, Demonstration


def _dataset(n_seq: int = 4, seed: int = 0) -> Dataset:
    rng = np.random.default_rng(seed)
    seqs = [
        Demonstration(
            sequence_id=i,
            radius_cm=1.5 + 0.5 * (i // 2),
            postures=rng.normal(size=(30 + i, 24)),
            time_s=np.arange(30 + i) * 0.07,
            cap_angle=np.linspace(0.0, 0.2 + 0.01 * i, 30 + i),
            seed=100 + i,
        )
        for i in range(n_seq)
    ]
    return Dataset(seqs, seed=seed, demonstrator_version="test-1")


def test_roundtrip_and_numpy_only(tmp_path):
    ds = _dataset()
    path = ds.save(tmp_path / "demos.npz")
    back = Dataset.load(path)
    assert [s.sequence_id for s in back.sequences] == [0, 1, 2, 3]
    for a, b in zip(ds.sequences, back.sequences, strict=True):
        np.testing.assert_array_equal(a.postures, b.postures)
        np.testing.assert_array_equal(a.cap_angle, b.cap_angle)
        assert a.radius_cm == b.radius_cm and a.seed == b.seed
    assert back.demonstrator_version == "test-1"
    with np.load(path, allow_pickle=False) as raw:  # readable with numpy alone
        assert raw["postures"].shape == (sum(30 + i for i in range(4)), 24)
        assert list(raw["seq_radius_cm"]) == [1.5, 1.5, 2.0, 2.0]
    rows = back.summary()
    assert [r["sequences"] for r in rows] == [2, 2]
    assert not list(tmp_path.glob(".*.tmp"))


def test_same_content_same_bytes():
    a, b = _dataset(), _dataset()
    b.created = a.created
    assert a.to_bytes() == b.to_bytes()


def test_truncated_and_wrong_files_are_rejected(tmp_path):
    data = _dataset().to_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="cut.npz"):
        Dataset.load(tmp_path / "cut.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(DatasetError, match="missing array"):
        Dataset.load(tmp_path / "other.npz")
    with pytest.raises(DatasetError, match="No such file"):
        Dataset.load(tmp_path / "absent.npz")


def test_bad_sequences_name_the_field():
    rng = np.random.default_rng(1)
    good = dict(sequence_id=0, radius_cm=2.0, postures=rng.normal(size=(5, 24)),
                time_s=np.arange(5.0), cap_angle=np.zeros(5))  # fmt: skip
    bad_postures = good["postures"].copy()
    bad_postures[3, 4] = np.nan
    cases = [
        (dict(postures=rng.normal(size=(5, 23))), "shape"),
        (dict(postures=bad_postures), "posture 3"),
        (dict(time_s=np.zeros(5)), "time_s"),
        (dict(cap_angle=np.zeros(4)), "cap_angle"),
        (dict(radius_cm=-1.0), "radius_cm"),
    ]
    for change, message in cases:
        with pytest.raises(DatasetError, match=message):
            Demonstration(**{**good, **change})
    with pytest.raises(DatasetError, match="unique"):
        Dataset([Demonstration(**good), Demonstration(**good)])
