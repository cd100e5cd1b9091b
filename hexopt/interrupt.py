"""Ctrl-C that stops a solve inside compiled code.

CasADi catches a SIGINT while Ipopt runs: Ipopt stops within an iteration, but the solve
returns normally (status ``NonIpopt_Exception_Thrown``) and Python never sees the
``KeyboardInterrupt``, so a sweep would go on to the next point.  :func:`interruptible`
notes the interrupt while the solver runs and raises ``KeyboardInterrupt`` once it has
returned (and turns the ``RuntimeError`` CasADi raises when the signal lands while it
evaluates a function, outside Ipopt's iterations, into the ``KeyboardInterrupt`` it is):

>>> with interruptible():                      # doctest: +SKIP
...     sol = solver(x0=w0, ...)               # Ctrl-C here raises after the call returns

Elsewhere a SIGINT can land inside a CasADi call that the caller treats as an ordinary
failure (a simulation with "no liftoff", a failed lifting leg), and the run would go on.
So the command line runs inside :func:`remembered`, which notes every SIGINT, and the
places that catch such failures, and every gait solve, call :func:`check`, which raises
``KeyboardInterrupt`` once one has arrived.
"""

from __future__ import annotations

import contextlib
import signal
import threading


_PENDING = {"remembering": False, "interrupted": False, "signal": signal.SIGINT}


def _remember(signum, frame):
    _PENDING.update(interrupted=True, signal=signum)
    raise KeyboardInterrupt


def exit_status() -> int:
    """128 + the number of the last interrupting signal inside :func:`remembered` (130 for
    SIGINT, 143 for SIGTERM): the shell's status of a process that signal ended."""
    return 128 + int(_PENDING["signal"])


@contextlib.contextmanager
def remembered():
    """Within the block, remember every SIGINT of this process (the command line runs each
    command inside it), so that :func:`check` raises even where the ``KeyboardInterrupt``
    itself was swallowed.  A SIGTERM is an interrupt too (``kill``, a batch system's time
    limit): the run stops the same way, its pool workers with it.  An exception that
    leaves the block after an interrupt arrived is that interrupt, as in
    :func:`interruptible` (e.g. numpy's ``SystemError`` "returned a result with an
    exception set" when the signal lands inside its conversion of a CasADi ``DM``).  The
    previous handlers are restored after the block."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _remember) for s in (signal.SIGINT, signal.SIGTERM)}
    _PENDING.update(remembering=True, interrupted=False, signal=signal.SIGINT)
    try:
        yield
    except Exception as exc:
        if _PENDING["interrupted"]:
            raise KeyboardInterrupt from exc
        raise
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _PENDING.update(remembering=False, interrupted=False)


def check():
    """Raise ``KeyboardInterrupt`` if a SIGINT arrived inside :func:`remembered` (a no-op
    outside it, e.g. for library callers that handle their own interrupts)."""
    if _PENDING["remembering"] and _PENDING["interrupted"]:
        raise KeyboardInterrupt


class _Interrupted:
    def __init__(self):
        self.seen = False

    def __call__(self, signum, frame):
        self.seen = True
        _PENDING.update(interrupted=True, signal=signum)
        raise KeyboardInterrupt  # CasADi's interrupt check sees this and stops Ipopt


@contextlib.contextmanager
def interruptible():
    """Raise ``KeyboardInterrupt`` after the block if SIGINT (or SIGTERM) arrived during it.

    Outside the main thread (where no signal handler can be set) the block runs unchanged.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    handler = _Interrupted()
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    except Exception as exc:
        # A SIGINT that lands in CasADi outside Ipopt's iterations (while a function is
        # evaluated) comes back as a RuntimeError naming the KeyboardInterrupt: it is one.
        if handler.seen:
            raise KeyboardInterrupt from exc
        raise
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    if handler.seen:
        raise KeyboardInterrupt
