"""The demo report says how well the real-time turns' controller kept up, and warns when
the machine was too busy for them (the turns then fail for the machine, not the method)."""

from __future__ import annotations

from services.demo import report


def results(rates: list[float | None], clock: str = "realtime", error_at: int | None = None):
    turns = [
        {"true_radius_cm": 1.5 + 0.25 * i, "error": "refused" if i == error_at else None,
         "command_rate_hz": r}
        for i, r in enumerate(rates)
    ]  # fmt: skip
    return {"turns": {"methods": {"paper": turns[:2], "structured": turns[2:]}},
            "system": {"turn_clock": clock, "physics_speed": 4.0}}  # fmt: skip


def test_fed_turns_get_their_rates_and_no_warning() -> None:
    r = results([240.0, 230.0, 210.0, 245.0])
    assert report.command_rates(r) == (235.0, 210.0)
    assert not report.starved(r)
    note = report._feed_note(r)
    assert "median 235 commands a second" in note and "least 210" in note
    assert "short of CPU" not in note


def test_starved_real_time_turns_are_flagged() -> None:
    r = results([104.0, 90.0, 120.0, 76.0])  # main's demo before b76adbe
    assert report.starved(r)
    assert "short of CPU for the real-time turns" in report._feed_note(r)


def test_lockstep_turns_are_never_starved_and_failed_turns_do_not_count() -> None:
    assert not report.starved(results([100.0, 100.0, 100.0, 100.0], clock="lockstep"))
    # the refused turn's rate (none) is left out; the others decide
    r = results([240.0, None, 230.0, 250.0], error_at=1)
    assert report.command_rates(r) == (240.0, 230.0)
    assert report.command_rates({"turns": {"methods": {}}, "system": {}}) is None
    assert report._feed_note({"turns": {"methods": {}}, "system": {}}) == ""
