"""The scripted demonstrator: seeded, human-like variation."""

from __future__ import annotations

import numpy as np

from services.datasource.demonstrator import demonstration
from shared import hand_model as hm
from shared.scene import open_posture


def test_same_seed_same_targets_and_seeds_differ() -> None:
    start = open_posture()
    a = demonstration(2.0, seed=5, start_posture=start)
    b = demonstration(2.0, seed=5, start_posture=start)
    c = demonstration(2.0, seed=6, start_posture=start)
    np.testing.assert_array_equal(a.targets, b.targets)
    assert a.cycle == b.cycle
    assert a.cycle != c.cycle
    assert not np.allclose(a.targets[: len(c.targets)][:100], c.targets[:100])


def test_targets_are_in_range_and_start_where_the_lead_in_ends() -> None:
    start = open_posture()
    d = demonstration(3.0, seed=1, start_posture=start)
    assert np.all(d.targets >= hm.JOINT_RANGES[:, 0]) and np.all(d.targets <= hm.JOINT_RANGES[:, 1])
    np.testing.assert_allclose(d.lead_in[0], start)
    np.testing.assert_allclose(d.lead_in[-1], d.targets[0])
    assert 1.9 < d.duration_s < 2.6


def test_no_variation_is_the_ideal_cycle() -> None:
    d = demonstration(2.5, seed=3, start_posture=open_posture(), variation=0.0)
    np.testing.assert_allclose(d.targets, d.cycle.postures(250.0)[1], atol=1e-12)
