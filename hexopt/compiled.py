"""Compiled CasADi functions: C code generation, gcc, a disk cache and ``casadi.external``.

CasADi evaluates a ``Function`` in a virtual machine; the same function generated as C and
compiled with ``gcc -O2`` runs 5-20 times faster.  :func:`compile_function` does that once
per function and keeps the shared library in a cache directory, keyed by a hash of the
function's serialization (plus flags, compiler and CasADi version), so later processes
only load it (a few ms).  Nothing is ever downloaded.

Where the cache lives, and switches:

=========================  =================================================================
``HEXOPT_CACHE``            cache directory (default ``$XDG_CACHE_HOME/hexopt`` or
                            ``~/.cache/hexopt``); never inside the repository
``HEXOPT_COMPILE``          ``auto`` (default): a :class:`LazyFunction` loads its library
                            if cached, else starts gcc in the background after
                            ``HEXOPT_COMPILE_AFTER`` calls (or :data:`COMPILE_AFTER_S`
                            uncompiled) and switches to the library when it is
                            ready; ``eager``: compile at the first call and
                            wait; ``0``: never compile
``HEXOPT_COMPILE_AFTER``    calls before ``auto`` compiles (default 20: a few gait solves
                            never start gcc; a sweep of 20 gaits, such as the main job's,
                            does, so its next run finds the library)
``CC``                      C compiler (default ``gcc``, then ``cc``)
=========================  =================================================================

If no compiler is found, or compilation fails, the uncompiled function is used (with a
single warning): results are the same, only slower.  At most :data:`MAX_BACKGROUND_BUILDS`
detached builds run at once per cache (gcc's memory); later ones wait their turn.
"""

from __future__ import annotations

import contextlib
import enum
import functools
import hashlib
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from hexopt.cores import usable_cores

#: Default optimisation flags (-O2: a gait function compiles in ~5 s).
DEFAULT_FLAGS = ("-O2",)

_locks: dict = {}
_locks_guard = threading.Lock()
_warned = set()


@dataclass
class CompileStats:
    """Where build time went in this process (for profiles).

    Attributes
    ----------
    codegen_s, gcc_s, load_s : float
        Wall time [s] spent generating C, in the compiler, and loading libraries.
    hits, misses : int
        Libraries found in the cache / compiled now.
    libraries : list of str
        Paths loaded, in order.
    """

    codegen_s: float = 0.0
    gcc_s: float = 0.0
    load_s: float = 0.0
    hits: int = 0
    misses: int = 0
    libraries: list = field(default_factory=list)


#: Running totals for this process.
STATS = CompileStats()


def cache_dir() -> Path:
    """The directory of compiled libraries (created on demand where it can be).

    Whether it can be used is :func:`cache_problem`'s question; where it cannot,
    :func:`enabled` is False and everything runs uncompiled.
    """
    env = os.environ.get("HEXOPT_CACHE")
    if env:
        root = Path(env)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = Path(base) / "hexopt"
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError:
        pass  # reported by cache_problem(); compilation is then off
    return root


@functools.lru_cache(maxsize=8)
def _probe(root: str) -> str | None:
    try:
        Path(root).mkdir(parents=True, exist_ok=True)
        # A real write, not os.access: root passes access checks on read-only mounts.
        with tempfile.NamedTemporaryFile(dir=root, prefix=".probe_"):
            pass
    except OSError as exc:
        return f"{type(exc).__name__}: {exc.strerror or exc}"
    return None


def cache_problem() -> str | None:
    """Why the cache directory cannot hold libraries (None if it can)."""
    return _probe(str(cache_dir()))


def compiler() -> str | None:
    """Path of the C compiler, or None if there is none."""
    return _which(os.environ.get("CC"))


@functools.lru_cache(maxsize=8)
def _which(cc):
    for name in (cc, "gcc", "cc"):
        if name:
            path = shutil.which(name)
            if path:
                return path
    return None


_policy = {"mode": None, "after": None}

#: Default calls before policy ``auto`` starts gcc.  At 100 the main job never compiled its
#: stride map (73 calls a run), so a new machine stayed uncompiled run after run.
COMPILE_AFTER = 20
#: ... or seconds a :class:`LazyFunction` has cost uncompiled in this process (its symbolic
#: build and its calls), whichever comes first.  A function built for a handful of calls
#: (a period-3 orbit's 6-stance Newton function and map: 0.25-0.35 s each, every run; the
#: sensitivities of one gait: 1 s) never reaches 20 calls, yet costs every run that much;
#: compiled once in the background, later runs load it instead.
COMPILE_AFTER_S = 0.2


def configure(mode: str | None = None, after: int | None = None):
    """Override ``HEXOPT_COMPILE`` and ``HEXOPT_COMPILE_AFTER`` for this process.

    Parameters
    ----------
    mode : {"auto", "eager", "off"} or None
        None restores the environment's setting.
    after : int or None
        Calls before an ``auto`` :class:`LazyFunction` compiles.
    """
    if mode is not None and mode not in ("auto", "eager", "off"):
        raise ValueError(f"mode = {mode!r}: 'auto', 'eager' or 'off'")
    if after is not None and (int(after) != after or after < 1):
        raise ValueError(f"after = {after!r}: a whole number >= 1")
    _policy.update(mode=mode, after=after)


