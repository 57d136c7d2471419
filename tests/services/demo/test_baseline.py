"""The demo's baseline comparison: the ProMP's generalisation number is the trainer's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.demo.baseline import manifold_leave_one_radius_out, promp_leave_one_radius_out
from shared.construction import ConstructionError, build
from shared.dataset import DatasetError
from shared.evaluation import evaluate, leave_one_radius_out
from shared.promp import BaselineError, ContextualProMP

MAX_ITER = 30  # enough to compare the loops, not for good manifolds


def test_promp_loro_is_finite_for_each_inner_radius(synthetic_dataset) -> None:
    out = promp_leave_one_radius_out(synthetic_dataset)
    assert sorted(out) == synthetic_dataset.radii[1:-1]
    for r, err in out.items():
        assert math.isfinite(err) and 0 < err < 5.0, (r, err)
    assert promp_leave_one_radius_out(synthetic_dataset) == out  # seeded: the same numbers again


def test_the_trainers_metric_is_the_one_loop(small_dataset) -> None:
    # evaluate() stores loro_rms_deg_r<r>; the same loop with the same fit gives them
    c = build(small_dataset, "paper", max_iter=MAX_ITER)
    stored = evaluate(c, small_dataset.sequences, max_iter=MAX_ITER).metrics
    got = leave_one_radius_out(
        small_dataset,
        lambda train: build(train, "paper", max_iter=MAX_ITER, min_per_radius=1).manifold,
    )
    assert sorted(got) == small_dataset.radii[1:-1]
    for r, value in got.items():
        assert value == pytest.approx(stored[f"loro_rms_deg_r{r:g}"], rel=1e-12)


def test_promp_loro_goes_through_the_one_loop(small_dataset) -> None:
    def fit(train):
        return ContextualProMP(10, 1).fit(train)

    assert promp_leave_one_radius_out(small_dataset, n_weights_per_dim=10, n_components=1) == (
        leave_one_radius_out(small_dataset, fit)
    )


def test_manifold_counterpart_on_the_same_folds(small_dataset) -> None:
    res = manifold_leave_one_radius_out(small_dataset, "structured", max_iter=MAX_ITER)
    assert sorted(res.loro) == small_dataset.radii[1:-1]
    assert all(math.isfinite(v) and v > 0 for v in res.loro.values())
    assert res.train_time_s > 0 and res.loro_time_s > 0
    assert res.metrics["loro_rms_deg"] == pytest.approx(np.mean(list(res.loro.values())))


def test_bad_input(small_dataset) -> None:
    two_radii = [s for s in small_dataset.sequences if s.radius_cm in (1.5, 2.0)]
    with pytest.raises(DatasetError, match="at least 3 radii"):
        promp_leave_one_radius_out(two_radii)
    with pytest.raises(DatasetError, match="at least 3 radii"):
        manifold_leave_one_radius_out(two_radii, "paper")
    with pytest.raises(ConstructionError, match="method"):
        manifold_leave_one_radius_out(small_dataset, "magic")
    with pytest.raises(BaselineError, match="n_components"):
        promp_leave_one_radius_out(small_dataset, n_components=0)
    with pytest.raises(DatasetError, match="dataset"):
        promp_leave_one_radius_out(None)
