"""The door manifold from DAPG's human demonstrations, and the controller's time gating."""

from __future__ import annotations

import numpy as np
import pytest

from shared import dapg
from shared.door_learning import (
    VENDORED_FILE,
    BehaviourCloning,
    KernelAverage,
    NearestReplay,
    anchor_phases,
    build_manifold,
    fit_promp,
    leave_one_demonstration_out,
    prepare,
)
from shared.manifold import Manifold
from shared.tasks import door_opening as door


@pytest.fixture(scope="module")
def demos():
    return prepare(dapg.load(door.DEMONSTRATIONS_DIR / VENDORED_FILE))


@pytest.fixture(scope="module")
def manifold(demos):
    return build_manifold(demos)


def test_events_are_aligned_to_the_median_phases(demos) -> None:
    a_latch, a_hinge = anchor_phases(demos)
    assert 0.2 < a_latch < a_hinge < 0.8
    for d in demos:
        ph = d.aligned_phase((a_latch, a_hinge))
        assert ph[0] == 0.0 and ph[-1] == 1.0 and np.all(np.diff(ph) > 0)
        i = int(np.argmax(d.latch > door.LATCH_TURNED_RAD))
        assert ph[i] == pytest.approx(a_latch)


def test_the_manifold_means_time_and_door_position(demos, manifold) -> None:
    assert manifold.ukr.X_.shape == (25 * 60, 4) and manifold.posture_dim == 28
    assert manifold.param_names == list(door.DOOR_POS_NAMES)
    assert not manifold.is_periodic and manifold.task == door.TASK
    # the latents are the phases and door positions the postures were taken at
    lo, hi = manifold.param_range(2)
    assert lo == pytest.approx(min(d.door_pos[2] for d in demos))
    assert hi == pytest.approx(max(d.door_pos[2] for d in demos))
    # at a demonstration's own door and phases it reproduces that demonstration closely
    d = demos[3]
    ph = d.aligned_phase((manifold.extra["latch_phase"], manifold.extra["hinge_phase"]))
    err = np.degrees(np.sqrt(np.mean((manifold.evaluate(ph, d.door_pos) - d.targets) ** 2)))
    assert err < 8.0
    again = Manifold.from_dict(manifold.to_dict())  # the document the store keeps
    z = np.array([[0.1, -0.25, 0.3, 0.3], [0.7, -0.22, 0.27, 0.33]])
    np.testing.assert_array_equal(
        again.evaluate(z[:, 0], z[:, 1:]), manifold.evaluate(z[:, 0], z[:, 1:])
    )
    with pytest.raises(ValueError, match="3 parameter values"):
        manifold.evaluate(0.5, [0.1, 0.2])


def test_leave_one_demonstration_out_beside_the_promp(demos) -> None:
    few = demos[:8]  # the full 25 fold run is the trainer's (manifolds train --task door-opening)
    metrics = leave_one_demonstration_out(few)
    assert metrics["lodo_folds"] == 8
    assert 0 < metrics["lodo_rms_deg"] < 30
    assert np.isfinite(metrics["lodo_rms_deg_promp"])  # 7 demonstrations are few for a ProMP


def test_baselines_plan_an_episode(demos) -> None:
    pos = np.array([-0.25, 0.3, 0.3])
    near = NearestReplay(demos).plan(pos, 200)
    avg = KernelAverage(demos).plan(pos, 200)
    promp = fit_promp(demos).evaluate(np.linspace(0, 1, 200), pos)
    for plan in (near, avg, promp):
        assert plan.shape == (200, 28) and np.all(np.isfinite(plan))


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_behaviour_cloning_acts_as_its_pipeline_predicts_bit_for_bit(demos) -> None:
    # the per-step forward pass against its oracle, the fitted pipeline's own predict (one
    # observation per call, as the evaluation calls it); a short fit is enough for that
    bc = BehaviourCloning(demos[:6], seed=3, max_iter=4)
    obs = np.vstack([d.observations[::7] for d in demos[6:12]])
    assert len(obs) > 200
    for o in obs:
        expected = bc.model.predict(o[None, :])[0]
        got = bc.action(o)
        assert got.shape == (28,) and got.dtype == np.float64
        assert np.array_equal(got, expected), np.max(np.abs(got - expected))