def mode() -> str:
    """The compile policy in force: ``"auto"``, ``"eager"`` or ``"off"``."""
    if _policy["mode"] is not None:
        return _policy["mode"]
    env = os.environ.get("HEXOPT_COMPILE", "auto").strip().lower()
    if env in ("0", "no", "false", "off"):
        return "off"
    return "eager" if env == "eager" else "auto"


def compile_after() -> int:
    """Calls of a :class:`LazyFunction` before policy ``auto`` compiles it."""
    if _policy["after"] is not None:
        return _policy["after"]
    try:
        return max(1, int(os.environ.get("HEXOPT_COMPILE_AFTER", str(COMPILE_AFTER))))
    except ValueError:
        return COMPILE_AFTER


def enabled() -> bool:
    """Whether compilation is allowed and possible here.

    An unusable cache directory (``HEXOPT_CACHE`` unwritable, or not a directory) turns
    compilation off with one warning: the results are the same, only slower.
    """
    if mode() == "off" or compiler() is None:
        return False
    problem = cache_problem()
    if problem is not None:
        _warn_once(("cache", str(cache_dir())),
                   f"hexopt: the compile cache {cache_dir()} cannot be written ({problem}); "
                   f"running uncompiled (set HEXOPT_CACHE to a writable directory)")
        return False
    return True


def _warn_once(key, message):
    if key not in _warned:
        _warned.add(key)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


def _key(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part.encode() if isinstance(part, str) else part)
        h.update(b"\0")
    return h.hexdigest()[:20]


def compile_source(source: str | None, name: str, flags=DEFAULT_FLAGS, key: str | None = None,
                   make_source=None) -> Path | None:
    """Compile C source into a cached shared library; return its path (None on failure).

    Parameters
    ----------
    source : str or None
        C source; may be None when ``make_source`` is given (then it is only generated if
        the library is not cached yet).
    name : str
        Stem of the library file name (letters, digits, underscores).
    flags : sequence of str
        Compiler flags besides ``-shared -fPIC``.
    key : str, optional
        Cache key; default: a hash of the source.  Must change whenever the source does.
    make_source : callable, optional
        ``make_source() -> str``, called on a cache miss when ``source`` is None.
    """
    cc = compiler()
    if cc is None or not enabled():
        return None
    flags = tuple(flags)
    if key is None:
        key = _key(source, *flags, cc, ca.__version__)
    lib = _library_path(name, key)
    if lib.exists():
        STATS.hits += 1
        return lib
    with _locks_guard:
        lock = _locks.setdefault(lib.name, threading.Lock())
    with lock:  # one compile per library; different libraries compile in parallel
        if lib.exists():
            STATS.hits += 1
            return lib
        if source is None:
            t = time.perf_counter()
            source = make_source()
            STATS.codegen_s += time.perf_counter() - t
        tmpdir = tempfile.mkdtemp(prefix=f"{name}_", dir=cache_dir())
        try:
            c_file = Path(tmpdir) / f"{name}.c"
            c_file.write_text(source)
            out = Path(tmpdir) / f"{name}.so"
            t = time.perf_counter()
            proc = subprocess.run(_cc_command(cc, flags, c_file, out), capture_output=True,
                                  text=True)
            STATS.gcc_s += time.perf_counter() - t
            if proc.returncode != 0:
                _warn_once(("cc", name), f"hexopt: compiling {name} failed, using the uncompiled "
                                         f"function: {proc.stderr.strip()[:500]}")
                return None
            os.replace(out, lib)  # atomic: concurrent workers never see half a library
            STATS.misses += 1
        finally:
            shutil.rmtree(tmpdir, ignore_errors=True)
    return lib


def _cc_command(cc, flags, c_file: Path, out: Path) -> list[str]:
    """The compiler call that makes the shared library ``out`` from ``c_file``."""
    return [cc, *flags, "-shared", "-fPIC", str(c_file), "-o", str(out), "-lm"]


def _load(name: str, lib: Path) -> ca.Function | None:
    """``casadi.external`` of a cached library (None, with one warning, if it cannot load)."""
    t = time.perf_counter()
    try:
        ext = ca.external(name, str(lib))
    except RuntimeError as exc:  # e.g. a truncated library from a crashed writer
        _warn_once(("load", str(lib)), f"hexopt: cannot load {lib}: {exc}")
        return None
    STATS.load_s += time.perf_counter() - t
    STATS.libraries.append(str(lib))
    mark_used(lib)
    return ext


def mark_used(lib) -> None:
    """Stamp cached library ``lib`` as used now: its modification time is the time of its
    last use, which ``hexopt cache prune`` goes by (access times are not kept on every
    file system).  Every loader of a library calls it."""
    with contextlib.suppress(OSError):  # a read-only cache
        os.utime(lib)


