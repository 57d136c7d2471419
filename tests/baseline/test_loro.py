"""Leave-one-radius-out: the ProMP's number is computed exactly like the trainer's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.trainer.construction import build
from services.trainer.evaluation import leave_one_radius_out as trainer_loro
from shared.baseline import (
    BaselineError,
    ContextualProMP,
    leave_one_radius_out,
    leave_one_radius_out_with,
    manifold_leave_one_radius_out,
)

MAX_ITER = 30  # enough for the comparison of the two loops, not for good manifolds


def test_promp_loro_is_finite_for_each_inner_radius(dataset) -> None:
    out = leave_one_radius_out(dataset)
    assert sorted(out) == dataset.radii[1:-1]
    for r, err in out.items():
        assert math.isfinite(err) and 0 < err < 5.0, (r, err)
    assert leave_one_radius_out(dataset) == out  # seeded: the same numbers again


def test_the_generic_loop_reproduces_the_trainers_metric(small_dataset) -> None:
    seqs = small_dataset.sequences
    expected, _ = trainer_loro(seqs, "paper", None, max_iter=MAX_ITER)
    got = leave_one_radius_out_with(
        small_dataset, lambda train: build(train, "paper", max_iter=MAX_ITER).manifold
    )
    assert got.keys() == expected.keys()
    for r in expected:
        assert got[r] == pytest.approx(expected[r], rel=1e-12)


def test_promp_loro_goes_through_the_generic_loop(small_dataset) -> None:
    def fit(train):
        return ContextualProMP(10, 1).fit(train)

    assert leave_one_radius_out(small_dataset, n_weights_per_dim=10, n_components=1) == (
        leave_one_radius_out_with(small_dataset, fit)
    )


def test_manifold_counterpart_on_the_same_folds(small_dataset) -> None:
    res = manifold_leave_one_radius_out(small_dataset, "structured", max_iter=MAX_ITER)
    assert sorted(res.loro) == small_dataset.radii[1:-1]
    assert all(math.isfinite(v) and v > 0 for v in res.loro.values())
    assert res.train_time_s > 0 and res.loro_time_s > 0
    assert res.metrics["loro_rms_deg"] == pytest.approx(np.mean(list(res.loro.values())))


def test_bad_input(small_dataset) -> None:
    two_radii = [s for s in small_dataset.sequences if s.radius_cm in (1.5, 2.0)]
    with pytest.raises(BaselineError, match="at least 3 radii"):
        leave_one_radius_out(two_radii)
    with pytest.raises(BaselineError, match="at least 3 radii"):
        manifold_leave_one_radius_out(two_radii, "paper")
    with pytest.raises(BaselineError, match="method"):
        manifold_leave_one_radius_out(small_dataset, "magic")
    with pytest.raises(BaselineError, match="n_components"):
        leave_one_radius_out(small_dataset, n_components=0)
    with pytest.raises(BaselineError, match="dataset"):
        leave_one_radius_out(None)
