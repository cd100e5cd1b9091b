"""Progress bars on standard error (tqdm), with sweep-point counts.

The bars go to stderr so that ``hexopt solve --json`` keeps stdout for the document.
"""

from __future__ import annotations

import sys

from tqdm import tqdm

__all__ = ["progress", "show_counts", "PointProgress", "RunProgress"]


def progress(iterable=None, total=None, desc="", enabled=True):
    """A tqdm bar over ``iterable`` (or of ``total`` steps), silent unless ``enabled``.

    Parameters
    ----------
    iterable : iterable, optional
        Items to iterate over; omit to update the bar by hand (``bar.update(1)``).
    total : int, optional
        Number of steps (taken from ``len(iterable)`` when possible).
    desc : str
        Label in front of the bar.
    enabled : bool
        False (``--quiet``) disables the bar entirely.
    """
    return tqdm(iterable, total=total, desc=desc, disable=not enabled, file=sys.stderr,
                dynamic_ncols=True, leave=False)


def show_counts(bar, *, done: int, failed: int):
    """Show ``done=N failed=M`` sweep points in the bar's postfix."""
    bar.set_postfix(done=done, failed=failed, refresh=False)


class PointProgress:
    """A bar over sweep points that counts the finished and the failed ones.

    Examples
    --------
    >>> with PointProgress(total=3, enabled=False) as bar:
    ...     bar.advance(ok=True); bar.advance(ok=False)
    >>> (bar.done, bar.failed)
    (2, 1)
    """

    def __init__(self, total, desc="points", enabled=True):
        self.bar = progress(total=total, desc=desc, enabled=enabled)
        self.done = self.failed = 0

    def advance(self, ok=True, n=1):
        """Count ``n`` finished points (``ok=False``: they failed)."""
        self.done += n
        self.failed += 0 if ok else n
        show_counts(self.bar, done=self.done, failed=self.failed)
        self.bar.update(n)

    def close(self):
        self.bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class RunProgress:
    """Progress of a whole run, phase by phase: one labelled bar per phase
    (``protocol1 [2/5] bifurcations``) and, through :mod:`logging` at DEBUG level (``-v``),
    what each phase does and how long it took.

    Parameters
    ----------
    phases : sequence of str
        The phases of the run, in order (names shown in the labels).
    desc : str
        Prefix of every label (the problem name).
    enabled : bool
        False (``--quiet``): no bars; the log messages are still emitted.
    logger : logging.Logger, optional
        Default ``hexopt.app.progress``.

    Attributes
    ----------
    times : dict
        Wall time [s] of every finished phase, by name.

    Examples
    --------
    >>> run = RunProgress(["sweep", "outputs"], desc="demo", enabled=False)
    >>> with run.phase("sweep", total=2, what="two speeds") as bar:
    ...     bar.advance(); bar.advance()
    >>> run.label("outputs"), sorted(run.times)
    ('demo [2/2] outputs', ['sweep'])
    """

    def __init__(self, phases, *, desc="", enabled=True, logger=None):
        import logging
        self.phases = list(phases)
        self.desc, self.enabled = desc, enabled
        self.log = logger or logging.getLogger(__name__)
        self.times = {}

    def label(self, name: str) -> str:
        """``<desc> [k/n] <name>``."""
        k = self.phases.index(name) + 1 if name in self.phases else "?"
        return f"{self.desc} [{k}/{len(self.phases)}] {name}".strip()

    def phase(self, name: str, total=None, what: str = "", bar: bool = True):
        """A context manager for phase ``name``: yields a :class:`PointProgress` over
        ``total`` steps (None: unknown; its bar is still shown with the label), or None
        with ``bar=False`` (a phase that shows its own bar under :meth:`label`), and logs
        ``what`` at the start and the wall time at the end."""
        show = bar
        import contextlib
        import time

        @contextlib.contextmanager
        def run():
            label = self.label(name)
            self.log.debug("%s: %s", label, what or "started")
            t0 = time.perf_counter()
            points = PointProgress(total, desc=label, enabled=self.enabled) if show else None
            try:
                yield points
            finally:
                if points is not None:
                    points.close()
                self.times[name] = time.perf_counter() - t0
                self.log.debug("%s: done in %.2f s", label, self.times[name])
        return run()