def generate_c(functions, prefix="hexopt_gen", avoid_stack=False) -> str:
    """C source of several CasADi functions in one translation unit.

    ``prefix`` names the unit's internal helper symbols (keep it unique per library).
    ``avoid_stack`` keeps the intermediates in the work vector instead of local scalars:
    the same operations, so the same numbers, but gcc's memory on a function of
    hundreds of thousands of instructions stays bounded (``hess_rest`` of the
    optimal-control NLP: 5.2 GB at -O1 with it; -O0 passed 12 GB in 28 s without).
    """
    cg = ca.CodeGenerator(prefix, {"with_header": False, "avoid_stack": bool(avoid_stack)})
    for fn in functions:
        cg.add(fn)
    return cg.dump()


def function_key(functions, flags=DEFAULT_FLAGS) -> str:
    """Cache key of a group of functions: hash of their serializations and the toolchain."""
    return _key(*(fn.serialize() for fn in functions), *flags, compiler() or "", ca.__version__)


PACKAGE = "hexopt"


@functools.lru_cache(maxsize=None)
def source_digest(module: str | None = None) -> str:
    """Hash of the hexopt sources that can change what ``module`` builds (milliseconds, once).

    That is the file of ``module`` and of every hexopt module it imports, transitively
    (:func:`source_closure`).  With ``module`` None, or one that is not a hexopt module
    (a test's builder), it is every source file of the package.  So an edit of the command
    line, the figures or the paper's studies keeps the compiled libraries of the model's
    functions, which a change of their own code or of anything it imports renames.

    Where no source file can be read (an install without them), a value of this process
    alone: its libraries are then never taken for another version's.
    """
    return sources_digest(Path(__file__).resolve().parent, module)


def sources_digest(root: Path, module: str | None = None) -> str:
    """:func:`source_digest` of the package in folder ``root``."""
    try:
        paths = source_closure(root, module) if module else None
    except (OSError, ValueError):
        paths = None
    if paths is None:
        paths = sorted(root.rglob("*.py"))
    h = hashlib.sha256()
    for path in paths:
        h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest() if paths else f"unknown sources {os.getpid()} {time.time_ns()}"


#: An import statement of a hexopt module, at any indent (also inside a function):
#: ``import hexopt.x`` or ``from hexopt.x import a, b`` (names in parentheses may span
#: lines).  A regular expression, not the ast module: parsing took 0.24 s of a run's
#: start-up for three builders' closures, this 20 ms for all seven; what it may also
#: match (an import in a docstring) only widens a closure.
_IMPORT = re.compile(r"^[ \t]*(?:import[ \t]+(hexopt(?:\.\w+)*)"
                     r"|from[ \t]+(hexopt(?:\.\w+)*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#]*))",
                     re.MULTILINE)


def source_closure(root: Path, module: str) -> list[Path] | None:
    """The source files of ``module`` and of the hexopt modules it imports, transitively.

    ``root`` is the package's folder.  Every import statement of a file counts, those
    inside functions too (hexopt imports heavy modules where they are used), and each
    package's ``__init__.py`` on the way.  None if ``module`` is not a module of the
    package under ``root``.
    """
    def path_of(name):
        p = root.joinpath(*name.split(".")[1:])
        return p / "__init__.py" if (p / "__init__.py").is_file() else \
            p.with_suffix(".py") if p.with_suffix(".py").is_file() else None

    if module.split(".")[0] != PACKAGE or path_of(module) is None:
        return None
    seen, missing, todo = {}, set(), [module]
    while todo:
        parts = todo.pop().split(".")
        for i in range(1, len(parts) + 1):  # the packages on the way, then the module
            name = ".".join(parts[:i])
            if name in seen or name in missing:
                continue
            path = path_of(name)
            if path is None:  # a function or class imported from a module
                missing.add(name)
                continue
            seen[name] = path
            todo += _imported(path, path.stat().st_mtime_ns)
    return sorted(seen.values())


@functools.lru_cache(maxsize=None)
def _imported(path: Path, mtime_ns: int) -> list[str]:
    """The hexopt modules a source file names in its imports (once per file version: the
    closures of a run's builders share most of their files)."""
    out = set()
    for plain, base, names in _IMPORT.findall(path.read_text(encoding="utf-8")):
        out.add(plain or base)
        if base:  # "from hexopt import compiled" names a module, "from hexopt.x import f" not
            out |= {f"{base}.{n.split()[0]}" for n in names.strip("()").split(",") if n.split()}
    return sorted(out)


def recipe_key(name: str, *parts, flags=DEFAULT_FLAGS, builder: str | None = None) -> str:
    """Cache key of a function named by how hexopt builds it, without building it.

    ``parts`` (strings) name the builder's arguments; with the hash of the sources of
    ``builder`` (the module that builds the function) and what it imports
    (:func:`source_digest`: any change of the code that builds the function changes the
    key; None: every hexopt source), the flags and the toolchain they decide the
    function.  For the functions that take seconds to build and to serialize
    (:func:`function_key`), whose cached library a run can then load without either.
    """
    return _key("recipe", name, source_digest(builder), *parts, *flags, compiler() or "",
                ca.__version__)


def _library_path(name, key) -> Path:
    return cache_dir() / f"{name}_{key}.so"


#: Suffix of a library's tally: the uncompiled time spent on its function, over every run.
TALLY_SUFFIX = ".cost"


def read_tally(path: Path) -> float | None:
    """The seconds [s] the tally file ``path`` holds; None if there is none or it cannot be
    read (being replaced, or written by something else)."""
    try:
        return float(path.read_text(encoding="ascii"))
    except (OSError, ValueError):
        return None


