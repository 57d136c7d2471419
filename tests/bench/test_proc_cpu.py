"""``bench.proc_cpu``: the CPU of a command's whole process tree, per command line."""

from __future__ import annotations

import sys

from bench.proc_cpu import measure


def test_a_grandchild_is_counted_under_its_own_command_line() -> None:
    # half a second of CPU whatever the machine's speed (a fixed loop ended between two
    # samples on a fast one)
    burn = "import time\nwhile time.process_time() < 0.5: pass"
    # the child starts a grandchild that burns CPU; both are in the tree
    code, per = measure([sys.executable, "-c",
                         f"import subprocess, sys; subprocess.run([sys.executable, '-c', {burn!r}])"],
                        interval_s=0.05)  # fmt: skip
    assert code == 0
    grandchild = [
        cpu for name, cpu in per.items() if "process_time()" in name and "subprocess" not in name
    ]
    assert grandchild and grandchild[0] > 0.05, per
