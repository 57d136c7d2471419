"""The in-process sweep: the goals it checks and its command line."""

from __future__ import annotations

import json

import pytest

from services.controller import sweep as S
from services.controller.settings import ControllerSettings


def test_needed_degrees_uses_the_nearest_trained_radius():
    demo = {1.5: 6.0, 2.0: 20.0, 2.5: 8.0}
    assert S.needed_degrees(1.5, demo) == pytest.approx(3.6)
    assert S.needed_degrees(2.1, demo) == pytest.approx(12.0)
    assert S.needed_degrees(2.25, demo) == pytest.approx(12.0)  # a tie: the larger
    assert S.needed_degrees(3.0, demo) == pytest.approx(4.8)  # beyond: the last one


def test_row_verdicts():
    good = S.Row(2.0, 2.15, 2.15, [13.0, 12.5], needed_deg=12.4)
    assert good.radius_ok and good.forward and good.degrees_ok
    off = S.Row(2.0, 2.25, 2.25, [13.0, -1.0], needed_deg=12.4)
    assert not off.radius_ok and not off.forward and not off.degrees_ok
    failed = S.Row(2.0, None, None, [], 12.4, error="grasp failed")
    assert not (failed.radius_ok or failed.forward or failed.degrees_ok)


def test_meets_the_goals_at_intermediate_radii(structured_manifold, default_dataset):
    """Issue 8's goals on the small manifold, at radii it has no data for (regression guard)."""
    demo = S.demonstrated_degrees(default_dataset)
    assert set(demo) == {1.5, 2.0, 2.5, 3.0, 3.5} and all(d > 3.0 for d in demo.values())
    rows = S.sweep(structured_manifold, [1.75, 2.75, 3.25], 2, demo, ControllerSettings())
    for row in rows:
        assert row.error is None and len(row.degrees) == 2
        assert row.radius_ok and row.forward and row.degrees_ok, row
    assert "radius within 0.2 cm: 3/3" in S.table("structured", rows)


def test_cli(default_dataset, tmp_path, capsys):
    path = tmp_path / "ds.npz"
    default_dataset.save(path)
    code = S.main(["--dataset", str(path), "--methods", "structured", "--radii", "2.5",
                   "--cycles", "1", "--json"])  # fmt: skip
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["structured"][0]["radius_cm"] == 2.5
    with pytest.raises(SystemExit) as exc:  # refused before any work
        S.main(["--dataset", str(path), "--radii", "9"])
    assert exc.value.code == 2 and "--radii" in capsys.readouterr().err
    assert S.main(["--dataset", str(tmp_path / "missing.npz")]) == 2
    assert "cannot read dataset" in capsys.readouterr().err