def uncompiled_time(name: str, key: str) -> float:
    """The tally [s] of library (``name``, ``key``) over every run so far, without adding
    to it: 0 if there is none (:func:`add_uncompiled_time`)."""
    return read_tally(_library_path(name, key).with_suffix(TALLY_SUFFIX)) or 0.0


def add_uncompiled_time(name: str, key: str, seconds: float) -> float:
    """Add ``seconds`` [s] spent uncompiled on the function of library (``name``, ``key``)
    to its tally in the cache; return the tally over every run so far, this one included.

    The compile policy can then count a function's cost across runs, where a run in many
    short processes stays below any per-process threshold.  Two processes adding at once
    may lose one addition, which only delays a build.  Without a usable cache, ``seconds``.
    """
    path = _library_path(name, key).with_suffix(TALLY_SUFFIX)
    total = (read_tally(path) or 0.0) + seconds  # none yet, or unreadable: start again
    try:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(repr(total), encoding="ascii")
        os.replace(tmp, path)
    except OSError:
        pass
    return total


def is_cached(name: str, key: str) -> bool:
    """Whether the library ``name`` with cache key ``key`` has been compiled already."""
    return _library_path(name, key).exists()


def is_building(name: str, key: str) -> bool:
    """Whether the library ``name`` with cache key ``key`` is being built (a fresh marker)."""
    return _fresh(_library_path(name, key).with_suffix(".building"))


def load_cached(name: str, key: str) -> ca.Function | None:
    """The function ``name`` of its cached library (key ``key``), or None if there is none
    (or it cannot load, or compilation is off); never builds anything."""
    if not enabled() or not is_cached(name, key):
        return None
    ext = _load(name, _library_path(name, key))
    if ext is not None:
        STATS.hits += 1
    return ext


def compile_function(fn: ca.Function, flags=DEFAULT_FLAGS, key: str | None = None,
                     avoid_stack: bool = False) -> ca.Function:
    """The compiled equivalent of ``fn`` (same name, inputs, outputs), or ``fn`` itself.

    Returns ``fn`` unchanged when compilation is disabled, no compiler is found, or the
    compiler fails (a warning says why).  The result evaluates numerically (also inside
    other CasADi expressions) but has no derivatives: differentiate ``fn`` instead.
    ``avoid_stack``: as :func:`generate_c`.
    """
    if not enabled():
        if compiler() is None:
            _warn_once("nocc", "hexopt: no C compiler found; using uncompiled CasADi functions")
        return fn
    key = key or function_key([fn], (*flags, "avoid_stack") if avoid_stack else flags)
    lib = compile_source(None, fn.name(), flags, key=key,
                         make_source=lambda: generate_c([fn], f"{fn.name()}_gen", avoid_stack))
    if lib is None:
        return fn
    ext = _load(fn.name(), lib)
    return fn if ext is None else ext


#: Seconds after which another process's build marker counts as abandoned, unless it names
#: a live process of this machine: a detached build is at the lowest priority, so beside a
#: busy run its gcc can take far longer than this (a 4 MB C file: 13 minutes' wall time
#: for 1.5 minutes of CPU, seen beside a `hexopt reproduce`).
BUILD_STALE_S = 600.0
#: ... and after which even a marker whose process is alive counts as abandoned (its pid
#: may be another process's by then, after a reboot).
BUILD_ABANDONED_S = 6 * 3600.0


#: Detached builds at once in one cache: gcc takes 0.3-4 GB a build, and a cold
#: ``hexopt reproduce`` on two cores had 20 running (18 of 24 GB in use).  Past the cap a
#: function stays uncompiled and tries again later (or in a later run).
MAX_BACKGROUND_BUILDS = max(2, usable_cores())
#: Calls between a waiting function's looks at the cache: for the library another process
#: builds, or, for a build put off by the cap, for a free place to start its own.
RECHECK_CALLS = 50


class BuildRunning(Exception):
    """Another process is already compiling this library."""


def builds_running(name: str | None = None, cache: Path | None = None) -> int:
    """Detached builds under way in the cache (fresh ``.building`` markers), of the
    libraries of ``name`` only if given; in ``cache`` instead of this process's."""
    pattern = f"{name}_*.building" if name else "*.building"
    return sum(map(_fresh, Path(cache or cache_dir()).glob(pattern)))


def _fresh(marker: Path) -> bool:
    """Whether build marker ``marker`` stands for a build under way: it is there and
    younger than :data:`BUILD_STALE_S`, or younger than :data:`BUILD_ABANDONED_S` and the
    process it names (:func:`_set_owner`) is alive on this machine.  Otherwise the build
    was abandoned (a killed process or machine)."""
    age = _age(marker)
    if age is None:
        return False
    return age < BUILD_STALE_S or (age < BUILD_ABANDONED_S and _owner_alive(marker))


def _set_owner(marker: Path, pid: int) -> None:
    """Write into ``marker`` the build process ``pid`` and this machine's name, if the
    marker is still there (the build may have finished and removed it already)."""
    try:
        fd = os.open(marker, os.O_WRONLY | os.O_TRUNC)  # no O_CREAT: never bring one back
    except FileNotFoundError:
        return
    with os.fdopen(fd, "w") as fh:
        fh.write(f"{pid} {socket.gethostname()}\n")


