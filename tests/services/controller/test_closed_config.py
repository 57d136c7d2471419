"""ClosedLoopConfig from JSON (the tuning commands' ``--config`` / ``--space``): fields
checked by name and type before any trial runs."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from services.controller.closed_loop import ClosedLoopConfig, config_from_json
from shared.errors import InputError

ROOT = Path(__file__).resolve().parents[3]


def test_overrides_keep_the_other_defaults():
    config = config_from_json('{"lift_lead": 0.03, "localise": false, "max_regrasps": 2}')
    assert (config.lift_lead, config.localise, config.max_regrasps) == (0.03, False, 2)
    assert config.back_hold_deg == ClosedLoopConfig().back_hold_deg
    assert config_from_json("{}") == ClosedLoopConfig()


def test_an_int_serves_for_a_float():
    config = config_from_json('{"tip_force_limit_n": 6}')
    assert config.tip_force_limit_n == 6.0 and isinstance(config.tip_force_limit_n, float)
    assert config_from_json('{"guard_deg": 1e999}').guard_deg == math.inf


@pytest.mark.parametrize(
    ("text", "field", "says"),
    [
        ('{"lift_lead": "0.03"}', "lift_lead", "valid number"),
        ('{"lift_lead": true}', "lift_lead", "valid number"),
        ('{"localise": 1}', "localise", "valid boolean"),
        ('{"max_regrasps": 2.5}', "max_regrasps", "valid integer"),
        ('{"lift_leed": 0.03}', "lift_leed", "not a ClosedLoopConfig field"),
        ("[0.03]", None, "object"),
        ('{"lift_lead": 0.03', None, "Invalid JSON"),
    ],
)
def test_bad_config_names_the_field(text, field, says):
    with pytest.raises(InputError, match=says) as caught:
        config_from_json(text)
    assert caught.value.field == field
    if field:
        assert str(caught.value).startswith(f"{field}: ")


@pytest.mark.parametrize(
    ("script", "args", "says"),
    [
        ("cap_closed_ablation.py", ["--config", '{"back_hold_deg": "2"}'],
         "--config: back_hold_deg: Input should be a valid number"),
        ("cap_closed_trace.py", ["--seed", "0", "--config", '{"nope": 1}'],
         "--config: nope: not a ClosedLoopConfig field"),
        ("cap_closed_search.py", ["--space", '{"lift_lead": [0.03, "x"]}'],
         "--space: lift_lead: Input should be a valid number (got 'x')"),
        ("cap_closed_search.py", ["--space", '{"lift_lead": [0.03]}', "--draws", "0"],
         "--draws and --trials must be at least 1"),
    ],
)  # fmt: skip
def test_the_tuning_commands_refuse_a_bad_config_before_any_trial(script, args, says):
    # no store runs here: the command must stop before it asks one for a manifold
    run = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *args],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
        env={"PATH": "/usr/bin:/bin", "MM_STORE_URL": "http://127.0.0.1:9"},
    )  # fmt: skip
    assert run.returncode == 2, run.stderr
    assert says in run.stderr
    assert "Traceback" not in run.stderr
