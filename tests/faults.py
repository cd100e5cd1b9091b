"""Fault injection for the tests of issue 14: the faults a user's run meets, made on demand.

Every helper acts on real processes and real files, as a user would meet the fault:

- :func:`hexopt` / :func:`start_hexopt`: the real command in a fresh process;
- :func:`read_until`: read a running command's output up to a line that marks a phase;
- :func:`read_only`: a directory nothing can write into, even root (a read-only bind mount
  for root, ``chmod`` otherwise);
- :func:`corrupt`: a file cut off mid-write or overwritten with garbage;
- :func:`sigint_when`: Ctrl-C sent to a running command once a condition holds;
- :func:`wait_for`: poll a condition with a deadline;
- :func:`kill_one_worker`: SIGKILL one worker process of a dask cluster mid-run.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _env(env=None) -> dict:
    return dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT), **(env or {}))


def hexopt(*args, env=None, timeout=300) -> subprocess.CompletedProcess:
    """Run ``hexopt ARGS`` in a fresh process from the repository root; wait for it."""
    return subprocess.run([sys.executable, "-m", "hexopt.cli", *map(str, args)], cwd=ROOT,
                          env=_env(env), capture_output=True, text=True, timeout=timeout)


def start_hexopt(*args, env=None, **popen) -> subprocess.Popen:
    """Start ``hexopt ARGS`` in a fresh process and return at once (text pipes; ``popen``
    adds or replaces ``subprocess.Popen`` arguments, e.g. ``stderr=subprocess.STDOUT``)."""
    kwargs = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, **popen}
    return subprocess.Popen([sys.executable, "-m", "hexopt.cli", *map(str, args)], cwd=ROOT,
                            env=_env(env), text=True, **kwargs)


def read_until(stream, marker: str) -> list[str]:
    """Lines of a running process's ``stream`` up to the first containing ``marker``; fails
    the test (with the last lines read) if the stream ends first."""
    seen = []
    for line in stream:
        seen.append(line)
        if marker in line:
            return seen
    pytest.fail(f"no line with {marker!r}:\n" + "".join(seen[-20:]))


def wait_for(condition, timeout=120.0, every=0.02, what="the condition"):
    """Poll ``condition()`` until it is true; fail the test after ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(every)


def sigint_when(proc: subprocess.Popen, condition, timeout=120.0) -> float:
    """Send SIGINT (Ctrl-C) to ``proc`` once ``condition()`` holds; returns when it was
    sent (``time.perf_counter``).  Fails if the process ends first."""
    wait_for(lambda: condition() or proc.poll() is not None, timeout, what="the moment to interrupt")
    if proc.poll() is not None:
        pytest.fail(f"the process ended (status {proc.returncode}) before the interrupt")
    proc.send_signal(signal.SIGINT)
    return time.perf_counter()


def corrupt(path, how: str = "truncate"):
    """Damage a file: ``truncate`` cuts it in half (a crash mid-write), ``empty`` leaves
    it empty (a power cut after the rename of a file never fsynced), ``garbage``
    overwrites it with bytes that are not its format."""
    path = Path(path)
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "garbage":
        path.write_bytes(b"\x00\xff not what was written \xfe" * 4)
    else:
        raise ValueError(f"how = {how!r}: 'truncate', 'empty' or 'garbage'")


@contextlib.contextmanager
def read_only(path):
    """Make directory ``path`` (created if missing) read-only for the duration.

    Root ignores permission bits, so for root the directory is bind-mounted read-only on
    itself; where that is not allowed the test is skipped.  Restored on exit.
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        mode = path.stat().st_mode
        path.chmod(stat.S_IRUSR | stat.S_IXUSR)
        try:
            yield path
        finally:
            path.chmod(mode)
        return
    mount = shutil.which("mount")
    if mount is None or subprocess.run([mount, "--bind", "-o", "ro", str(path), str(path)],
                                       capture_output=True).returncode != 0:
        pytest.skip("running as root without a read-only bind mount: cannot make a "
                    "directory read-only")
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], capture_output=True, check=True)


def kill_one_worker(client) -> int:
    """SIGKILL one worker process of the dask cluster behind ``client``; returns its pid."""
    pids = client.run(os.getpid)
    pid = sorted(pids.values())[0]
    os.kill(pid, signal.SIGKILL)
    return pid