def _owner_alive(marker: Path) -> bool:
    """Whether the process ``marker`` names is alive on this machine (False for a marker
    without an owner, or another machine's: a cache shared between machines)."""
    try:
        pid, host = marker.read_text().split()
        pid = int(pid)
    except (OSError, ValueError):  # gone, empty, or being written
        return False
    if host != socket.gethostname() or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        pass
    return True


def _claim(marker: Path) -> bool:
    """Create the build marker ``marker``; False if another process's fresh one is there.

    A marker that is no longer :func:`_fresh` is an abandoned build (a killed process or
    machine): it is taken over, emptied of its old owner.
    """
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        return True
    except FileExistsError:
        if _age(marker) is None or _fresh(marker):  # it just finished, or is running
            return False
        marker.write_bytes(b"")
        return True


def _age(marker: Path) -> float | None:
    """Seconds since build marker ``marker`` was made, or None if it is gone."""
    try:
        return time.time() - marker.stat().st_mtime
    except FileNotFoundError:
        return None


#: Lowest priority for a detached build, in two steps.  Where the kernel groups processes
#: by session for scheduling (Linux's autogroup), a detached build's new session is a
#: group of its own with a full group's share, and a process's nice value weighs only
#: within its group: ``nice -n 19`` alone left a build a whole core beside the run (seen
#: as the run going at half speed on two cores).  So the session's group is lowered
#: first (``/proc/self/autogroup``, where it exists), then the process.
_LOW_PRIORITY = ('{ echo 19 > /proc/self/autogroup; } 2>/dev/null; '
                 'command -v nice >/dev/null 2>&1 && exec nice -n 19 "$@"; exec "$@"')


def _nice() -> list:
    """The command prefix that runs a background build at the lowest priority (the run
    goes first): :data:`_LOW_PRIORITY` where ``sh`` exists."""
    return ["sh", "-c", _LOW_PRIORITY, "sh"] if shutil.which("sh") else []


class BackgroundBuild:
    """gcc on a function's C code in a detached process that installs the library itself.

    The C source is generated here (it needs the function); the compiler then runs in its
    own session, so neither the end of this process nor a Ctrl-C stops it: the library
    reaches the cache (atomically, by ``mv``) for the next run even when this one is done
    first.  A marker ``<library>.building`` (removed by the build) keeps other processes
    from compiling the same library meanwhile (:class:`BuildRunning`).  :meth:`done` polls
    without blocking.
    """

    def __init__(self, fn: ca.Function, flags, key: str):
        cc = compiler()
        if cc is None:
            raise RuntimeError("no C compiler")
        self.name, self.lib = fn.name(), _library_path(fn.name(), key)
        marker = self.lib.with_suffix(".building")
        if not _claim(marker):
            raise BuildRunning(str(marker))
        t = time.perf_counter()
        tmpdir = tempfile.mkdtemp(prefix=f"{self.name}_", dir=cache_dir())
        c_file, out = Path(tmpdir) / f"{self.name}.c", Path(tmpdir) / f"{self.name}.so"
        c_file.write_text(generate_c([fn], f"{self.name}_gen"))
        # the folder's owner, as a detached job's: `hexopt cache` leaves it while the
        # marker is fresh (gcc writes nothing in it for minutes)
        _write_job(Path(tmpdir), {"kind": "function", "libraries": [
            {"name": self.name, "lib": str(self.lib), "marker": str(marker), "claimed": True}]})
        STATS.codegen_s += time.perf_counter() - t
        compile_cmd = shlex.join(_cc_command(cc, flags, c_file, out))
        script = (f"{compile_cmd} && mv -f {shlex.quote(str(out))} {shlex.quote(str(self.lib))}; "
                  f"rm -rf {shlex.quote(tmpdir)}; rm -f {shlex.quote(str(marker))}")
        self.started = time.perf_counter()
        self.proc = subprocess.Popen([*_nice(), "sh", "-c", script], stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True)
        _set_owner(marker, self.proc.pid)  # _nice() execs: this pid runs the script to its end

    def done(self) -> bool:
        return self.proc.poll() is not None

    def wait(self) -> None:
        self.proc.wait()

    def load(self) -> ca.Function | None:
        """The compiled function once the build is done (None if gcc failed)."""
        STATS.gcc_s += time.perf_counter() - self.started
        if not self.lib.exists():
            _warn_once(("cc", self.name), f"hexopt: compiling {self.name} failed (exit "
                       f"{self.proc.returncode}); using the uncompiled function")
            return None
        STATS.misses += 1
        return _load(self.name, self.lib)


