"""The demo's own system: a router on a free port, a store on a free port with SQLite
under ``<out>/data/store``, and the services, as supervised child processes.

Nothing is shared with a system that may already run on the machine: every child gets
``MM_ROUTER_LISTEN`` / ``MM_BUS_CONNECT`` for the demo's router and ``MM_STORE_URL`` for
the demo's store; the caller's other ``MM_*`` variables are not passed on (the demo runs
the embedded defaults). Each child's output goes to ``<out>/data/logs/<name>.log``.

``secure``: the bus is authenticated and access-controlled (:class:`shared.bus_access.
LocalSecurity`, credentials in ``<out>/data/secrets``): each service logs in as itself,
the demo's own session and its ``manifolds`` commands as ``evaluation`` (they drive
physics themselves: the playback, the resets before the turns, the door evaluation).

Physics instances: ``rec`` (lockstep clock, hand ``rec``) for the datasource and
the open-loop playback, and ``main`` (real-time clock at ``MM_PHYSICS_SPEED``, hand
``rh``) for the controller; the real-time one is started only when the turns need it,
so it does not compete with the recording and training for the two cores. The door
task's ``manifolds`` commands train and evaluate it in process (``--runner inprocess``:
the lockstep physics logic in the command, the same trials as through physics workers
on the bus, without a round trip per env step) at the lowest CPU priority
(``LOCKSTEP_PRIORITY``), as do the cap trials: lockstep, so their results do not depend on
timing, while the real-time turns that run beside them do.
"""

from __future__ import annotations

import functools
import logging
import os
import shutil
import socket
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from shared.bus_access import LocalSecurity
from shared.errors import UnavailableError
from shared.messages.physics import Clock
from shared.supervisor import Child, Supervisor
from shared.util import share_bytecode_cache

log = logging.getLogger("mm.demo")

REC_HAND = "rec"
TURN_HAND = "rh"


def turn_hands(pairs: int) -> list[str]:
    """The hand ids of ``pairs`` turn pairs: ``rh``, ``rh1``, ``rh2``, ..."""
    return [TURN_HAND] + [f"{TURN_HAND}{i}" for i in range(1, pairs)]


LEASE_MS = 5000  # Zenoh link lease of the demo's bus (see __init__)


@dataclass(frozen=True)
class Priority:
    """How a command's process is scheduled: its niceness, and whether it runs in Linux's
    idle scheduling class (SCHED_IDLE: only when no other process wants the core), where
    ``chrt`` can put it there (elsewhere the niceness alone)."""

    nice: int = 0
    idle: bool = False

    def prefix(self) -> list[str]:
        idle = list(_idle_class_prefix()) if self.idle else []
        return [*idle, "nice", "-n", str(self.nice)] if self.nice else idle


