"""``bench.proc_cpu``: the CPU of a command's whole process tree, per command line."""

from __future__ import annotations

import sys

from bench.proc_cpu import measure


def test_a_grandchild_is_counted_under_its_own_command_line() -> None:
    burn = "x = 0\nfor i in range(4_000_000): x += i"
    # the child starts a grandchild that burns CPU; both are in the tree
    code, per = measure([sys.executable, "-c",
                         f"import subprocess, sys; subprocess.run([sys.executable, '-c', {burn!r}])"])  # fmt: skip
    assert code == 0
    grandchild = [
        cpu for name, cpu in per.items() if "range(4_000_000)" in name and "subprocess" not in name
    ]
    assert grandchild and grandchild[0] > 0.05, per