class LazyFunction:
    """A numeric stand-in for a ``casadi.Function`` that switches to compiled code.

    Calls go to ``fn`` until the compiled library is there: at construction if it is
    already cached; else, under policy ``auto``, gcc starts in the background
    (:class:`BackgroundBuild`) after :func:`compile_after` calls, or once building and
    calling ``fn`` has cost :data:`COMPILE_AFTER_S`, and the calls switch to the library at
    the first call after it is ready (the calls in between are not held up; a build that
    lands after the process ends serves the next run); under ``eager`` the first call
    compiles and waits.  The generated C performs the
    operations of ``fn`` in its order, so the results are the same either way (the tests
    compare to 1e-14).

    Parameters
    ----------
    fn : casadi.Function, optional
    flags : sequence of str
        Compiler flags.
    build : callable, optional
        ``build() -> casadi.Function``, instead of ``fn``: the function is only built when
        it is needed (a call before its library is there, or the compile), not when the
        cached library can be loaded.  Needs ``name`` and ``key`` (:func:`recipe_key`).
    name : str, optional
        The function's name (with ``build``).
    key : str, optional
        Cache key (with ``build``; default for ``fn``: :func:`function_key`).
    """

    def __init__(self, fn: ca.Function | None = None, flags=DEFAULT_FLAGS, *, build=None,
                 name: str | None = None, key: str | None = None):
        if fn is None and (build is None or name is None or key is None):
            raise ValueError("LazyFunction needs fn, or build with name and key")
        self._function, self._builder, self.flags = fn, build, tuple(flags)
        self.name = fn.name() if fn is not None else name
        self.calls, self.compiled, self._tried = 0, False, False
        self.uncompiled_s = 0.0  # seconds spent building fn and in its calls, this process
        self._impl, self._key, self._build, self._elsewhere = fn, key, None, False
        self._deferred_at = None  # calls when a build was put off (too many running)
        if enabled() and mode() == "auto" and is_cached(self.name, self.key):
            self.compile()

    @property
    def function(self) -> ca.Function:
        """The CasADi function (built now if it was given by ``build``)."""
        if self._function is None:
            t = time.perf_counter()
            self._function = self._builder()
            self.uncompiled_s += time.perf_counter() - t
        return self._function

    @property
    def key(self) -> str:
        if self._key is None:
            self._key = function_key([self.function], self.flags)
        return self._key

    @property
    def building(self) -> bool:
        """Whether a background build is under way."""
        return self._build is not None

    def compile(self) -> bool:
        """Compile (or load) now, waiting for a background build; return whether compiled
        code is in use."""
        self._tried = True
        if self._build is not None:
            self._build.wait()
            self._finish_build()
        if not self.compiled and enabled():
            impl = _load(self.name, _library_path(self.name, self.key)) \
                if is_cached(self.name, self.key) else None  # without building the function
            if impl is None:
                impl = compile_function(self.function, self.flags, key=self.key)
            self.compiled = impl is not self._function
            self._impl = impl
        return self.compiled

    def _start_build(self):
        self._tried = True  # tried once: a failure falls back for good
        if not enabled():
            return
        if is_cached(self.name, self.key):
            self.compile()
            return
        if builds_running() >= MAX_BACKGROUND_BUILDS:
            self._deferred_at = self.calls
            return
        try:
            self._build = BackgroundBuild(self.function, self.flags, self.key)
        except BuildRunning:  # another process compiles it: load it when it is there
            self._elsewhere = True
        except (OSError, RuntimeError) as exc:  # no sh, no compiler, unwritable cache
            _warn_once(("bg", self.name), f"hexopt: background compile of "
                       f"{self.name} not started ({exc}); compiling now")
            self.compile()

    def _finish_build(self):
        impl, self._build = self._build.load(), None
        if impl is not None:
            self._impl, self.compiled = impl, True

    def _count(self):
        self.calls += 1
        if self._build is not None and self._build.done():
            self._finish_build()
        elif self._elsewhere and self.calls % RECHECK_CALLS == 0 and is_cached(self.name, self.key):
            self._elsewhere = False
            self.compile()  # loads the other process's library
        elif self._deferred_at is not None and \
                self.calls - self._deferred_at >= RECHECK_CALLS:
            self._deferred_at = None
            self._start_build()
        if not self._tried and self.calls >= (1 if mode() == "eager" else compile_after()):
            if mode() == "eager":
                self.compile()
            else:
                self._start_build()

    def _callable(self):
        if self._impl is None:  # neither loaded nor built yet
            self._impl = self.function
        return self._impl

    def _timed(self, method, args):
        impl = self._callable()
        if self.compiled:
            return getattr(impl, method)(*args)
        t = time.perf_counter()
        out = getattr(impl, method)(*args)
        self.uncompiled_s += time.perf_counter() - t
        if not self._tried and mode() == "auto" and self.uncompiled_s >= COMPILE_AFTER_S:
            self._start_build()  # for the calls to come, or for the next run
        return out

    def __call__(self, *args):
        self._count()
        return self._timed("__call__", args)

    def call(self, args):
        """``casadi.Function.call`` on a list of inputs (fewer conversions than ``__call__``)."""
        self._count()
        return self._timed("call", (args,))


def lazy_function(build, name: str, recipe, flags=DEFAULT_FLAGS) -> LazyFunction:
    """The :class:`LazyFunction` of ``build()`` (a function named ``name``).

    With ``recipe`` (strings that, with the sources of the module defining ``build`` and
    what it imports, decide what ``build`` returns: :func:`recipe_key`) the function is
    only built if its library is not cached; with ``recipe`` None (e.g. a model with its
    own physics) it is built now and keyed by its serialization.
    """
    if recipe is None:
        return LazyFunction(build(), flags)

    def checked():
        fn = build()
        if fn.name() != name:  # the library's symbol is the function's name
            raise ValueError(f"lazy_function: built {fn.name()!r}, expected {name!r}")
        return fn

    key = recipe_key(name, *recipe, flags=flags, builder=getattr(build, "__module__", None))
    return LazyFunction(build=checked, name=name, key=key, flags=flags)


