"""Figure functions for tests/test_figures.py, importable by name in a spawned process."""

import os
import time
from pathlib import Path


def write_pid(path):
    """Write the id of the process that ran this into ``path``."""
    Path(path).write_text(str(os.getpid()))


def fail(message):
    raise ValueError(message)


def die_unless(pid, path):
    """Kill the process running this unless it is ``pid``; there, :func:`write_pid`."""
    if os.getpid() != pid:
        os._exit(3)
    write_pid(path)


def sleep(seconds):
    time.sleep(seconds)
