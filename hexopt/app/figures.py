"""Figures drawn in a process of their own, so that matplotlib's import overlaps the solve.

Importing matplotlib's plotting modules costs about 0.7 s (most of it its Artist classes
building their docstrings), a third of a one-gait ``hexopt solve``; CasADi holds the GIL,
so a thread cannot hide it.  A :class:`FigureProcess` is spawned when a solve starts, imports
the plotting modules on the second core while this process solves, and then draws each
figure it is sent.  The figure functions are named ``"module:function"`` because pickling
a function object would import its module (and matplotlib) here.

With one core, or with no figures to draw, the same calls run in this process (the same
files either way: the Agg backend draws the same pixels in any process).
"""

from __future__ import annotations

import importlib
import sys
from concurrent.futures.process import BrokenProcessPool
from functools import partial

from hexopt.app.parallel import LocalPool
from hexopt.cores import usable_cores

#: The module every solve's figures come from (imported by the figure process at its start).
PLOT_MODULES = ("hexopt.plots.bifurcation",)


def _function(target: str):
    """The function named ``"package.module:function"``."""
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


def _import(modules):
    for m in modules:
        importlib.import_module(m)


def _draw(target, args, kwargs):
    """The figure process's task: one figure."""
    return _function(target)(*args, **kwargs)


class FigureProcess:
    """Draw figures in one spawned process, started at construction.

    Use it as a context manager around the solve: a normal exit waits for every figure
    (re-raising a figure's exception as drawing it here would); an exception (a Ctrl-C)
    kills the process.

    Parameters
    ----------
    enabled : bool
        False (figures off): no process; :meth:`draw` draws here.  There is none either
        with one core, or where ``modules`` are imported already (a second solve in one
        process: drawing here then costs only the drawing).
    modules : tuple of str
        Imported by the process at its start.
    """

    def __init__(self, enabled: bool = True, modules: tuple[str, ...] = PLOT_MODULES):
        useful = enabled and usable_cores() >= 2 and not all(m in sys.modules for m in modules)
        self._pool = LocalPool(1, warm=partial(_import, modules)) if useful else None
        self._pending = []

    @property
    def separate(self) -> bool:
        """Whether figures are drawn in another process (else :meth:`draw` draws here)."""
        return self._pool is not None

    def draw(self, target: str, *args, **kwargs) -> None:
        """Draw ``target(*args, **kwargs)`` (``"module:function"``; the arguments are
        pickled): in the figure process if there is one, else here and now.  A figure
        sent to a process that has died is drawn here by :meth:`wait`, not at once (its
        caller may not have written its results yet)."""
        if self._pool is None:
            _draw(target, args, kwargs)
            return
        try:
            fut = self._pool.executor.submit(_draw, target, args, kwargs)
        except BrokenProcessPool:
            fut = None
        self._pending.append((fut, target, args, kwargs))

    def wait(self) -> None:
        """Wait for every figure sent; one whose process died is drawn here."""
        pending, self._pending = self._pending, []
        for fut, target, args, kwargs in pending:
            try:
                if fut is None:
                    raise BrokenProcessPool("the figure process had died")
                fut.result()
            except BrokenProcessPool:
                _draw(target, args, kwargs)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if self._pool is None:
            return False
        if exc_type is not None:
            self._pool.kill()
            return False
        try:
            self.wait()
        finally:
            # every figure is written (or raised): the idle process is killed, not shut
            # down, since an interpreter holding matplotlib takes about 0.3 s to exit
            self._pool.kill()
        return False