# --- Ipopt NLPs built from an oracle, compiled in a detached process ----------------------

#: Flags of the NLP libraries: -O1 (a design stack's 28 MB of C takes minutes at -O2).
NLP_FLAGS = ("-O1",)


def nlp_key(oracle: ca.Function, opts: dict, flags=NLP_FLAGS) -> str:
    """Cache key of the Ipopt NLP of ``oracle`` (``(x, p) -> (f, g)``) under ``opts``.

    CasADi derives the NLP's derivative functions from the oracle deterministically, so
    the oracle's serialization (milliseconds; the derivatives' own take seconds), the
    options, the flags and the toolchain name the library.
    """
    return _key(oracle.serialize(), repr(sorted(opts.items())), *flags, compiler() or "",
                ca.__version__)


def nlp_functions(solver) -> list:
    """The functions an nlpsol evaluates (its oracle first), as a library must hold them."""
    return [solver.oracle()] + [solver.get_function(n) for n in solver.get_function()]


def compile_nlp(functions, library: str, key: str, opts: dict, flags=NLP_FLAGS,
                solver_name: str | None = None):
    """Compile an nlpsol's ``functions`` (:func:`nlp_functions`) into the cached library
    ``library`` (here, waiting for gcc) and return the Ipopt nlpsol on it, or None."""
    path = compile_source(None, library, flags, key=key,
                          make_source=lambda: generate_c(functions, f"{library}_gen"))
    if path is None:
        return None
    mark_used(path)
    return ca.nlpsol(solver_name or library, "ipopt", str(path), opts)


def cached_nlp(name: str, key: str, opts: dict, solver_name: str | None = None):
    """The Ipopt nlpsol (named ``solver_name``, default ``name``) of a cached NLP library,
    or None (not cached, or compilation off)."""
    if not enabled() or not is_cached(name, key):
        return None
    STATS.hits += 1
    mark_used(_library_path(name, key))
    return ca.nlpsol(solver_name or name, "ipopt", str(_library_path(name, key)), opts)


class BuildRequest(enum.Enum):
    """What came of asking :func:`start_nlp_build` for a library."""

    #: A detached build of it was started by this call.
    STARTED = "started"
    #: Another process is building it (a fresh ``.building`` marker).
    UNDER_WAY = "under_way"
    #: It is in the cache already.
    CACHED = "cached"
    #: Another NLP build, or :data:`MAX_BACKGROUND_BUILDS` builds of any kind, run: ask
    #: again later.
    SLOT_BUSY = "slot_busy"
    #: Compilation is off (no compiler, or ``HEXOPT_COMPILE=off``).
    DISABLED = "disabled"
    #: The detached process could not start (warned once).
    FAILED = "failed"

    @property
    def coming(self) -> bool:
        """Whether the library is in the cache or will be, without another request."""
        return self in (BuildRequest.STARTED, BuildRequest.UNDER_WAY, BuildRequest.CACHED)


def start_nlp_build(oracle: ca.Function, opts: dict, name: str, key: str,
                    flags=NLP_FLAGS) -> BuildRequest:
    """Compile the NLP of ``oracle`` in a detached, low-priority process; return what came
    of the request (a :class:`BuildRequest`).

    Generating the C code takes seconds for a large NLP, so it is done by the detached
    process too (``python -m hexopt.compiled``): it rebuilds the nlpsol from the oracle's
    serialization (the same derivatives), writes the C, runs the compiler under ``nice``
    and installs the library atomically.  A ``.building`` marker keeps other processes
    from starting the same build (stale after :data:`BUILD_STALE_S`), and while one NLP
    build runs no other starts (:func:`_nlp_build_running`), nor any while
    :data:`MAX_BACKGROUND_BUILDS` builds of any kind run.
    """
    if not enabled():
        return BuildRequest.DISABLED
    lib = _library_path(name, key)
    marker = lib.with_suffix(".building")
    if lib.exists():
        return BuildRequest.CACHED
    if is_building(name, key):
        return BuildRequest.UNDER_WAY
    if _nlp_build_running(name) or builds_running() >= MAX_BACKGROUND_BUILDS:
        return BuildRequest.SLOT_BUSY
    if not _claim(marker):  # another process claimed it since the look above
        return BuildRequest.UNDER_WAY
    started = _detach({"kind": "nlp", "opts": opts, "libraries": [
        {"name": name, "lib": str(lib), "marker": str(marker), "claimed": True}]},
        [oracle], flags)
    return BuildRequest.STARTED if started else BuildRequest.FAILED


