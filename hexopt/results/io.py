"""Results on disk: atomic JSON/text writes, output directories, sweep points, schedules.

Every file is written to a temporary file in the same directory, flushed to disk and moved
into place with :func:`os.replace`, so a crash or a full disk never leaves a half-written
result, and readers see either the old file or the new one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import hashlib
import json
import math
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from hexopt.results.matfile import write_mat

__all__ = ["to_jsonable", "atomic_open", "write_json_atomic", "read_json", "write_text_atomic",
           "prepare_out_dir", "PointStore", "PointStoreMismatch", "point_key", "write_schedules",
           "read_schedules", "SCHEDULE_COLUMNS", "SOLVE_MARKERS"]

#: Entries whose presence marks a directory as holding results of ``hexopt solve``.
SOLVE_MARKERS = ("solution.json", "points")
#: Column names of schedules.csv, with units: time since the left-tripod touchdown, then
#: unstressed leg lengths l_i and hip positions d_i of legs 1-6.
SCHEDULE_COLUMNS = (("t_s",) + tuple(f"l{i}_m" for i in range(1, 7))
                    + tuple(f"d{i}_m" for i in range(1, 7)))


# ---------------------------------------------------------------------------------------
def to_jsonable(obj):
    """Plain JSON data from ``obj``.

    numpy scalars and arrays become Python numbers and (nested) lists, complex numbers become
    ``[re, im]``, NaN and infinities become ``None`` (JSON has neither), paths become strings,
    dataclasses and pydantic models become dicts.  Anything else raises ``TypeError``.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, (int, float)):
        return obj if isinstance(obj, int) or math.isfinite(obj) else None
    if isinstance(obj, complex):
        return [to_jsonable(obj.real), to_jsonable(obj.imag)]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return [to_jsonable(v) for v in sorted(obj)]
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(dataclasses.asdict(obj))
    if hasattr(obj, "model_dump"):
        return to_jsonable(obj.model_dump(mode="json"))
    raise TypeError(f"cannot write a {type(obj).__name__} to JSON: {obj!r:.80}")


