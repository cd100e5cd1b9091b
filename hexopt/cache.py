"""What the compile cache holds, and pruning it (``hexopt cache``).

The cache (:func:`hexopt.compiled.cache_dir`) holds four kinds of entries:

- libraries, ``NAME_KEY.so``: one compiled function or NLP each.  Their modification time is
  the time they were last loaded (every loader calls :func:`hexopt.compiled.mark_used`), so a
  library no run has loaded for weeks (of an older hexopt, whose keys no current source
  gives) can be told from one in use.
- tallies, ``NAME_KEY.cost``: the seconds runs have spent on a function uncompiled
  (:func:`hexopt.compiled.add_uncompiled_time`), which decide when it is compiled; pruned
  and cleared like the libraries.  A tally past its threshold with no library beside it
  is a function waiting for its background build (:meth:`CacheReport.waiting`).
- build markers, ``NAME_KEY.building``: a build under way, or one abandoned (older than
  :data:`~hexopt.compiled.BUILD_STALE_S` and the build process it names gone: a killed
  process or machine).
- build folders, ``NAME_XXXXXXXX/``: the C and the serialized functions of a build.  A killed
  build leaves its folder (up to 100 MB) behind.

Nothing here touches a build under way: a fresh marker, or a folder whose job still holds a
fresh marker or that was written to within :data:`~hexopt.compiled.BUILD_STALE_S`.  Each
detached build first removes the leftovers idle for a day (:func:`prune_leftovers`);
``hexopt cache prune`` removes them all, and the libraries unused for ``--days``.
"""

from __future__ import annotations

import enum
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from hexopt import compiled

__all__ = ["EntryKind", "EntryState", "Entry", "CacheReport", "survey", "prune",
           "prune_leftovers", "DEFAULT_UNUSED_DAYS"]

#: ``hexopt cache prune`` removes libraries not loaded for this many days.
DEFAULT_UNUSED_DAYS = 30.0
DAY_S = 86400.0
#: Each detached build first removes the leftovers idle this long (:func:`prune_leftovers`):
#: far past :data:`~hexopt.compiled.BUILD_STALE_S`, since an in-process gcc run on a large
#: function writes nothing in its folder for minutes.
AUTO_PRUNE_IDLE_S = DAY_S


class EntryKind(enum.Enum):
    LIBRARY = "library"
    TALLY = "uncompiled-time tally"
    MARKER = "build marker"
    FOLDER = "build folder"


class EntryState(enum.Enum):
    CACHED = "cached"          # a library
    BUILDING = "building"      # a marker or folder of a build under way: left alone
    ABANDONED = "abandoned"    # a marker or folder of a build that was stopped


@dataclass(frozen=True)
class Entry:
    """One entry of the cache.

    Attributes
    ----------
    path : Path
    kind : EntryKind
    state : EntryState
    size_bytes : int
        Bytes on disk (a folder's files summed).
    idle_s : float
        Seconds since it was last loaded (a library) or written (a marker or folder).
    seconds : float or None
        For a tally, the uncompiled time it holds [s] (None if unreadable, or not a tally).
    """

    path: Path
    kind: EntryKind
    state: EntryState
    size_bytes: int
    idle_s: float
    seconds: float | None = None


@dataclass(frozen=True)
class CacheReport:
    """The entries of the cache at ``root``, and why it cannot be used (``problem``, for
    people; None when it can)."""

    root: Path
    entries: tuple[Entry, ...]
    problem: str | None

    def of(self, state: EntryState) -> tuple[Entry, ...]:
        return tuple(e for e in self.entries if e.state is state)

    def unused(self, days: float) -> tuple[Entry, ...]:
        """Libraries not loaded for ``days`` days or more."""
        return tuple(e for e in self.of(EntryState.CACHED) if e.idle_s >= days * DAY_S)

    def waiting(self, after_s: float, name: str = "gait_nlp") -> tuple[Entry, ...]:
        """Tallies of the libraries ``name`` (``NAME_KEY``) of ``after_s`` [s] or more with
        no library beside them: functions past their compile threshold whose background
        build has not been started, or not finished (e.g. refused while other builds held
        the slots).  Each kind of function has its own threshold, hence one name."""
        libraries = {e.path for e in self.entries if e.kind is EntryKind.LIBRARY}
        return tuple(e for e in self.entries if e.kind is EntryKind.TALLY
                     and e.path.name.startswith(f"{name}_")
                     and e.seconds is not None and e.seconds >= after_s
                     and e.path.with_suffix(".so") not in libraries)

    def to_dict(self, waiting_after_s: float | None = None) -> dict:
        """JSON data: the root, the problem, and per state the count and bytes [B]; with
        ``waiting_after_s`` [s] also ``waiting``, the count of :meth:`waiting` (the gait
        NLPs) and their ``uncompiled_s`` [s] summed."""
        doc = {"root": str(self.root), "problem": self.problem,
               **{s.value: {"entries": len(self.of(s)),
                            "bytes": sum(e.size_bytes for e in self.of(s))}
                  for s in EntryState}}
        if waiting_after_s is not None:
            waiting = self.waiting(waiting_after_s)
            doc["waiting"] = {"entries": len(waiting),
                              "uncompiled_s": sum(e.seconds for e in waiting)}
        return doc


