"""Data-glove logs (CyberGlove II, 22 sensors) and their calibration to the 24 hand joints.

Formats (docs/glove-log.md):

* CSV: a header ``t`` plus the 22 sensor names of :data:`SENSOR_NAMES` (any
  order), one sample per line; ``#`` lines are comments.
* JSON lines (``.jsonl``/``.ndjson``): one object per line,
  ``{"t": 0.01, "sensors": [22 numbers]}`` in :data:`SENSOR_NAMES` order, or
  ``{"t": 0.01, "sensors": {"INDEX_MCP": 120, ...}}`` with all 22 names.

``t`` is in seconds and strictly increasing; sensor values are raw glove units
(0-255 on a CyberGlove II). A calibration (JSON) maps them to joint angles::

    {"format": "mm-glove-calibration", "version": 1,
     "joints": {"FFJ2": {"sensor": "INDEX_MCP", "gain": 0.0123, "offset": -0.2},
                "FFJ3": {"sensors": {"MIDDLE_INDEX_ABD": -0.01}, "offset": 0.3},
                "FFJ0": {"couple": "FFJ1", "gain": 1.14},
                "MFJ3": {"default": 0.0}, ...}}

Every one of the 24 joints needs exactly one rule: ``sensor`` (+ ``gain``,
``offset``), ``sensors`` (a weighted sum + ``offset``), ``couple`` (another
joint times ``gain`` + ``offset``) or ``default`` (a constant). Angles are
clamped to the joint ranges.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared import hand_model as hm
from shared.errors import InputError

SENSOR_NAMES: tuple[str, ...] = (
    "THUMB_ROT", "THUMB_MCP", "THUMB_IP", "THUMB_ABD",
    "INDEX_MCP", "INDEX_PIP", "INDEX_DIP",
    "MIDDLE_MCP", "MIDDLE_PIP", "MIDDLE_DIP", "MIDDLE_INDEX_ABD",
    "RING_MCP", "RING_PIP", "RING_DIP", "RING_MIDDLE_ABD",
    "PINKY_MCP", "PINKY_PIP", "PINKY_DIP", "PINKY_RING_ABD",
    "PALM_ARCH", "WRIST_PITCH", "WRIST_YAW",
)  # fmt: skip
N_SENSORS = len(SENSOR_NAMES)
CALIBRATION_FORMAT = "mm-glove-calibration"


class GloveError(InputError):
    """A malformed glove log or calibration; the message names the file, line or field."""


@dataclass(frozen=True)
class GloveLog:
    """Samples of a glove log: times (n,) [s] and raw sensor values (n, 22)."""

    t: np.ndarray
    sensors: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return len(self.t)


# --- logs ------------------------------------------------------------------------------
def read_log(path: str | Path) -> GloveLog:
    """Read a CSV or JSON-lines glove log (chosen by suffix; ``.csv`` or ``.jsonl``/``.ndjson``)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise GloveError(f"{path}: cannot read the glove log ({exc})") from None
    if path.suffix.lower() in (".jsonl", ".ndjson", ".json"):
        return parse_jsonl(text, str(path))
    return parse_csv(text, str(path))


