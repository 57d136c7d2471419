"""Small pieces of the service and job layer, without a bus."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.trainer.__main__ import Demos, decode_demo
from services.trainer.jobs import Throttle, run_job
from shared.messages import DemonstrationMessage, MessageError, RequestError, TrainReply
from shared.messages.trainer import TrainRequest
from shared.settings import SettingsError, load


def test_throttle_limits_rate_but_passes_stage_changes_and_the_end(monkeypatch):
    seen = []
    clock = iter(np.arange(0, 10, 0.01))
    monkeypatch.setattr("services.trainer.jobs.time.monotonic", lambda: next(clock))
    t = Throttle(lambda s, f, m: seen.append((s, f)), hz=4.0)
    for i in range(100):  # 1 s of calls at 100 Hz
        t("construct", i / 200, "")
    t("evaluate", 0.6, "")
    t("evaluate", 1.0, "")
    constructs = [s for s in seen if s[0] == "construct"]
    assert 3 <= len(constructs) <= 5
    assert seen[-2:] == [("evaluate", 0.6), ("evaluate", 1.0)]


def test_train_request_parse_names_the_field():
    assert TrainRequest.parse(b'{"name": "cap"}').method == "paper"
    with pytest.raises(RequestError) as exc:
        TrainRequest.parse(b'{"name": "cap", "method": "magic"}')
    assert exc.value.field == "method"
    with pytest.raises(RequestError) as exc:
        TrainRequest.parse(b'{"name": "has space"}')
    assert exc.value.field == "name"
    with pytest.raises(RequestError, match="name"):
        TrainRequest.parse(None)  # an empty request lacks the name


def test_decode_demo_and_collection(small_dataset):
    s = small_dataset.sequences[0]
    msg = DemonstrationMessage(sequence_id=5, radius_cm=2.0, postures=s.postures.tolist())
    seq = decode_demo(msg.encode())
    assert seq.sequence_id == 5 and seq.postures.shape == s.postures.shape
    assert np.all(np.diff(seq.time_s) > 0)
    with pytest.raises(MessageError):
        decode_demo(
            json.dumps({"sequence_id": 1, "radius_cm": 2.0, "postures": [[0.0] * 23] * 3}).encode()
        )
    demos = Demos(limit=2)
    for i in range(3):
        demos.add("t", decode_demo(msg.model_copy(update={"sequence_id": i}).encode()))
    assert [d.sequence_id for d in demos.get("t")] == [1, 2] and demos.get("other") == []


def test_demo_message_round_trips_a_recorded_sequence(small_dataset):
    s = small_dataset.sequences[1]
    back = decode_demo(DemonstrationMessage.from_demonstration(s).encode())
    assert (back.sequence_id, back.radius_cm, back.seed, back.source) == (
        s.sequence_id, s.radius_cm, s.seed, s.source,
    )  # fmt: skip
    for name in ("postures", "time_s", "cap_angle"):
        np.testing.assert_array_equal(getattr(back, name), getattr(s, name))


def test_run_job_uploads_through_the_given_function(small_dataset, tmp_path):
    calls = []

    def upload(name, manifold, *, task, method, metrics):
        calls.append((name, task, method, manifold.to_dict(), metrics))
        return 7

    stages = []
    result = run_job(
        small_dataset, name="cap", method="paper", upload=upload, run_evaluation=False,
        progress=lambda s, f, m: stages.append((s, f)),
    )  # fmt: skip
    assert isinstance(result.reply, TrainReply)
    assert result.reply.version == 7 and result.reply.uploaded
    name, task, method, doc, metrics = calls[0]
    assert (name, task, method) == ("cap", "cap-turning", "paper")
    assert doc["manifold"]["method"] == "paper"
    assert not any(k.startswith("manifold.") for k in (*doc["params"], *metrics))
    fractions = [f for _, f in stages]
    assert fractions == sorted(fractions) and stages[-1] == ("done", 1.0)


def test_settings_from_environment(monkeypatch):
    from services.trainer.settings import TrainerSettings

    monkeypatch.setenv("MM_TRAINER_UPLOAD", "false")
    monkeypatch.setenv("MM_TRAINER_PROGRESS_HZ", "2")
    s = load(TrainerSettings)
    assert s.upload is False and s.progress_hz == 2.0 and s.blas_threads == 1
    monkeypatch.setenv("MM_TRAINER_PROGRESS_HZ", "-1")
    with pytest.raises(SettingsError, match="MM_TRAINER_PROGRESS_HZ"):
        load(TrainerSettings)
