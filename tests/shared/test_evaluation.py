"""Evaluation: same metrics for both methods, LORO per inner radius, table and figures."""

from __future__ import annotations

import numpy as np
import pytest

from services.trainer import figures
from shared import evaluation as E


@pytest.fixture(scope="module")
def evaluations(built, small_dataset):
    return {m: E.evaluate(c, small_dataset.sequences) for m, c in built.items()}


def test_metrics_of_both_methods(evaluations):
    keys = {
        "loo_rms_deg", "loro_rms_deg", "border_jump_deg", "step_median_deg", "monotonic_fraction",
        "monotonic_sequences", "monotonic_step_fraction", "train_time_s", "loro_time_s",
        "eval_time_s",
    }  # fmt: skip
    for method, ev in evaluations.items():
        assert keys <= set(ev.metrics), method
        assert all(np.isfinite(v) for v in ev.metrics.values())
        assert 0.3 < ev.metrics["loo_rms_deg"] < 5.0  # noise is 0.5 deg per joint
        assert ev.metrics["monotonic_fraction"] == 1.0


def test_loro_for_each_inner_radius(evaluations):
    for ev in evaluations.values():
        assert sorted(ev.loro) == [2.0, 2.5]  # radii 1.5 .. 3.0: the inner ones
        assert "loro_rms_deg_r2" in ev.metrics and "loro_rms_deg_r2.5" in ev.metrics
        assert all(0.2 < e < 6.0 for e in ev.loro.values())


def test_border_jump_and_steps(evaluations):
    paper, structured = evaluations["paper"].metrics, evaluations["structured"].metrics
    assert paper["border_jump_deg"] > 3 * structured["border_jump_deg"]
    # the periodic manifold's last step is of the order of an ordinary step
    assert structured["border_jump_deg"] < 4 * structured["step_median_deg"]


def test_loo_matches_a_direct_computation(built, small_dataset):
    m = built["paper"].manifold
    u = m.ukr
    X, Y, ids = u.X_, u.Y_, u.sequence_ids_
    d2 = ((X[:, None, :] - X[None, :, :]) ** 2).sum(-1)
    K = np.exp(-d2 / 2)
    np.fill_diagonal(K, 0.0)
    F = K @ Y / K.sum(1, keepdims=True)
    direct = np.degrees(np.sqrt(np.mean((Y - F) ** 2)))
    assert E.loo_rms_deg(m) == pytest.approx(direct, rel=1e-9)
    # every sample keeps the id of the sequence it came from, in dataset order
    expected = np.concatenate([np.full(len(s), s.sequence_id) for s in small_dataset.sequences])
    np.testing.assert_array_equal(ids, expected)


def test_table_and_figures(evaluations, built, tmp_path):
    metrics = {m: ev.metrics for m, ev in evaluations.items()}
    text = E.table(metrics)
    assert "| metric" in text and "paper" in text and "structured" in text
    assert "LORO at r = 2.5 cm" in text
    png = figures.evaluation_table(metrics)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    paths = figures.write(tmp_path, "x", built["structured"].manifold, metrics)
    assert [p.name for p in paths] == ["x-latent.png", "x-evaluation.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in paths)