def parse_csv(text: str, name: str = "<csv>") -> GloveLog:
    lines = [(i, line) for i, line in enumerate(text.splitlines(), 1)]
    lines = [(i, ln) for i, ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise GloveError(f"{name}: empty glove log")
    header_no, header_line = lines[0]
    header = [h.strip() for h in next(csv.reader(io.StringIO(header_line)))]
    expected = {"t", *SENSOR_NAMES}
    missing = sorted(expected - set(header))
    unknown = sorted(set(header) - expected)
    if missing or unknown or len(header) != len(set(header)):
        raise GloveError(
            f"{name}:{header_no}: header must name t and the {N_SENSORS} sensors once each"
            + (f"; missing {', '.join(missing)}" if missing else "")
            + (f"; unknown {', '.join(unknown)}" if unknown else "")
        )
    col = {h: k for k, h in enumerate(header)}
    order = [col["t"]] + [col[s] for s in SENSOR_NAMES]
    rows = []
    for lineno, line in lines[1:]:
        cells = next(csv.reader(io.StringIO(line)))
        if len(cells) != len(header):
            raise GloveError(
                f"{name}:{lineno}: expected {len(header)} values, got {len(cells)} (truncated line?)"
            )
        rows.append(_numbers([cells[k] for k in order], f"{name}:{lineno}", ["t", *SENSOR_NAMES]))
    return _finish(rows, name)


def parse_jsonl(text: str, name: str = "<jsonl>") -> GloveLog:
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        where = f"{name}:{lineno}"
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise GloveError(f"{where}: not JSON ({exc.msg}; truncated line?)") from None
        if not isinstance(obj, dict) or "t" not in obj or "sensors" not in obj:
            raise GloveError(f'{where}: expected an object with "t" and "sensors"')
        sensors = obj["sensors"]
        if isinstance(sensors, dict):
            missing = [s for s in SENSOR_NAMES if s not in sensors]
            unknown = sorted(set(sensors) - set(SENSOR_NAMES))
            if missing or unknown:
                raise GloveError(
                    f"{where}: sensors "
                    + (f"missing {', '.join(missing)}" if missing else "")
                    + (f" unknown {', '.join(unknown)}" if unknown else "")
                )
            sensors = [sensors[s] for s in SENSOR_NAMES]
        if not isinstance(sensors, list) or len(sensors) != N_SENSORS:
            raise GloveError(f"{where}: sensors must be {N_SENSORS} values")
        rows.append(_numbers([obj["t"], *sensors], where, ["t", *SENSOR_NAMES]))
    return _finish(rows, name)


def _numbers(values: list, where: str, names: list[str]) -> list[float]:
    out = []
    for value, field in zip(values, names, strict=True):
        try:
            if isinstance(value, bool):
                raise ValueError
            x = float(value)
        except (TypeError, ValueError):
            raise GloveError(f"{where}: {field} is not a number ({value!r})") from None
        if not math.isfinite(x):
            raise GloveError(f"{where}: {field} is NaN or infinite")
        out.append(x)
    return out


def _finish(rows: list[list[float]], name: str) -> GloveLog:
    if len(rows) < 2:
        raise GloveError(f"{name}: a glove log needs at least 2 samples, got {len(rows)}")
    arr = np.array(rows)
    t = arr[:, 0]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise GloveError(f"{name}: sample {bad[0] + 2}: t must increase strictly")
    return GloveLog(t=t - t[0], sensors=arr[:, 1:], source=name)


def write_csv(log: GloveLog, path: str | Path, decimals: int = 0) -> Path:
    """Write a log as CSV (raw values rounded to ``decimals``)."""
    path = Path(path)
    out = io.StringIO()
    out.write("# CyberGlove II log, raw sensor units; t in seconds\n")
    out.write(",".join(["t", *SENSOR_NAMES]) + "\n")
    for t, row in zip(log.t, log.sensors, strict=True):
        cells = [f"{t:.4f}"] + [f"{v:.{decimals}f}" for v in row]
        out.write(",".join(cells) + "\n")
    path.write_text(out.getvalue(), encoding="utf-8")
    return path


def write_jsonl(log: GloveLog, path: str | Path, decimals: int = 0) -> Path:
    path = Path(path)
    lines = [
        json.dumps({"t": round(float(t), 4), "sensors": [round(float(v), decimals) for v in row]})
        for t, row in zip(log.t, log.sensors, strict=True)
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


# --- calibration ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Calibration:
    """Linear sensor -> joint mapping; see the module docstring for the file format."""

    matrix: np.ndarray  # (24, 22) sensor weights
    offset: np.ndarray  # (24,)
    couplings: tuple[tuple[int, int, float], ...]  # (joint, source joint, gain) in order

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise GloveError(f"{path}: cannot read the calibration ({exc})") from None
        except json.JSONDecodeError as exc:
            raise GloveError(f"{path}: not JSON ({exc})") from None
        return cls.from_dict(data, str(path))

    @classmethod
    def from_dict(cls, data: object, name: str = "<calibration>") -> Calibration:
        if not isinstance(data, dict) or data.get("format") != CALIBRATION_FORMAT:
            raise GloveError(f'{name}: "format" must be "{CALIBRATION_FORMAT}"')
        if data.get("version") != 1:
            raise GloveError(f'{name}: unsupported "version" {data.get("version")!r} (expected 1)')
        joints = data.get("joints")
        if not isinstance(joints, dict):
            raise GloveError(f'{name}: "joints" must be an object with one rule per joint')
        unknown = sorted(set(joints) - set(hm.JOINT_NAMES))
        if unknown:
            raise GloveError(f"{name}: joints.{unknown[0]}: unknown joint")
        missing = [j for j in hm.JOINT_NAMES if j not in joints]
        if missing:
            raise GloveError(
                f"{name}: the calibration does not cover the joints {', '.join(missing)} "
                '(give each a "sensor", "sensors", "couple" or "default" rule)'
            )
        matrix = np.zeros((hm.N_JOINTS, N_SENSORS))
        offset = np.zeros(hm.N_JOINTS)
        couples: dict[int, tuple[int, float]] = {}
        for joint, rule in joints.items():
            where = f"{name}: joints.{joint}"
            j = hm.joint_index(joint)
            if not isinstance(rule, dict):
                raise GloveError(f"{where}: must be an object")
            kinds = [k for k in ("sensor", "sensors", "couple", "default") if k in rule]
            if len(kinds) != 1:
                raise GloveError(
                    f'{where}: needs exactly one of "sensor", "sensors", "couple", "default"'
                )
            allowed = {kinds[0], "gain", "offset"} if kinds[0] != "default" else {"default"}
            extra = sorted(set(rule) - allowed)
            if extra:
                raise GloveError(f"{where}.{extra[0]}: not allowed with {kinds[0]!r}")
            kind = kinds[0]
            if kind == "default":
                offset[j] = _finite(rule["default"], f"{where}.default")
                continue
            offset[j] = _finite(rule.get("offset", 0.0), f"{where}.offset")
            gain = _finite(rule.get("gain", 1.0), f"{where}.gain")
            if kind == "sensor":
                matrix[j, _sensor(rule["sensor"], f"{where}.sensor")] = gain
            elif kind == "sensors":
                if not isinstance(rule["sensors"], dict) or not rule["sensors"]:
                    raise GloveError(f"{where}.sensors: must map sensor names to weights")
                for s, w in rule["sensors"].items():
                    matrix[j, _sensor(s, f"{where}.sensors")] += gain * _finite(
                        w, f"{where}.sensors.{s}"
                    )
            else:
                src = rule["couple"]
                if src not in hm.JOINT_NAMES or src == joint:
                    raise GloveError(f"{where}.couple: must name another joint, got {src!r}")
                couples[j] = (hm.joint_index(src), gain)
        order = _coupling_order(couples, name)
        return cls(matrix=matrix, offset=offset, couplings=order)

    def apply(self, sensors: np.ndarray) -> np.ndarray:
        """(n, 22) raw sensor values -> (n, 24) joint angles [rad], clamped to ranges."""
        s = np.asarray(sensors, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != N_SENSORS:
            raise GloveError(f"sensor samples must have shape (n, {N_SENSORS}), got {s.shape}")
        q = s @ self.matrix.T + self.offset
        for j, src, gain in self.couplings:
            q[:, j] = gain * q[:, src] + self.offset[j]
        return hm.clamp_to_ranges(q)

    def invert(self, q: np.ndarray) -> np.ndarray:
        """(n, 24) postures -> (n, 22) raw values for single-sensor rules (to synthesise logs).

        Sensors not used by a single-sensor rule are left at 0.
        """
        q = np.asarray(q, dtype=np.float64)
        out = np.zeros((len(q), N_SENSORS))
        coupled = {j for j, _, _ in self.couplings}
        for j in range(hm.N_JOINTS):
            nz = np.flatnonzero(self.matrix[j])
            if j in coupled or len(nz) != 1:
                continue
            out[:, nz[0]] = (q[:, j] - self.offset[j]) / self.matrix[j, nz[0]]
        return out


def _finite(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise GloveError(f"{where}: must be a finite number, got {value!r}")
    return float(value)


def _sensor(name: object, where: str) -> int:
    if name not in SENSOR_NAMES:
        raise GloveError(f"{where}: unknown sensor {name!r}; sensors: {', '.join(SENSOR_NAMES)}")
    return SENSOR_NAMES.index(name)


def _coupling_order(couples: dict[int, tuple[int, float]], name: str) -> tuple:
    """Couplings in dependency order; a cycle is an error."""
    done: list[tuple[int, int, float]] = []
    placed: set[int] = set()
    pending = dict(couples)
    while pending:
        ready = [j for j, (src, _) in pending.items() if src not in pending]
        if not ready:
            cyc = ", ".join(hm.JOINT_NAMES[j] for j in pending)
            raise GloveError(f"{name}: couplings form a cycle among {cyc}")
        for j in sorted(ready):
            src, gain = pending.pop(j)
            done.append((j, src, gain))
            placed.add(j)
    return tuple(done)


def resample(log_t: np.ndarray, q: np.ndarray, rate_hz: float) -> np.ndarray:
    """Joint angles at ``rate_hz`` over the log's duration (linear interpolation)."""
    n = max(2, int(np.floor(log_t[-1] * rate_hz)) + 1)
    t = np.arange(n) / rate_hz
    return np.stack([np.interp(t, log_t, q[:, j]) for j in range(q.shape[1])], axis=1)


def default_calibration() -> dict:
    """The calibration of examples/glove/calibration.json (raw 20..220 spans each range)."""
    mapping = {
        "WRJ1": "WRIST_YAW", "WRJ0": "WRIST_PITCH",
        "FFJ3": "MIDDLE_INDEX_ABD", "FFJ2": "INDEX_MCP", "FFJ1": "INDEX_PIP", "FFJ0": "INDEX_DIP",
        "MFJ2": "MIDDLE_MCP", "MFJ1": "MIDDLE_PIP", "MFJ0": "MIDDLE_DIP",
        "RFJ3": "RING_MIDDLE_ABD", "RFJ2": "RING_MCP", "RFJ1": "RING_PIP", "RFJ0": "RING_DIP",
        "LFJ4": "PALM_ARCH", "LFJ3": "PINKY_RING_ABD",
        "LFJ2": "PINKY_MCP", "LFJ1": "PINKY_PIP", "LFJ0": "PINKY_DIP",
        "THJ4": "THUMB_ROT", "THJ3": "THUMB_ABD", "THJ1": "THUMB_MCP", "THJ0": "THUMB_IP",
    }  # fmt: skip
    joints: dict[str, dict] = {}
    for joint in hm.JOINT_NAMES:
        if joint not in mapping:
            joints[joint] = {"default": 0.0}
            continue
        lo, hi = hm.JOINT_RANGES[hm.joint_index(joint)]
        gain = (hi - lo) / 200.0
        joints[joint] = {
            "sensor": mapping[joint],
            "gain": round(float(gain), 8),
            "offset": round(float(lo - 20 * gain), 8),
        }
    return {"format": CALIBRATION_FORMAT, "version": 1, "joints": joints}
