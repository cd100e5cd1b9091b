"""Progress bars on standard error (tqdm), with sweep-point counts.

The bars go to stderr so that ``hexopt solve --json`` keeps stdout for the document.
"""

from __future__ import annotations

import sys

from tqdm import tqdm

__all__ = ["progress", "show_counts", "PointProgress"]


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