def _fsync_dir(directory: Path):
    # Make the rename itself durable (POSIX); harmless to skip where unsupported.
    with contextlib.suppress(OSError, AttributeError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_open(path, mode="w", *, durable=True):
    """Open a temporary file next to ``path``; on success move it onto ``path`` (fsynced,
    readable by everyone like any result, the directory entry fsynced too); on any error
    remove it, so ``path`` is either the old file or the whole new one.

    ``durable=False`` skips both fsyncs (about 1 ms each here): the file is still whole
    after an interrupt or a crash of the process, but a power cut may leave it empty or
    lose it, so only files whose reader checks them (sweep points) are written so."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as fh:
            yield fh
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; results are for everyone to read
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    if durable:
        _fsync_dir(path.parent)


def write_json_atomic(path, obj, *, indent=2) -> Path:
    """Write ``obj`` (see :func:`to_jsonable`) as JSON to ``path`` atomically.

    ``indent=None`` writes one compact line, for files that only hexopt reads: json's C
    encoder serves only that case, several times faster than the indenting one."""
    return _write_plain_json(path, to_jsonable(obj), indent)


def _write_plain_json(path, data, indent, durable=True) -> Path:
    # ``data`` is already plain JSON data; dumps (not dump) writes it in one piece.
    text = json.dumps(data, indent=indent, allow_nan=False)
    with atomic_open(path, durable=durable) as fh:
        fh.write(text + "\n")
    return Path(path)


def read_json(path):
    """Read a JSON file."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path) as fh:
        fh.write(text)
    return Path(path)


# ---------------------------------------------------------------------------------------
#: The lock a running command holds on its output directory, and the manifest of what it wrote.
LOCK, MANIFEST = ".hexopt.lock", ".hexopt-manifest.json"
#: What hexopt commands write, for directories written before manifests existed.
KNOWN_OUTPUTS = frozenset({
    "solution.json", "points", "schedules.csv", "schedules.json", "schedules.mat",
    "branch.png", "optimum", "simulation.json", "export.json", "trajectory.csv",
    "trajectory.npz", "trajectory.png", "perturbation.png"})


class OutDirBusy(ValueError):
    """Another live hexopt process holds the output directory's lock."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    return True


def lock_out_dir(path) -> Path:
    """Take the lock of output directory ``path`` for this process.

    A lock left by a process that no longer runs is taken over.

    Raises
    ------
    OutDirBusy
        If a live process holds it; the message names the process.
    """
    lock = Path(path) / LOCK
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                held = json.loads(lock.read_text())
                pid = int(held["pid"])
            except (OSError, ValueError, KeyError, TypeError):
                held, pid = {}, -1
            if pid > 0 and pid != os.getpid() and _alive(pid):
                raise OutDirBusy(f"--out {path}: another hexopt run (pid {pid}, since "
                                 f"{held.get('since', '?')}) is writing there; wait for it "
                                 f"or choose another --out") from None
            lock.unlink(missing_ok=True)  # stale: its process is gone
            continue
        with os.fdopen(fd, "w") as f:
            json.dump({"pid": os.getpid(), "since": _dt.datetime.now().isoformat(
                timespec="seconds")}, f)
        return lock
    raise OutDirBusy(f"--out {path}: cannot take the lock {lock}")


def unwritable(path) -> str | None:
    """Why files cannot be created in directory ``path`` (None if they can).

    A real write of a temporary file, not :func:`os.access`: root passes ``os.access``
    on a read-only mount.  A missing directory is not a reason (it will be created).
    """
    path = Path(path)
    if not path.is_dir():
        return None
    try:
        fd, tmp = tempfile.mkstemp(dir=path, prefix=".hexopt-probe-")
    except OSError as err:
        return err.strerror or str(err)
    os.close(fd)
    os.unlink(tmp)
    return None


def unlock_out_dir(path):
    """Release this process's lock (nothing if another process holds it)."""
    lock = Path(path) / LOCK
    try:
        if int(json.loads(lock.read_text())["pid"]) == os.getpid():
            lock.unlink()
    except (OSError, ValueError, KeyError, TypeError):
        pass


def _manifest(path: Path) -> list[str] | None:
    try:
        return list(json.loads((path / MANIFEST).read_text())["entries"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def snapshot(path) -> dict:
    """``{entry name: modification time [ns]}`` of the top level of ``path``."""
    path = Path(path)
    return {e.name: e.stat().st_mtime_ns for e in path.iterdir()} if path.is_dir() else {}


def write_manifest(path, before: dict) -> list[str]:
    """Record the entries of ``path`` that are new or changed since the snapshot ``before``
    (:func:`snapshot`), with those of the previous manifest that still exist: what hexopt
    may move aside or remove later."""
    path = Path(path)
    old = _manifest(path) or []
    now = snapshot(path)
    new = [n for n, t in now.items() if n not in (LOCK, MANIFEST, "previous")
           and before.get(n) != t]
    entries = sorted({*new, *(n for n in old if n in now)})
    write_json_atomic(path / MANIFEST, {"entries": entries,
                                        "written": _dt.datetime.now().isoformat(timespec="seconds")})
    return entries


def own_outputs(path) -> list[str]:
    """Entries of ``path`` that hexopt wrote: its manifest, or for older directories the
    known output names.  Nothing else in the folder is ever moved or removed."""
    path = Path(path)
    listed = _manifest(path)
    names = listed if listed is not None else [e.name for e in path.iterdir()
                                               if e.name in KNOWN_OUTPUTS]
    return [n for n in names if (path / n).exists()] + \
        ([MANIFEST] if (path / MANIFEST).exists() else [])


def prepare_out_dir(path, *, resume: bool, overwrite: bool, markers=SOLVE_MARKERS,
                    stream=None):
    """Create the output directory without ever discarding earlier results silently.

    Only hexopt's own outputs are touched (:func:`own_outputs`: the manifest of the run
    that wrote them, or the known output names): other files in the folder, a ``.git``,
    the problem file, stay where they are.

    Parameters
    ----------
    path : str or Path
        Output directory; created if missing.
    resume : bool
        Keep everything (an interrupted sweep continues from its saved points).
    overwrite : bool
        Remove the earlier run's outputs, so none of it is left beside the new run's.
    markers : tuple of str
        Entries that mark earlier results.  If one exists and neither flag is set, the
        earlier outputs move to ``previous/<timestamp>/`` and a one-line note on ``stream``
        (default stderr) says where.

    Returns
    -------
    Path or None
        Where the earlier results went, or None if nothing moved.
    """
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{path} exists and is not a directory")
    path.mkdir(parents=True, exist_ok=True)
    if resume or not any((path / m).exists() for m in markers):
        return None
    own = own_outputs(path)
    if overwrite:
        for name in own:
            target = path / name
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            else:
                target.unlink(missing_ok=True)
        return None
    stamp = _dt.datetime.now().strftime("%Y%m%dT%H%M%S")
    dest = path / "previous" / stamp
    n = 1
    while dest.exists():
        dest, n = path / "previous" / f"{stamp}-{n}", n + 1
    dest.mkdir(parents=True)
    for name in own:
        os.replace(path / name, dest / name)
    print(f"note: earlier results in {path} moved to {dest}", file=stream or sys.stderr)
    return dest


# ---------------------------------------------------------------------------------------
_KEY = re.compile(r"[A-Za-z0-9_.+=-]+")


def point_key(**values) -> str:
    """A file-safe key from named numbers, e.g. ``point_key(V=0.25, f=10)`` -> ``"V=0.25_f=10"``.

    Numbers are written with 12 significant digits, enough to tell sweep points apart.
    """
    return "_".join(f"{k}={v:.12g}" if isinstance(v, (int, float, np.number)) else f"{k}={v}"
                    for k, v in values.items())


def fingerprint_key(fingerprint: dict) -> str:
    """Short hash of a run fingerprint (canonical JSON: key order and spacing do not matter)."""
    return _plain_key(to_jsonable(fingerprint))


def _plain_key(data) -> str:
    # The hash of data that is already plain JSON data.
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _flat(doc, prefix=""):
    if isinstance(doc, dict):
        out = {}
        for k, v in doc.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: doc}


def fingerprint_differences(old: dict, new: dict, most: int = 6) -> list[str]:
    """``"key: old -> new"`` for the dotted keys where two fingerprints differ."""
    a, b = _flat(old), _flat(new)
    keys = sorted(k for k in set(a) | set(b) if a.get(k, "<absent>") != b.get(k, "<absent>"))
    rows = [f"{k}: {a.get(k, '<absent>')!r} -> {b.get(k, '<absent>')!r}" for k in keys[:most]]
    return rows + ([f"... and {len(keys) - most} more"] if len(keys) > most else [])


class PointStoreMismatch(ValueError):
    """``--resume`` in a directory whose points another run (another problem, solver or
    hexopt version) produced; the message lists what differs."""


class PointStore:
    """One JSON file per finished sweep point, under ``DIR/points/<key>.json``, keyed by
    the content of the run that produced it.

    Each file is written atomically, so after an interruption every file present is a
    complete point.  A run stamp ``points/run.json`` holds the run's *fingerprint* (the
    validated problem, the solver settings and the hexopt version: what decides a point's
    answer) and its hash; every point file holds that hash and a checksum of its own
    content.  :meth:`open` refuses to resume under another fingerprint, and
    :meth:`done_keys` reports only points that are intact and of this run: a corrupt,
    edited or foreign file is named in :attr:`rejected` and solved again, never trusted.

    Parameters
    ----------
    directory : str or Path
        The output directory (the points go to its ``points/`` subdirectory).
    fingerprint : dict or None
        What identifies the run; None: no check (a store for tests and tools).
    """

    STAMP = "run.json"

    def __init__(self, directory, fingerprint: dict | None = None):
        self.root = Path(directory) / "points"
        self.fingerprint = fingerprint
        self.run_key = fingerprint_key(fingerprint) if fingerprint is not None else None
        self.rejected: dict[str, str] = {}
        #: Why the run stamp could not be read (None if it could): each point is then
        #: checked against this run by the run key it carries.
        self.stamp_unreadable: str | None = None

    def open(self, resume: bool) -> "PointStore":
        """Check the run stamp (``resume``) and write this run's.

        A stamp that cannot be read (a corrupt ``run.json``) is no reason to refuse: every
        point file carries the key of the run that wrote it, so each is still checked on
        its own (:meth:`done_keys`); the reason is kept in :attr:`stamp_unreadable`.

        Raises
        ------
        PointStoreMismatch
            With ``resume``, when the stamp names another fingerprint.
        """
        stamp = self.root / self.STAMP
        if resume and self.fingerprint is not None and stamp.is_file():
            try:
                old = read_json(stamp)
                if not isinstance(old, dict):
                    raise ValueError(f"a JSON {type(old).__name__}, not an object")
            except (OSError, ValueError) as exc:
                self.stamp_unreadable = f"unreadable ({type(exc).__name__}: {exc})"
                old = {"key": self.run_key}
            if old.get("key") != self.run_key:
                diff = fingerprint_differences(old.get("fingerprint") or {}, self.fingerprint)
                raise PointStoreMismatch(
                    f"--resume: the points in {self.root} were solved for another run; "
                    f"what differs: {'; '.join(diff) or old.get('key')}. "
                    f"Rerun without --resume (old results move aside), or with the same "
                    f"problem and settings")
        if self.fingerprint is not None:
            write_json_atomic(stamp, {"key": self.run_key, "fingerprint": self.fingerprint})
        return self

    def _file(self, key: str) -> Path:
        if not isinstance(key, str) or not _KEY.fullmatch(key) or key.startswith(".") \
                or key == Path(self.STAMP).stem:
            raise ValueError(f"point key {key!r}: use letters, digits and _ . + = - "
                             "(see point_key)")
        return self.root / f"{key}.json"

    @staticmethod
    def _checksum(point) -> str:
        # ``point`` is plain JSON data: as written, or as read back.
        return _plain_key({"point": point})

    def save(self, key: str, point: dict) -> Path:
        """Store one finished point (any :func:`to_jsonable` data).

        A sweep writes one file a gait, so it is written as one compact line and not
        fsynced: :meth:`done_keys` checks every file against its checksum, and a point a
        power cut damaged is solved again like one never saved."""
        body = to_jsonable(point)
        return _write_plain_json(self._file(key), {"run": self.run_key,
                                                   "checksum": self._checksum(body),
                                                   "point": body}, None, durable=False)

    def _read(self, key: str):
        """The point stored under ``key``, or the reason it cannot be trusted (a str)."""
        try:
            doc = read_json(self._file(key))
        except FileNotFoundError:
            raise KeyError(key) from None
        except (OSError, ValueError) as exc:
            return f"unreadable ({type(exc).__name__}: {exc})"
        if not isinstance(doc, dict) or set(doc) != {"run", "checksum", "point"}:
            return "not a point file of this hexopt version"
        if doc["run"] != self.run_key:
            return "solved for another run"
        if doc["checksum"] != self._checksum(doc["point"]):
            return "edited since it was written (checksum mismatch)"
        return doc

    def load(self, key: str) -> dict:
        """A stored point; ``KeyError`` if it was never saved, ``ValueError`` if it is not
        intact or not of this run."""
        doc = self._read(key)
        if isinstance(doc, str):
            raise ValueError(f"{self._file(key)}: {doc}")
        return doc["point"]

    def done_keys(self) -> set[str]:
        """Keys of every intact point of this run; the others go to :attr:`rejected`
        (file name -> reason).  Temporary files of unfinished writes are ignored."""
        if not self.root.is_dir():
            return set()
        done = set()
        for path in self.root.glob("*.json"):
            if path.name.startswith(".") or path.name == self.STAMP:
                continue
            doc = self._read(path.stem)
            if isinstance(doc, str):
                self.rejected[path.name] = doc
            else:
                done.add(path.stem)
        return done

    def __contains__(self, key) -> bool:
        return self._file(key).is_file()

    def __len__(self) -> int:
        return len(self.done_keys())


# ---------------------------------------------------------------------------------------
def _schedule_columns(table) -> list[str]:
    missing = [c for c in SCHEDULE_COLUMNS if c not in table]
    if missing:
        raise ValueError(f"schedule table lacks columns {missing}; needs {list(SCHEDULE_COLUMNS)}")
    extra = [c for c in table if c not in SCHEDULE_COLUMNS]
    columns = list(SCHEDULE_COLUMNS) + extra
    shapes = {c: np.shape(table[c]) for c in columns}
    if len(set(shapes.values())) != 1 or len(shapes["t_s"]) != 1:
        raise ValueError(f"schedule columns must be 1-D of one length, got shapes {shapes}")
    return columns


def _cell(x) -> str:
    # repr round-trips doubles exactly; NaN (leg in swing) is an empty cell.
    return "" if not math.isfinite(x) else repr(float(x))


def write_schedules(directory, table: dict, metadata: dict | None = None) -> dict:
    """Write the l_i(t), d_i(t) schedules of one stride.

    Parameters
    ----------
    directory : str or Path
        Output directory.
    table : dict of 1-D arrays
        Columns :data:`SCHEDULE_COLUMNS` (``t_s``, ``l1_m`` .. ``l6_m``, ``d1_m`` .. ``d6_m``)
        of equal length, NaN where a leg swings; further columns are appended as given.
    metadata : dict, optional
        What a simulator needs to replay the gait (stride period, touchdown times, feet, k,
        m, I, ...); written to ``schedules.json`` with the list of columns.

    Returns
    -------
    dict
        Paths written, keys ``"csv"``, ``"json"``, ``"mat"``.
    """
    directory = Path(directory)
    columns = _schedule_columns(table)
    data = np.column_stack([np.asarray(table[c], float) for c in columns])
    lines = [",".join(columns)] + [",".join(_cell(x) for x in row) for row in data]
    paths = {"csv": write_text_atomic(directory / "schedules.csv", "\n".join(lines) + "\n")}
    meta = {"columns": columns, **(metadata or {})}
    paths["json"] = write_json_atomic(directory / "schedules.json", meta)
    with atomic_open(directory / "schedules.mat", "wb") as fh:
        write_mat(fh, {**{c: data[:, j] for j, c in enumerate(columns)},
                       "metadata_json": json.dumps(to_jsonable(meta), allow_nan=False)})
    paths["mat"] = directory / "schedules.mat"
    return paths


def read_schedules(directory) -> tuple[dict, dict]:
    """Read ``schedules.csv`` and ``schedules.json`` back: ``(table, metadata)``."""
    directory = Path(directory)
    text = (directory / "schedules.csv").read_text(encoding="utf-8").splitlines()
    columns = text[0].split(",")
    rows = [[float(c) if c else math.nan for c in line.split(",")] for line in text[1:] if line]
    data = np.array(rows, float).reshape(len(rows), len(columns))
    return {c: data[:, j] for j, c in enumerate(columns)}, read_json(directory / "schedules.json")
