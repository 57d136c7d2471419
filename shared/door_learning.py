"""Learning to open the door from DAPG's 25 human demonstrations.

* :func:`prepare`: each demonstration as position targets (its normalised actions
  mapped as the env maps them), its door position and an **event-aligned phase**: time
  warped piecewise linearly so that the moments the latch turned and the door began to
  open fall on the same phases in every demonstration (the medians over the
  demonstrations). People took 223-300 steps and paused in different places; without
  the alignment an average of them grasps the handle in one and pulls in another.
* :func:`build_manifold`: the door's Manipulation Manifold, the paper's principle with
  distinct latent dimensions of distinct meaning: time x door position (x, y, z). The
  latent coordinates are given (phase and door position, scaled so that one latent unit
  is one kernel bandwidth) and held fixed, so the UKR is the kernel regression of the
  postures over them: f(phase, door) is the demonstrations' movement at any door
  position, interpolated between people.
* baselines on the same data: :class:`NearestReplay`, :class:`KernelAverage` (no
  alignment), :func:`fit_promp` (the contextual ProMP, door position as context),
  :class:`BehaviourCloning` (an MLP from the env's 39-D observation to its action).
* :func:`leave_one_demonstration_out`: the held-out posture error of the manifold and
  the ProMP (RMS degrees over the 24 hand joints).
* :func:`practice`: the manifold's own strategy tried in the simulator on seeded doors;
  its successes join the people's demonstrations (one round; :func:`learn`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.dapg import DapgDemo
from shared.door_sim import target_from_action
from shared.manifold import Axis, Manifold
from shared.messages.physics import HandState
from shared.tasks import door_opening as door
from shared.ukr import UKR, limit_blas_threads

Progress = Callable[[str, float, str], None]

#: the observation's entries (AdroitHandDoorEnv._get_obs)
OBS_LATCH, OBS_HINGE = 27, 28


@dataclass(frozen=True)
class DoorDemo:
    index: int
    targets: np.ndarray  # (T, 28) position targets [rad / m]
    door_pos: np.ndarray  # (3,) [m]
    latch: np.ndarray  # (T,) as recorded
    hinge: np.ndarray  # (T,) as recorded
    observations: np.ndarray  # (T, 39)
    actions: np.ndarray  # (T, 28)
    #: the manifold phases a practice episode commanded (None: a person's, aligned by events)
    given_phase: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.targets)

    @property
    def time_phase(self) -> np.ndarray:
        """Time normalised to 0..1 (no alignment)."""
        return np.linspace(0.0, 1.0, len(self))

    def anchors(self) -> tuple[float, float]:
        """Time fractions at which the latch turned and the door began to open."""
        u = self.time_phase
        latch = u[int(np.argmax(self.latch > door.LATCH_TURNED_RAD))]
        hinge = u[int(np.argmax(self.hinge > door.HINGE_OPENING_RAD))]
        return float(latch), float(max(hinge, latch + 1e-3))

    def aligned_phase(self, anchor_phases: tuple[float, float]) -> np.ndarray:
        if self.given_phase is not None:
            return self.given_phase
        a_latch, a_hinge = self.anchors()
        return np.interp(self.time_phase, [0.0, a_latch, a_hinge, 1.0], [0.0, *anchor_phases, 1.0])


def prepare(demos: Sequence[DapgDemo]) -> list[DoorDemo]:
    return [
        DoorDemo(
            index=i,
            targets=target_from_action(d.actions),
            door_pos=np.asarray(d.door_pos, dtype=np.float64),
            latch=d.observations[:, OBS_LATCH],
            hinge=d.observations[:, OBS_HINGE],
            observations=d.observations,
            actions=d.actions,
        )
        for i, d in enumerate(demos)
    ]


def anchor_phases(demos: Sequence[DoorDemo]) -> tuple[float, float]:
    """The phases the events are aligned to: their median time fractions in the people's
    demonstrations (practice episodes are already on the manifold's phases)."""
    a = np.median(np.array([d.anchors() for d in demos if d.given_phase is None]), axis=0)
    return float(a[0]), float(a[1])


@dataclass(frozen=True)
class DoorConfig:
    """The door manifold's construction.

    Args:
        samples_per_demo: postures taken from each demonstration (evenly in phase).
        phase_bandwidth: kernel bandwidth along time [phase].
        position_bandwidth_m: kernel bandwidth along each door coordinate [m].
    """

    samples_per_demo: int = 60
    phase_bandwidth: float = 0.02
    position_bandwidth_m: float = 0.02


def build_manifold(demos: Sequence[DoorDemo], config: DoorConfig = DoorConfig()) -> Manifold:
    """The door manifold of ``demos`` (time x door position, latents given and fixed)."""
    anchors = anchor_phases(demos)
    grid = np.linspace(0.0, 1.0, config.samples_per_demo)
    X, Y, ids = [], [], []
    for d in demos:
        ph = d.aligned_phase(anchors)
        Y.append(np.stack([np.interp(grid, ph, d.targets[:, j]) for j in range(28)], axis=1))
        X.append(np.column_stack([grid, np.tile(d.door_pos, (len(grid), 1))]))
        ids.append(np.full(len(grid), d.index))
    X, Y, ids = np.vstack(X), np.vstack(Y), np.concatenate(ids)
    t_scale = 1.0 / config.phase_bandwidth
    p_scale = 1.0 / config.position_bandwidth_m
    centre = door.DRAW_BOX.mean(axis=1)
    X0 = np.column_stack([X[:, 0] * t_scale, (X[:, 1:] - centre) * p_scale])
    ukr = UKR(n_components=4, init="given", fixed_dims=(0, 1, 2, 3), max_iter=0)
    ukr.fit(Y, X0=X0, sequence_ids=ids)
    axes = [
        Axis(name, i + 1, np.array([c - 1.0, c + 1.0]), np.array([-p_scale, p_scale]))
        for i, (name, c) in enumerate(zip(door.DOOR_POS_NAMES, centre, strict=True))
    ]
    return Manifold(
        ukr=ukr,
        method="structured",
        phase_origin=0.0,
        phase_span=t_scale,
        axes=axes,
        task=door.TASK,
        extra={
            "latch_phase": anchors[0],
            "hinge_phase": anchors[1],
            "samples_per_demo": float(config.samples_per_demo),
            "phase_bandwidth": config.phase_bandwidth,
            "position_bandwidth_m": config.position_bandwidth_m,
        },
    )


def resample(targets: np.ndarray, steps: int) -> np.ndarray:
    """``targets`` (T, D) resampled to ``steps`` rows, linearly in time."""
    u = np.linspace(0.0, 1.0, len(targets))
    v = np.linspace(0.0, 1.0, steps)
    return np.stack([np.interp(v, u, targets[:, j]) for j in range(targets.shape[1])], axis=1)


# --- baselines ---------------------------------------------------------------------------------
class NearestReplay:
    """The demonstration whose door was nearest, its targets replayed in ``steps`` steps."""

    def __init__(self, demos: Sequence[DoorDemo]) -> None:
        self.demos = list(demos)
        self.positions = np.array([d.door_pos for d in demos])

    def plan(self, door_pos: np.ndarray, steps: int) -> np.ndarray:
        i = int(np.argmin(np.sum((self.positions - door_pos) ** 2, axis=1)))
        return resample(self.demos[i].targets, steps)


class KernelAverage:
    """All demonstrations averaged with Gaussian weights over door position, time-normalised
    (no alignment): what averaging people's movements without structure gives."""

    def __init__(self, demos: Sequence[DoorDemo], bandwidth_m: float = 0.03) -> None:
        self.demos = list(demos)
        self.bandwidth_m = bandwidth_m

    def plan(self, door_pos: np.ndarray, steps: int) -> np.ndarray:
        w = np.array(
            [np.exp(-0.5 * np.sum((d.door_pos - door_pos) ** 2) / self.bandwidth_m**2)
             for d in self.demos]
        )  # fmt: skip
        w = w / w.sum() if w.sum() > 0 else np.full(len(w), 1.0 / len(w))
        return sum(wi * resample(d.targets, steps) for wi, d in zip(w, self.demos, strict=True))


def fit_promp(demos: Sequence[DoorDemo], samples_per_demo: int = 100):
    """The contextual ProMP (shared.promp) with the door position as its context."""
    from shared.promp import ContextualProMP

    grid = np.linspace(0.0, 1.0, samples_per_demo)
    return ContextualProMP(n_components=2).fit_contexts(
        [grid] * len(demos),
        [resample(d.targets, samples_per_demo) for d in demos],
        np.array([d.door_pos for d in demos]),
    )


def observation(state: HandState) -> np.ndarray:
    """The env's 39-D observation from a physics state (AdroitHandDoorEnv._get_obs)."""
    q = np.asarray(state.q)
    d = state.door
    palm, handle = np.asarray(d.palm), np.asarray(d.handle)
    return np.concatenate(
        [q[1:28], [d.latch, d.hinge], palm, handle, palm - handle, [1.0 if d.hinge > 1.0 else -1.0]]
    )


class BehaviourCloning:
    """DAPG's standard baseline: an MLP regressing the action on the observation."""

    def __init__(self, demos: Sequence[DoorDemo], seed: int = 0, max_iter: int = 300) -> None:
        from sklearn.neural_network import MLPRegressor
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        # float32, as DAPG's own BC (PyTorch) trains: the fit's products are the cost
        X = np.vstack([d.observations for d in demos]).astype(np.float32)
        Y = np.vstack([np.clip(d.actions, -1.0, 1.0) for d in demos]).astype(np.float32)
        self.model = make_pipeline(
            StandardScaler(),
            MLPRegressor(hidden_layer_sizes=(256, 256), max_iter=max_iter, random_state=seed,
                         early_stopping=True, n_iter_no_change=20),
        )  # fmt: skip
        # One BLAS thread: its (200 x 256) products gain nothing from a second one, and on
        # a busy 2-core machine the waiting threads made the fit 5x slower (the same weights).
        with limit_blas_threads(1):
            self.model.fit(X, Y)
        # The fitted network's arrays, for :meth:`action` (what the pipeline's predict
        # computes, without its ~1 ms of input validation per call: one call per env step)
        scaler, mlp = self.model[0], self.model[-1]
        if mlp.activation != "relu" or mlp.out_activation_ != "identity":
            raise ValueError(
                f"BehaviourCloning.action computes relu hidden layers and an identity output; "
                f"the network has {mlp.activation} / {mlp.out_activation_}"
            )
        self._mean, self._scale = scaler.mean_, scaler.scale_
        self._layers = list(zip(mlp.coefs_, mlp.intercepts_, strict=True))

    def action(self, obs: np.ndarray) -> np.ndarray:
        """The network's action for one observation (39,): ``model.predict(obs[None])[0]``,
        bit for bit (the same operations in the same order, tests/shared/test_door_learning.py)."""
        a = (np.asarray(obs, dtype=np.float64)[None, :] - self._mean) / self._scale
        last = len(self._layers) - 1
        for i, (w, b) in enumerate(self._layers):
            a = a @ w
            a += b
            if i != last:
                np.maximum(a, 0, out=a)  # relu (the output layer's activation is the identity)
        return a[0]

    def target(self, state: HandState) -> np.ndarray:
        return target_from_action(self.action(observation(state)))


# --- evaluation ----------------------------------------------------------------------------------
def _rms_deg(a: np.ndarray, b: np.ndarray) -> float:
    hand = door.SPEC.error_joints
    return float(np.degrees(np.sqrt(np.mean((a[:, hand] - b[:, hand]) ** 2))))


def leave_one_demonstration_out(
    demos: Sequence[DoorDemo], config: DoorConfig = DoorConfig(), progress: Progress | None = None
) -> dict[str, float]:
    """Each demonstration predicted from the others at its own door position: RMS [deg]
    over the 24 hand joints for the manifold (at the demonstration's aligned phases) and
    the contextual ProMP (at its time-normalised phases)."""
    m_err, p_err = [], []
    for k, held in enumerate(demos):
        rest = [d for d in demos if d.index != held.index]
        manifold = build_manifold(rest, config)
        ph = held.aligned_phase((manifold.extra["latch_phase"], manifold.extra["hinge_phase"]))
        m_err.append(_rms_deg(manifold.evaluate(ph, held.door_pos), held.targets))
        promp = fit_promp(rest)
        p_err.append(_rms_deg(promp.evaluate(held.time_phase, held.door_pos), held.targets))
        if progress is not None:
            progress("evaluate", (k + 1) / len(demos), f"held out demonstration {held.index}")
    return {
        "lodo_rms_deg": float(np.sqrt(np.mean(np.square(m_err)))),
        "lodo_rms_deg_promp": float(np.sqrt(np.mean(np.square(p_err)))),
        "lodo_folds": float(len(demos)),
    }


def monotonic_time(manifold: Manifold, demos: Sequence[DoorDemo]) -> float:
    """Share of consecutive postures of the demonstrations whose projected phase (at their
    own door position) does not go backwards by more than one bandwidth."""
    ok = total = 0
    tol = float(manifold.extra["phase_bandwidth"])
    for d in demos:
        q = resample(d.targets, 60)
        ph, _ = manifold.project_phase(q, d.door_pos)
        steps = np.diff(ph)
        ok += int(np.sum(steps > -tol))
        total += len(steps)
    return ok / total


def practice(
    manifold: Manifold,
    seeds: Sequence[int],
    *,
    first_index: int = 1000,
    progress: Progress | None = None,
) -> list[DoorDemo]:
    """Episodes of the manifold's own strategy in the simulator (the env's seeded doors);
    the successful ones as demonstrations on the manifold's phases.

    What the people did does not open the door in this simulator most of the time (their
    actions replayed open it in 6 of 25): practice adds movements that do, at the door
    positions the env draws, to learn from with the people's.
    """
    from shared.door_policy import ManifoldDoorPolicy
    from shared.door_sim import DoorSim
    from shared.messages.physics import DoorResetRequest

    sim = DoorSim()
    kept: list[DoorDemo] = []
    for k, seed in enumerate(seeds):
        policy = ManifoldDoorPolicy(manifold)
        sim.reset_to(DoorResetRequest(seed=int(seed)))
        state = sim.state()
        policy.start(state, door.EPISODE_STEPS)
        rows, phases, states = [], [], []
        for _ in range(door.EPISODE_STEPS):
            rows.append(policy.target(state))
            phases.append(policy.phase)
            states.append(state)
            sim.set_target(rows[-1])
            sim.step(door.FRAME_SKIP)
            state = sim.state()
        hinge = np.array([s.door.hinge for s in states[1:]] + [state.door.hinge])
        if progress is not None:
            progress("practice", (k + 1) / len(seeds), f"practice episode {k + 1}/{len(seeds)}")
        if hinge.max() < door.SUCCESS_HINGE_RAD:
            continue
        # one posture per phase: the last one commanded there (time is held at events)
        ph = np.asarray(phases)
        _, last_rev = np.unique(ph[::-1], return_index=True)
        keep = np.sort(len(ph) - 1 - last_rev)
        ph, q = ph[keep], np.asarray(rows)[keep]
        obs = np.array([observation(states[i]) for i in keep])
        if ph[0] > 0.0:
            ph, q, obs = np.r_[0.0, ph], np.vstack([q[:1], q]), np.vstack([obs[:1], obs])
        if ph[-1] < 1.0:
            ph, q, obs = np.r_[ph, 1.0], np.vstack([q, q[-1:]]), np.vstack([obs, obs[-1:]])
        kept.append(DoorDemo(
            index=first_index + int(seed), targets=q, door_pos=np.asarray(sim.door_pos),
            latch=obs[:, OBS_LATCH], hinge=obs[:, OBS_HINGE], observations=obs,
            actions=np.zeros_like(q), given_phase=ph,
        ))  # fmt: skip
    return kept


#: the practice the trainer runs by default: env seeds 0..99 (evaluations use 1000 on)
PRACTICE_SEEDS = range(0, 100)


def from_messages(msgs: Sequence[Any]) -> list[DoorDemo]:
    """Demonstration messages of the door task (``shared.messages.trainer.DemonstrationMessage``
    with ``params`` door_x/y/z and ``signals`` hinge/latch, as the datasource publishes
    them) as :class:`DoorDemo` (ValueError naming what is missing)."""
    out = []
    for m in msgs:
        missing = [n for n in door.DOOR_POS_NAMES if n not in m.params]
        missing += [n for n in ("hinge", "latch") if n not in m.signals]
        q = np.asarray(m.postures, dtype=np.float64)
        if missing or q.shape[1:] != (door.SPEC.posture_dim,):
            raise ValueError(
                f"demonstration {m.sequence_id}: not a door-opening demonstration "
                f"(missing {', '.join(missing) or '-'}; postures {q.shape[1:]})"
            )
        n = len(q)
        out.append(DoorDemo(
            index=m.sequence_id, targets=q,
            door_pos=np.array([m.params[k] for k in door.DOOR_POS_NAMES]),
            latch=np.asarray(m.signals["latch"]), hinge=np.asarray(m.signals["hinge"]),
            observations=np.zeros((n, 39)), actions=np.zeros((n, 28)),
        ))  # fmt: skip
    return out


def learn(
    demos: Sequence[DapgDemo] | None = None,
    *,
    prepared: list[DoorDemo] | None = None,
    run_evaluation: bool = True,
    progress: Progress | None = None,
    practice_seeds: Sequence[int] = PRACTICE_SEEDS,
) -> list[tuple[str, Manifold, dict[str, float]]]:
    """The door manifolds and their metrics (the trainer's job): ``("-human", ...)`` from
    the 25 people alone, and ``("", ...)`` from the people and one round of practice
    (:func:`practice` on ``practice_seeds``; empty: no practice, the people's only)."""
    t0 = time.perf_counter()
    if prepared is None:
        prepared = prepare(demos or [])
    human = build_manifold(prepared)
    metrics = {"train_time_s": time.perf_counter() - t0, "n_sequences": float(len(prepared))}
    if run_evaluation:
        from shared.evaluation import loo_rms_deg  # the cap manifolds' measure, all 28 joints

        metrics["loo_rms_deg"] = loo_rms_deg(human)
        metrics |= leave_one_demonstration_out(prepared, progress=progress)
        metrics["monotonic_time"] = monotonic_time(human, prepared)
    if not len(practice_seeds):
        return [("", human, metrics)]
    t1 = time.perf_counter()
    practised = practice(human, practice_seeds, progress=progress)
    manifold = build_manifold([*prepared, *practised])
    p_metrics = metrics | {
        **({"loo_rms_deg": loo_rms_deg(manifold)} if run_evaluation else {}),
        "practice_episodes": float(len(practice_seeds)),
        "practice_successes": float(len(practised)),
        "practice_time_s": time.perf_counter() - t1,
    }
    manifold.extra |= {"practice_episodes": float(len(practice_seeds)),
                       "practice_successes": float(len(practised))}  # fmt: skip
    return [("", manifold, p_metrics), ("-human", human, metrics)]


#: the vendored file the learner reads (data/dapg-door, plain arrays)
VENDORED_FILE = "door-v0-human-demos.npz"


def learn_vendored(
    task: Any,
    *,
    run_evaluation: bool = True,
    progress: Progress | None = None,
    practice_seeds: Sequence[int] = PRACTICE_SEEDS,
    demonstrations: Sequence[Any] | None = None,
) -> list[tuple[str, Manifold, dict[str, float]]]:
    """:func:`learn` on demonstration messages collected from the bus, or else on the
    task's vendored demonstrations (the task's ``learner``)."""
    from shared import dapg

    if demonstrations:
        return learn(prepared=from_messages(demonstrations), run_evaluation=run_evaluation,
                     progress=progress, practice_seeds=practice_seeds)  # fmt: skip
    return learn(
        dapg.load(task.demonstrations / VENDORED_FILE),
        run_evaluation=run_evaluation,
        progress=progress,
        practice_seeds=practice_seeds,
    )


__all__ = [
    "PRACTICE_SEEDS",
    "VENDORED_FILE",
    "practice",
    "learn_vendored",
    "BehaviourCloning",
    "DoorConfig",
    "DoorDemo",
    "KernelAverage",
    "NearestReplay",
    "anchor_phases",
    "build_manifold",
    "fit_promp",
    "from_messages",
    "learn",
    "leave_one_demonstration_out",
    "monotonic_time",
    "observation",
    "prepare",
    "resample",
]
