"""CPU per process of a command's process tree: ``python -m bench.proc_cpu -- make demo``.

Runs the command, samples ``/proc`` every 0.3 s for every descendant (user + system CPU
of each process, by its command line) and, when the command ends, prints the CPU seconds
per command line, largest first, and the total. A process that ends between two samples
loses what it used since the last one (at most 0.3 s of it), so the total is a lower bound
of ``/usr/bin/time``'s. Linux only (``/proc``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections import defaultdict

TICK = os.sysconf("SC_CLK_TCK")


def _stat(pid: str) -> tuple[int, float] | None:
    """(parent pid, CPU seconds) of a process, or None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / TICK


def _cmdline(pid: str) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


def measure(argv: list[str], interval_s: float = 0.3) -> tuple[int, dict[str, float]]:
    proc = subprocess.Popen(argv)
    tree = {proc.pid}
    last: dict[int, tuple[str, float]] = {}
    while proc.poll() is None:
        stats = {int(p): s for p in os.listdir("/proc") if p.isdigit() and (s := _stat(p))}
        grew = True
        while grew:  # descendants: children of processes already in the tree
            new = {p for p, (ppid, _) in stats.items() if ppid in tree and p not in tree}
            tree |= new
            grew = bool(new)
        for pid in tree & stats.keys():
            # read each time: a forked child shows its parent's command line until it execs
            name = _cmdline(str(pid)) or (last[pid][0] if pid in last else "?")
            last[pid] = (name, stats[pid][1])
        time.sleep(interval_s)
    per: dict[str, float] = defaultdict(float)
    for name, cpu in last.values():
        per[name[:100]] += cpu
    return proc.returncode, dict(per)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--"]:
        argv = argv[1:]
    if not argv:
        print("usage: python -m bench.proc_cpu -- COMMAND [ARGS...]", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    code, per = measure(argv)
    wall = time.monotonic() - t0
    print("\n| CPU [s] | process |\n| ---: | --- |")
    for name, cpu in sorted(per.items(), key=lambda kv: -kv[1]):
        if cpu >= 0.05:
            print(f"| {cpu:.1f} | `{name}` |")
    total = sum(per.values())
    print(
        f"| **{total:.1f}** | all, in {wall:.1f} s of wall time ({total / wall:.2f} cores busy) |"
    )
    return code


if __name__ == "__main__":
    sys.exit(main())
