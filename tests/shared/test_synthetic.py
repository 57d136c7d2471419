"""The synthetic cap-turning-like datasets: seeded, shaped like the paper's recordings."""

from __future__ import annotations

import numpy as np

from shared.dataset import Dataset
from shared.synthetic import DEFAULT_RADII, ideal_posture, main, make_dataset


def test_default_like_shape_and_determinism():
    ds = make_dataset(seed=7)
    assert ds.radii == list(DEFAULT_RADII)
    assert len(ds.sequences) == 25
    assert all(30 <= len(s) <= 45 for s in ds.sequences)
    again = make_dataset(seed=7)
    for a, b in zip(ds.sequences, again.sequences, strict=True):
        np.testing.assert_array_equal(a.postures, b.postures)
    other = make_dataset(seed=8)
    assert not np.array_equal(ds.sequences[0].postures, other.sequences[0].postures)


def test_imperfect_return_and_radius_dependence():
    ds, phases = make_dataset(seed=1, return_phases=True)
    for s, ph in zip(ds.sequences, phases, strict=True):
        assert np.all(np.diff(ph) > 0)  # the time warp is monotone
        assert 0.85 < ph[-1] - ph[0] < 0.97  # stops short of closing the cycle
        assert np.degrees(np.max(np.abs(s.postures[-1] - s.postures[0]))) > 2.0
    # amplitude/offset depend smoothly on the radius
    d1 = np.abs(ideal_posture(0.3, 2.0) - ideal_posture(0.3, 2.5)).max()
    d2 = np.abs(ideal_posture(0.3, 2.0) - ideal_posture(0.3, 2.05)).max()
    assert d1 > 0.01 and d2 < d1 / 5


def test_cli_writes_a_loadable_file(tmp_path, capsys):
    path = tmp_path / "d.npz"
    assert main([str(path), "--per-radius", "2", "--radii", "1.5", "2.5"]) == 0
    ds = Dataset.load(path)
    assert ds.radii == [1.5, 2.5] and len(ds.sequences) == 4