def survey(root: Path | None = None, now: float | None = None) -> CacheReport:
    """Every entry of the cache at ``root`` (default: this process's cache), by state."""
    root = Path(root or compiled.cache_dir())
    now = time.time() if now is None else now
    entries = []
    if root.is_dir():
        for path in sorted(root.iterdir()):
            entry = _entry(path, now)
            if entry is not None:
                entries.append(entry)
    return CacheReport(root, tuple(entries), compiled.cache_problem())


def _entry(path: Path, now: float) -> Entry | None:
    try:
        if path.is_dir():
            size, newest = _folder_stats(path)
            idle = now - newest
            busy = idle < compiled.BUILD_STALE_S or _job_holds_fresh_marker(path)
            return Entry(path, EntryKind.FOLDER,
                         EntryState.BUILDING if busy else EntryState.ABANDONED, size, idle)
        st = path.stat()
    except FileNotFoundError:  # removed by a build finishing meanwhile
        return None
    idle = now - st.st_mtime
    if path.suffix == ".so":
        return Entry(path, EntryKind.LIBRARY, EntryState.CACHED, st.st_size, idle)
    if path.suffix == compiled.TALLY_SUFFIX:  # pruned and cleared with the libraries
        return Entry(path, EntryKind.TALLY, EntryState.CACHED, st.st_size, idle,
                     compiled.read_tally(path))
    if path.suffix == ".building":  # the builds' own test of a marker
        return Entry(path, EntryKind.MARKER, EntryState.BUILDING
                     if compiled._fresh(path) else EntryState.ABANDONED, 0, idle)
    return None  # not hexopt's


def _folder_stats(folder: Path) -> tuple[int, float]:
    """Bytes of the files under ``folder`` and the newest modification time among them."""
    size, newest = 0, folder.stat().st_mtime
    for f in folder.rglob("*"):
        try:
            st = f.stat()
        except FileNotFoundError:
            continue
        size += st.st_size if f.is_file() else 0
        newest = max(newest, st.st_mtime)
    return size, newest


def _job_holds_fresh_marker(folder: Path) -> bool:
    """Whether the detached job of ``folder`` (its ``job.json``) has a fresh marker: a gcc
    run writes nothing in the folder until it ends, which may be minutes."""
    try:
        job = json.loads((folder / "job.json").read_text())
        markers = [Path(e["marker"]) for e in job["libraries"]]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return any(compiled._fresh(m) for m in markers)


def prune(report: CacheReport, *, unused_days: float | None,
          leftovers_idle_s: float = 0.0) -> tuple[Entry, ...]:
    """Remove the abandoned markers and folders of ``report`` idle for ``leftovers_idle_s``
    or more and its libraries not loaded for ``unused_days`` days (every library when 0;
    none when None); return what was removed.

    Builds under way are left alone.  A library removed while a run has it loaded stays
    usable by that run (the file is unlinked, not overwritten); a later run compiles it again.
    """
    doomed = [e for e in report.of(EntryState.ABANDONED) if e.idle_s >= leftovers_idle_s]
    if unused_days is not None:
        doomed += report.unused(unused_days)
    removed = []
    for e in doomed:
        try:
            if e.kind is EntryKind.FOLDER:
                shutil.rmtree(e.path)
            else:
                e.path.unlink()
        except FileNotFoundError:
            pass  # gone meanwhile: counts as removed
        removed.append(e)
    return tuple(removed)


def prune_leftovers() -> tuple[Entry, ...]:
    """Remove the leftovers of stopped builds idle for :data:`AUTO_PRUNE_IDLE_S`, and no
    library: what each detached build does first, so that killed builds do not pile up
    in a cache nobody prunes.  Errors (a read-only cache) are ignored."""
    try:
        return prune(survey(), unused_days=None, leftovers_idle_s=AUTO_PRUNE_IDLE_S)
    except OSError:
        return ()
