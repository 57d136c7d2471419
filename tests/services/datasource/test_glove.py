"""Glove logs and calibration: formats, the mapping to joints, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.datasource import glove
from shared import hand_model as hm
from tests.utils import REPO

EXAMPLES = REPO / "examples" / "glove"


def _known_postures(n: int = 50, seed: int = 0) -> np.ndarray:
    """Joint angles a glove can express with the default calibration (defaults stay 0)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(hm.JOINT_RANGES[:, 0], hm.JOINT_RANGES[:, 1], size=(n, 24))
    for joint, rule in glove.default_calibration()["joints"].items():
        if "default" in rule:
            q[:, hm.joint_index(joint)] = rule["default"]
    return q


@pytest.mark.parametrize("fmt", ["csv", "jsonl"])
def test_generated_log_comes_out_as_the_known_postures(tmp_path: Path, fmt: str) -> None:
    cal = glove.Calibration.from_dict(glove.default_calibration())
    q = _known_postures()
    raw = np.round(cal.invert(q))  # a glove reports integer counts
    log = glove.GloveLog(t=np.arange(len(q)) * 0.01, sensors=raw)
    path = tmp_path / f"log.{fmt}"
    (glove.write_csv if fmt == "csv" else glove.write_jsonl)(log, path)
    back = glove.read_log(path)
    np.testing.assert_allclose(back.t, log.t)
    out = cal.apply(back.sensors)
    # Quantisation to counts: half a count of the largest gain.
    tol = 0.5 * np.abs(cal.matrix).max() + 1e-9
    np.testing.assert_allclose(out, q, atol=tol)


def test_couplings_sums_and_defaults() -> None:
    data = glove.default_calibration()
    data["joints"]["FFJ0"] = {"couple": "FFJ1", "gain": hm.DISTAL_COUPLING}
    data["joints"]["MFJ3"] = {"sensors": {"MIDDLE_INDEX_ABD": 0.001, "RING_MIDDLE_ABD": 0.001}}
    data["joints"]["THJ2"] = {"default": 0.1}
    cal = glove.Calibration.from_dict(data)
    raw = np.full((1, glove.N_SENSORS), 100.0)
    q = cal.apply(raw)[0]
    assert q[hm.joint_index("FFJ0")] == pytest.approx(
        hm.DISTAL_COUPLING * q[hm.joint_index("FFJ1")]
    )
    assert q[hm.joint_index("MFJ3")] == pytest.approx(0.2)
    assert q[hm.joint_index("THJ2")] == pytest.approx(0.1)


def test_the_example_files_load() -> None:
    cal = glove.Calibration.load(EXAMPLES / "calibration.json")
    for name in ("cap-turning-r2.5.csv", "cap-turning-r2.5-head.jsonl"):
        log = glove.read_log(EXAMPLES / name)
        assert len(log) >= 50
        q = cal.apply(log.sensors)
        assert q.shape == (len(log), 24)


def _csv(rows: list[str]) -> str:
    return "\n".join([",".join(["t", *glove.SENSOR_NAMES]), *rows]) + "\n"


ROW = ",".join(["0.0"] + ["100"] * 22)
ROW2 = ",".join(["0.01"] + ["100"] * 22)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (_csv([ROW, ROW2[: len(ROW2) // 2]]), r":3: expected 23 values"),  # truncated line
        (_csv([ROW, ROW2.replace("100", "nan", 1)]), r":3: THUMB_ROT is NaN"),
        (_csv([ROW, ROW2.replace("100", "x", 1)]), r":3: THUMB_ROT is not a number"),
        (_csv([ROW, ROW]), r"t must increase"),
        (_csv([ROW]), r"at least 2 samples"),
        ("t,THUMB_ROT\n0,1\n", r":1: header .* missing"),
        ("", r"empty"),
    ],
)
def test_bad_csv_logs_name_the_line(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(glove.GloveError, match=match):
        glove.read_log(path)


def test_bad_jsonl_logs_name_the_line(tmp_path: Path) -> None:
    good = json.dumps({"t": 0.0, "sensors": [1] * 22})
    cases = [
        (good + '\n{"t": 0.01, "sens', ":2: not JSON"),
        (good + '\n{"t": 0.01, "sensors": [1, 2]}', ":2: sensors must be 22"),
        (good + '\n{"t": 0.01, "sensors": {"INDEX_MCP": 1}}', ":2: sensors missing"),
        (good + '\n{"t": NaN, "sensors": ' + json.dumps([1] * 22) + "}", ":2: t is NaN"),
    ]
    for text, match in cases:
        path = tmp_path / "bad.jsonl"
        path.write_text(text)
        with pytest.raises(glove.GloveError, match=match):
            glove.read_log(path)


def test_bad_calibrations_name_the_field() -> None:
    base = glove.default_calibration()

    def broken(edit) -> dict:
        data = json.loads(json.dumps(base))
        edit(data)
        return data

    cases = [
        (lambda d: d["joints"].pop("THJ0"), "does not cover the joints THJ0"),
        (
            lambda d: d["joints"].update(FFJ2={"sensor": "ELBOW"}),
            r"joints.FFJ2.sensor: unknown sensor",
        ),
        (lambda d: d["joints"].update(FFJ2={"sensor": "INDEX_MCP", "gain": None}), r"FFJ2.gain"),
        (lambda d: d["joints"].update(XXJ1={"default": 0}), r"joints.XXJ1: unknown joint"),
        (
            lambda d: d["joints"].update(
                FFJ1={"couple": "FFJ0", "gain": 1}, FFJ0={"couple": "FFJ1", "gain": 1}
            ),
            "cycle",
        ),
        (lambda d: d.update(format="other"), '"format"'),
        (lambda d: d["joints"].update(FFJ2={"default": 0, "sensor": "INDEX_MCP"}), "exactly one"),
    ]
    for edit, match in cases:
        with pytest.raises(glove.GloveError, match=match):
            glove.Calibration.from_dict(broken(edit))