def start_function_builds(functions, flags=NLP_FLAGS, avoid_stack=False) -> bool:
    """Compile ``functions`` (``[(casadi.Function, key), ...]``), each into its own cached
    library, one after another in one detached, low-priority process; return whether it
    was started.  ``avoid_stack``: as :func:`generate_c`, for all of them.

    As :func:`start_nlp_build`, the C is generated there, from the functions'
    serializations.  Each library's ``.building`` marker is claimed only when its turn
    comes, so the job counts as one build against :data:`MAX_BACKGROUND_BUILDS` and a
    library another process builds meanwhile is skipped.  Nothing starts while that many
    builds run, or when every library is cached or being built already.
    """
    if not enabled():
        return False
    todo = [(fn, key) for fn, key in functions
            if not is_cached(fn.name(), key) and not is_building(fn.name(), key)]
    if not todo or builds_running() >= MAX_BACKGROUND_BUILDS:
        return False
    return _detach({"kind": "functions", "avoid_stack": bool(avoid_stack), "libraries": [
        {"name": fn.name(), "lib": str(_library_path(fn.name(), key)),
         "marker": str(_library_path(fn.name(), key).with_suffix(".building")),
         "claimed": False} for fn, key in todo]}, [fn for fn, _ in todo], flags)


def _detach(job: dict, functions, flags) -> bool:
    """Start ``python -m hexopt.compiled`` on a job directory holding ``job`` and the
    serialized ``functions`` (one per library, in order).  Claimed markers are released
    if the process cannot start."""
    import sys
    stem = job["libraries"][0]["name"]
    tmpdir = Path(tempfile.mkdtemp(prefix=f"{stem}_", dir=cache_dir()))
    for i, (fn, entry) in enumerate(zip(functions, job["libraries"])):
        (tmpdir / f"function{i}.casadi").write_text(fn.serialize())
        entry["command"] = _cc_command(compiler(), flags, tmpdir / f"{entry['name']}.c",
                                       tmpdir / f"{entry['name']}.so")
    _write_job(tmpdir, job)
    try:
        proc = subprocess.Popen([*_nice(), sys.executable, "-m", "hexopt.compiled",
                                 str(tmpdir)], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
    except OSError as exc:
        shutil.rmtree(tmpdir, ignore_errors=True)
        for entry in job["libraries"]:
            if entry["claimed"]:
                Path(entry["marker"]).unlink(missing_ok=True)
        _warn_once(("detached", stem), f"hexopt: background compile of {stem} not started ({exc})")
        return False
    for entry in job["libraries"]:
        if entry["claimed"]:
            _set_owner(Path(entry["marker"]), proc.pid)
    return True


def _write_job(folder: Path, job: dict) -> None:
    """A build folder's ``job.json``: what it builds, and the markers that say whether it
    is under way (read by the detached build and by :mod:`hexopt.cache`)."""
    import json
    (folder / "job.json").write_text(json.dumps(job))


def _nlp_build_running(name: str) -> bool:
    """Whether an NLP library of ``name`` is being built already (a fresh marker).

    One at a time per cache: gcc takes 2-4 GB on a design stack's C, and the Sect. 4.3
    study alone has a dozen stack structures (twelve builds at once filled 20 of 24 GB).
    The others are built by later runs, one after another.
    """
    return builds_running(name) > 0


def _run_compiler(command) -> int:
    """Run ``command`` (a gcc call) in a process group of its own and return its status;
    if this process is stopped meanwhile (a SIGTERM: ``SystemExit``), kill the whole group
    first.  Killing only gcc's driver, as ``subprocess.run`` does, left its ``cc1`` running
    for minutes with a GB or more, on a C file whose folder was already removed."""
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        return proc.wait()
    except BaseException:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise


def _build_detached(tmpdir: Path) -> int:
    """The detached process of :func:`start_nlp_build` and :func:`start_function_builds`
    (always cleans up after itself)."""
    import json

    from hexopt.cache import prune_leftovers  # hexopt.cache imports this module
    job = json.loads((tmpdir / "job.json").read_text())
    try:
        prune_leftovers()  # at the lowest priority, like the build
        for i, entry in enumerate(job["libraries"]):
            marker = Path(entry["marker"])
            if not entry["claimed"]:
                if Path(entry["lib"]).exists() or not _claim(marker):
                    continue  # built already, or being built by another process
                _set_owner(marker, os.getpid())
            try:
                fn = ca.Function.deserialize((tmpdir / f"function{i}.casadi").read_text())
                functions = nlp_functions(ca.nlpsol(entry["name"], "ipopt", fn, job["opts"])) \
                    if job["kind"] == "nlp" else [fn]
                c_file, out = Path(entry["command"][-4]), Path(entry["command"][-2])
                c_file.write_text(generate_c(functions, f"{entry['name']}_gen",
                                             job.get("avoid_stack", False)))
                if _run_compiler(entry["command"]) == 0:
                    os.replace(out, entry["lib"])
                c_file.unlink(missing_ok=True)
            finally:
                marker.unlink(missing_ok=True)
        return 0
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
        for entry in job["libraries"]:  # those never reached (an error on the way)
            if entry["claimed"]:
                Path(entry["marker"]).unlink(missing_ok=True)


if __name__ == "__main__":  # the detached builds of start_nlp_build, start_function_builds
    import sys
    # a kill still removes the job's folder and markers (the finally clauses)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))
    sys.exit(_build_detached(Path(sys.argv[1])))