@functools.cache
def _idle_class_prefix() -> tuple[str, ...]:
    """``chrt --idle 0`` if it works here (Linux's util-linux; a container may forbid it)."""
    chrt = shutil.which("chrt")
    if chrt is None:
        return ()
    try:
        probe = subprocess.run([chrt, "--idle", "0", "true"], capture_output=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return ()
    return (chrt, "--idle", "0") if probe.returncode == 0 else ()


#: the lockstep work beside the real-time turns: the door's commands and the cap trials
#: (see the module doc). At niceness 5, with the playbacks beside the turns too, the
#: turns' controller got ~100 of its 250 commands a second and some turns failed that
#: turn with nothing beside them; at 19 the median was 186-206, in the idle class 216-224
#: (docs/demo.md).
LOCKSTEP_PRIORITY = Priority(nice=19, idle=True)
#: who the demo itself is on a secured bus: it records, trains, turns and drives physics
CLI_USER = "evaluation"


class ChildError(UnavailableError):
    """A child that did not come up or died; the message has the tail of its log."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tail(path: Path, n: int = 15) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join(lines[-n:])


class DemoSystem:
    def __init__(
        self,
        data_dir: Path,
        *,
        physics_speed: float,
        router_port: int | None = None,
        store_port: int | None = None,
        secure: bool = False,
    ) -> None:
        self.data_dir = Path(data_dir).resolve()
        self.log_dir = self.data_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.telemetry_dir = self.data_dir / "telemetry"
        self.router_port = router_port or free_port()
        self.store_port = store_port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.router_port}"
        self.store_url = f"http://127.0.0.1:{self.store_port}"
        self.physics_speed = physics_speed
        env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
        env.update(
            MM_ROUTER_LISTEN=self.endpoint,
            MM_BUS_CONNECT=self.endpoint,
            MM_STORE_URL=self.store_url,
            MM_STORE_PORT=str(self.store_port),
            MM_STORE_DATA_DIR=str(self.data_dir / "store"),
            MM_DATA_DIR=str(self.data_dir),  # where the bus's `out` / `dataset` names live
            MM_CONTROLLER_TELEMETRY_DIR=str(self.telemetry_dir),
            # The demo's bus is private and its children are watched as processes: a long
            # link lease keeps a saturated 2-core machine (the door stage runs beside the
            # cap stages) from dropping links and the replies under way on them.
            MM_BUS_LEASE_MS=str(LEASE_MS),
            MM_ROUTER_LEASE_MS=str(LEASE_MS),
            # A physics that died is seen by its process; a busy one only answers late.
            MM_DATASOURCE_STEP_TIMEOUT_S="180",
        )
        share_bytecode_cache(env, self.data_dir / "pycache")  # the dozen children's
        self.security = (
            LocalSecurity.prepare(self.data_dir / "secrets", "manifolds demo --secure")
            if secure
            else None
        )
        #: the demo's own login (its session, its `manifolds` commands); None: an open bus
        self.user = CLI_USER if secure else None
        self.env = env  # the children's; each gets its own login from the supervisor
        self.cli_env = dict(env, **self.security.env(CLI_USER)) if self.security else env
        self.supervisor = Supervisor(env, logger=log, security=self.security)
        self._files: dict[str, object] = {}
        self._lock = threading.Lock()
        self._commands: set[subprocess.Popen] = set()  # running `manifolds` commands
        self._stopping = False
        self.session = None

    # --- children --------------------------------------------------------------------
    def _sink(self, name: str, line: str) -> None:
        with self._lock:
            f = self._files.get(name)
            if f is None:
                f = (self.log_dir / f"{name}.log").open("a", buffering=1)
                self._files[name] = f
            f.write(line + "\n")

    def _child(self, name: str, module: str, service: str | None, instance: str = "main",
               **env: str) -> Child:  # fmt: skip
        argv = [sys.executable, "-m", module]
        return Child(
            name, argv, service=service, instance=instance, env=env or None, sink=self._sink,
        )  # fmt: skip

    def core_children(self) -> list[Child]:
        return [
            self._child("store", "services.store", "store"),
            self._child(
                "physics-rec", "services.physics", "physics", REC_HAND,
                MM_PHYSICS_HAND=REC_HAND, MM_PHYSICS_CLOCK="lockstep", MM_BUS_INSTANCE=REC_HAND,
            ),
            self._child("datasource", "services.datasource", "datasource",
                        MM_DATASOURCE_HAND=REC_HAND),
            self._child("trainer", "services.trainer", "trainer"),
        ]  # fmt: skip

    def turn_children(
        self, pairs: int = 1, clock: Clock = "realtime"
    ) -> tuple[list[str], list[Child]]:
        """(hand ids, children): ``pairs`` physics + controller pairs, hands ``rh``,
        ``rh1``, ... (the keys carry the hand, so the pairs do not meet); physics on the
        ``clock`` ("realtime" at the system's speed, or "lockstep": the controller steps it)."""
        hands = turn_hands(pairs)
        # lockstep: the controller's step requests set the pace, no speed
        pace = {"MM_PHYSICS_SPEED": f"{self.physics_speed:g}"} if clock == "realtime" else {}
        children = []
        for i, hand in enumerate(hands):
            suffix = "" if i == 0 else str(i)
            children += [
                self._child(
                    f"physics{suffix}", "services.physics", "physics", hand,
                    MM_PHYSICS_HAND=hand, MM_PHYSICS_CLOCK=clock, MM_BUS_INSTANCE=hand,
                    **pace,
                ),
                self._child(f"controller{suffix}", "services.controller", "controller", hand,
                            MM_CONTROLLER_HAND=hand, MM_BUS_INSTANCE=hand),
            ]  # fmt: skip
        return hands, children

    def run_cli(
        self, *args: str, timeout_s: float = 1800.0, priority: Priority = Priority()
    ) -> str:
        """``manifolds <args>`` against this system; its stdout (ChildError if it fails).

        Thread-safe; :meth:`stop` terminates the commands still running."""
        argv = [*priority.prefix(), sys.executable, "-m", "services.cli", *args]
        with self._lock:
            if self._stopping:
                raise ChildError(f"manifolds {args[0]}: the demo system is stopping")
            proc = subprocess.Popen(
                argv, env=self.cli_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                stdin=subprocess.DEVNULL, text=True,
            )  # fmt: skip
            self._commands.add(proc)
        try:
            stdout, stderr = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
            raise ChildError(
                f"manifolds {' '.join(args)}: no result in {timeout_s:.0f} s"
            ) from None
        finally:
            with self._lock:
                self._commands.discard(proc)
        # one log per command and task (the two tasks' evaluations run side by side)
        task = args[args.index("--task") + 1] if "--task" in args[:-1] else None
        name = "-".join(filter(None, ("manifolds", args[0], task)))
        (self.log_dir / f"{name}.log").write_text(stderr)
        if proc.returncode != 0:
            raise ChildError(f"manifolds {' '.join(args)} failed ({proc.returncode}):\n"
                             f"{stderr[-2000:]}")  # fmt: skip
        return stdout

    def start_router(self, timeout_s: float, stop: threading.Event) -> None:
        (self.log_dir / "router.log").unlink(missing_ok=True)
        router = self._child("router", "services.cli.router", None)
        router.ready_marker = "router ready"
        self.supervisor.start(router)
        if not self.supervisor.wait_ready(router, timeout_s, stop):
            raise ChildError(f"the router did not start:\n{tail(self.log_dir / 'router.log')}")
        from shared.bus import open_session
        from shared.settings import BusSettings

        login = self.security.credentials(CLI_USER) if self.security else {}
        self.session = open_session(
            BusSettings(connect=[self.endpoint], lease_ms=LEASE_MS, **login)
        )

    def start(self, children: list[Child], timeout_s: float, stop: threading.Event,
              on_alive=None) -> None:  # fmt: skip
        """Start ``children`` together, then wait until each has its liveliness token."""
        self.launch(children)
        self.wait_alive(children, timeout_s, stop, on_alive)

    def launch(self, children: list[Child]) -> None:
        """Start ``children`` without waiting for them (:meth:`wait_alive` does)."""
        for child in children:
            (self.log_dir / f"{child.name}.log").unlink(missing_ok=True)
            self.supervisor.start(child)

    def wait_alive(self, children: list[Child], timeout_s: float, stop: threading.Event,
                   on_alive=None) -> None:  # fmt: skip
        """Wait until each of ``children`` has its liveliness token (ChildError if not)."""
        for i, child in enumerate(children):
            if not self.supervisor.wait_alive(self.session, child, timeout_s, stop):
                raise ChildError(
                    f"{child.name} did not come up (log {self.log_dir / (child.name + '.log')}):\n"
                    f"{tail(self.log_dir / f'{child.name}.log')}"
                )
            if on_alive is not None:
                on_alive(i + 1, child)

    def stop_children(self, children: list[Child], grace_s: float = 5.0) -> None:
        """Stop some children early (not reported as died): the real-time physics steps,
        and costs CPU, even when nobody uses it."""
        running = [c for c in children if c.alive()]
        for child in running:
            child.reported_exit = True
            child.proc.terminate()
        for child in running:
            try:
                child.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()
        # Their log pumps end at the pipes' EOF; then the pipes are closed (no fd left).
        pumps = {f"log-{c.name}" for c in running}
        for thread in threading.enumerate():
            if thread.name in pumps:
                thread.join(grace_s)
        for child in running:
            if child.proc.stdout is not None:
                child.proc.stdout.close()

    def check(self) -> None:
        """Raise if a child died."""
        for child in self.supervisor.newly_dead():
            raise ChildError(
                f"{child.name} exited with code {child.proc.returncode}:\n"
                f"{tail(self.log_dir / f'{child.name}.log')}"
            )

    def running(self) -> list[str]:
        return [c.name for c in self.supervisor.started if c.alive()]

    def stop(self) -> None:
        with self._lock:
            self._stopping = True
            commands = list(self._commands)
        for proc in commands:  # before the router goes: they would wait for it
            proc.terminate()
        for proc in commands:
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
        if self.session is not None:
            try:
                self.session.close()
            except Exception:  # noqa: BLE001 - closing on the way out
                log.debug("closing the demo session failed", exc_info=True)
            self.session = None
        self.supervisor.stop_all()
        with self._lock:
            for f in self._files.values():
                f.close()
            self._files.clear()
