"""The cores this process may use: its CPU affinity (a batch system's or ``taskset``'s
share of the machine), not the machine's core count."""

from __future__ import annotations

import os


def usable_cores() -> int:
    """Cores this process may run on (>= 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
