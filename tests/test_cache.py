"""``hexopt cache``: what the compile cache holds, and pruning it without touching a build
under way.  A cache is laid out by hand in a temporary directory (ages set with utime), so
each entry's expected state follows from its age and the rules of hexopt.cache's docstring,
not from the code under test."""

import json
import os
import time

import casadi as ca
import pytest

from hexopt import cache, compiled
from hexopt.cli import build_parser
from tests.faults import hexopt

DAY = 86400.0
STALE = compiled.BUILD_STALE_S


def _age(path, seconds):
    t = time.time() - seconds
    os.utime(path, (t, t))


def _folder(root, name, age, files=("f.c",), job=None):
    d = root / name
    d.mkdir()
    for f in files:
        (d / f).write_bytes(b"x" * 1000)
        _age(d / f, age)
    if job is not None:
        (d / "job.json").write_text(json.dumps(job))
        _age(d / "job.json", age)
    _age(d, age)
    return d


@pytest.fixture
def laid_out(tmp_path):
    """A cache with one entry of each kind and state; name -> expected state."""
    root = tmp_path / "cache"
    root.mkdir()
    expect = {}
    for name, age, state in [("new_aaaa.so", 60, "cached"), ("old_bbbb.so", 40 * DAY, "cached"),
                             ("new_eeee.cost", 60, "cached"), ("old_ffff.cost", 40 * DAY, "cached"),
                             ("f_cccc.building", 10, "building"),
                             ("g_dddd.building", 2 * STALE, "abandoned")]:
        (root / name).write_bytes(b"y" * 500 if name.endswith(".so") else
                                  b"12.5" if name.endswith(".cost") else b"")
        _age(root / name, age)
        expect[name] = state
    _folder(root, "f_k1m2n3p4", 10)                       # written to just now
    _folder(root, "g_q5r6s7t8", 2 * STALE)                # a killed build
    # a detached job whose gcc has written nothing for a while, with its marker fresh
    _folder(root, "h_u9v0w1x2", 2 * STALE, job={"libraries": [
        {"marker": str(root / "f_cccc.building")}]})
    # a detached job whose marker is gone (it died)
    _folder(root, "i_y3z4a5b6", 2 * STALE, job={"libraries": [
        {"marker": str(root / "i_gone.building")}]})
    expect.update({"f_k1m2n3p4": "building", "g_q5r6s7t8": "abandoned",
                   "h_u9v0w1x2": "building", "i_y3z4a5b6": "abandoned"})
    (root / "notes.txt").write_text("not hexopt's")       # left out and left alone
    return root, expect


def test_survey_gives_each_entry_the_state_its_age_and_markers_say(laid_out):
    root, expect = laid_out
    report = cache.survey(root)
    assert {e.path.name: e.state.value for e in report.entries} == expect
    assert [e.path.name for e in report.unused(30)] == ["old_bbbb.so", "old_ffff.cost"]
    assert {e.path.name for e in report.entries if e.kind is cache.EntryKind.TALLY} == \
        {"new_eeee.cost", "old_ffff.cost"}
    sizes = {e.path.name: e.size_bytes for e in report.entries}
    assert sizes["old_bbbb.so"] == 500 and sizes["g_q5r6s7t8"] == 1000
    assert sizes["h_u9v0w1x2"] > 1000  # its f.c and its job.json


def test_prune_removes_leftovers_and_unused_libraries_only(laid_out):
    root, expect = laid_out
    removed = cache.prune(cache.survey(root), unused_days=30)
    gone = {"old_bbbb.so", "old_ffff.cost"} | {n for n, s in expect.items() if s == "abandoned"}
    assert {e.path.name for e in removed} == gone
    assert {p.name for p in root.iterdir()} == set(expect) - gone | {"notes.txt"}


def test_clear_removes_every_library_but_no_build_under_way(laid_out):
    root, expect = laid_out
    cache.prune(cache.survey(root), unused_days=0)
    kept = {n for n, s in expect.items() if s == "building"}
    assert {p.name for p in root.iterdir()} == kept | {"notes.txt"}


def test_loading_a_cached_library_marks_it_used(tmp_path, monkeypatch):
    """The library's modification time moves to the load (what prune goes by)."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    if not compiled.enabled():
        pytest.skip("compilation is off here")
    x = ca.SX.sym("x")
    fn = ca.Function("mark_used_probe", [x], [x * x])
    key = compiled.function_key([fn])
    compiled.compile_function(fn, key=key)
    lib = tmp_path / f"mark_used_probe_{key}.so"
    _age(lib, 40 * DAY)
    assert [e.path for e in cache.survey(tmp_path).unused(30)] == [lib]
    loaded = compiled.load_cached("mark_used_probe", key)
    assert float(loaded(3.0)) == 9.0
    assert time.time() - lib.stat().st_mtime < 60 and not cache.survey(tmp_path).unused(30)


def test_the_command_prunes_and_reports(laid_out):
    root, expect = laid_out
    env = {"HEXOPT_CACHE": str(root)}
    info = hexopt("cache", env=env)
    assert info.returncode == 0, info.stderr
    assert "2 libraries" in info.stdout and "3 leftovers of stopped builds" in info.stdout
    pruned = hexopt("cache", "prune", "--days", "30", "--json", env=env)
    assert pruned.returncode == 0, pruned.stderr
    assert pruned.stdout.startswith("removed 5 entries")  # a tally goes with its library
    state = json.loads(pruned.stdout.split("\n", 1)[1])
    assert state["cached"]["entries"] == 2 and state["abandoned"]["entries"] == 0
    assert state["building"]["entries"] == 3


def test_days_outside_prune_is_refused_without_a_traceback(tmp_path):
    proc = hexopt("cache", "info", "--days", "3", env={"HEXOPT_CACHE": str(tmp_path)})
    assert proc.returncode == 2 and "--days is an option of 'hexopt cache prune'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_the_help_states_the_default_the_library_uses():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    days = next(a for a in sub.choices["cache"]._actions if a.dest == "days")
    assert f"(default {cache.DEFAULT_UNUSED_DAYS:g})" in days.help


def test_prune_can_spare_recent_leftovers(laid_out):
    root, expect = laid_out
    _age(root / "g_q5r6s7t8", 2 * DAY)  # the folder only, not its file: still recent
    _folder(root, "j_c7d8e9f0", 2 * DAY)
    removed = cache.prune(cache.survey(root), unused_days=None, leftovers_idle_s=DAY)
    assert [e.path.name for e in removed] == ["j_c7d8e9f0"]


def test_a_detached_build_first_removes_day_old_leftovers(tmp_path, monkeypatch):
    """What `hexopt cache prune` would remove, but only what is idle for a day: the job
    itself then builds its library."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    if not compiled.enabled():
        pytest.skip("compilation is off here")
    _folder(tmp_path, "old_g1h2i3j4", 2 * DAY)
    _folder(tmp_path, "recent_k5l6m7n8", 2 * STALE)
    (tmp_path / "stale_aaaa.building").write_bytes(b"")
    _age(tmp_path / "stale_aaaa.building", 2 * STALE)
    x = ca.SX.sym("x")
    fn = ca.Function("prune_probe", [x], [x + 1])
    key = compiled.function_key([fn])
    assert compiled.start_function_builds([(fn, key)])
    lib = tmp_path / f"prune_probe_{key}.so"
    deadline = time.time() + 120
    while time.time() < deadline and (not lib.exists() or compiled.builds_running(cache=tmp_path)
                                      or any(p.name.startswith("prune_probe_")
                                             for p in tmp_path.iterdir() if p.is_dir())):
        time.sleep(0.2)
    assert lib.exists()
    assert {p.name for p in tmp_path.iterdir()} == {lib.name, "recent_k5l6m7n8",
                                                    "stale_aaaa.building"}


def test_a_tally_adds_the_uncompiled_time_of_every_run(tmp_path, monkeypatch):
    """Each addition reads the tally the runs before left; a damaged tally starts again."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    assert compiled.add_uncompiled_time("gait_nlp", "k1", 4.0) == 4.0
    assert compiled.add_uncompiled_time("gait_nlp", "k1", 3.5) == 7.5
    assert compiled.add_uncompiled_time("gait_nlp", "k2", 1.0) == 1.0  # another library
    assert (tmp_path / "gait_nlp_k1.cost").read_text() == "7.5"
    (tmp_path / "gait_nlp_k1.cost").write_text("garbage")
    assert compiled.add_uncompiled_time("gait_nlp", "k1", 2.0) == 2.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gait_nlp_k1.cost", "gait_nlp_k2.cost"]


def _owned(path, pid, host=None, age=0.0):
    """A build marker naming process ``pid`` on ``host`` (default: this machine)."""
    import socket
    path.write_text(f"{pid} {host or socket.gethostname()}\n")
    _age(path, age)
    return path


def test_a_marker_past_its_age_stays_fresh_while_the_build_it_names_is_alive(tmp_path):
    """Age alone says abandoned after BUILD_STALE_S; a marker naming a live process of this
    machine stays a build under way (up to BUILD_ABANDONED_S), one naming a process that
    has ended, or another machine's, does not."""
    import subprocess
    import sys
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True, check=True)
    dead_pid = int(ended.stdout)
    live = _owned(tmp_path / "live_aaaa.building", os.getpid(), age=2 * STALE)
    dead = _owned(tmp_path / "dead_bbbb.building", dead_pid, age=2 * STALE)
    elsewhere = _owned(tmp_path / "away_cccc.building", os.getpid(), host="another-host",
                       age=2 * STALE)
    too_old = _owned(tmp_path / "old_dddd.building", os.getpid(),
                     age=compiled.BUILD_ABANDONED_S + 60)
    recent_dead = _owned(tmp_path / "new_eeee.building", dead_pid, age=10)
    _folder(tmp_path, "live_f1g2h3j4", 2 * STALE, job={"libraries": [{"marker": str(live)}]})
    _folder(tmp_path, "dead_k5m6n7p8", 2 * STALE, job={"libraries": [{"marker": str(dead)}]})
    assert {m.name for m in tmp_path.glob("*.building") if compiled._fresh(m)} == \
        {"live_aaaa.building", "new_eeee.building"}
    assert compiled.builds_running(cache=tmp_path) == 2
    states = {e.path.name: e.state.value for e in cache.survey(tmp_path).entries}
    assert states == {"live_aaaa.building": "building", "dead_bbbb.building": "abandoned",
                      "away_cccc.building": "abandoned", "old_dddd.building": "abandoned",
                      "new_eeee.building": "building", "live_f1g2h3j4": "building",
                      "dead_k5m6n7p8": "abandoned"}
    assert not compiled._claim(live)          # a running build is not taken over
    assert compiled._claim(dead)              # an abandoned one is, without its old owner
    assert dead.read_text() == "" and compiled._fresh(dead)  # just claimed: fresh by age


@pytest.mark.skipif(compiled.compiler() is None, reason="no C compiler")
def test_a_background_build_names_its_process_in_its_marker(tmp_path, monkeypatch):
    """A build whose compiler runs past BUILD_STALE_S is still under way while its process
    lives, and abandoned once it is killed."""
    import signal
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    slow_cc = tmp_path / "slow_cc"
    slow_cc.write_text("#!/bin/sh\nsleep 60\nexit 1\n")   # a compiler that takes its time
    slow_cc.chmod(0o755)
    monkeypatch.setenv("CC", str(slow_cc))
    x = ca.SX.sym("x")
    build = compiled.BackgroundBuild(ca.Function("slow_probe", [x], [x * 2]), (), "k1")
    try:
        marker = build.lib.with_suffix(".building")
        _age(marker, 2 * STALE)
        assert compiled._fresh(marker) and compiled.builds_running() == 1
        folder = next(p for p in tmp_path.iterdir() if p.is_dir())
        assert json.loads((folder / "job.json").read_text())["libraries"][0]["marker"] == \
            str(marker)
        for path in folder.rglob("*"):
            _age(path, 2 * STALE)
        _age(folder, 2 * STALE)
        assert cache.prune(cache.survey(tmp_path), unused_days=None) == ()  # left alone
    finally:
        os.killpg(build.proc.pid, signal.SIGKILL)
        build.wait()
    assert marker.exists() and not compiled._fresh(marker)   # killed: its script never ended
    assert compiled.builds_running() == 0


def test_gait_nlps_past_their_threshold_without_a_library_are_reported_waiting(tmp_path):
    """A tally of 10 s or more (the gait NLP's compile threshold) with no library beside it
    is an NLP waiting for its build; one below it, one with its library, and an unreadable
    one are not, nor another kind's tally (hess_rest has a threshold of its own).  The
    command says how many and how many seconds, and so does --json."""
    from hexopt.transcription.periodic import IPOPT_COMPILE_AFTER_S
    assert IPOPT_COMPILE_AFTER_S == 10.0  # the figures below are laid out around it
    for name, text in [("gait_nlp_k1.cost", "12.5"), ("gait_nlp_k2.cost", "30"),
                       ("gait_nlp_k2.so", "lib"), ("gait_nlp_k3.cost", "3"),
                       ("gait_nlp_k4.cost", "half-written"), ("gait_nlp_k5.cost", "10"),
                       ("hess_rest_k6.cost", "30")]:
        (tmp_path / name).write_text(text)
    _age(tmp_path / "gait_nlp_k5.cost", 3 * 3600)
    report = cache.survey(tmp_path)
    assert sorted(e.path.name for e in report.waiting(10.0)) == ["gait_nlp_k1.cost",
                                                                 "gait_nlp_k5.cost"]
    assert [e.path.name for e in report.waiting(10.0, "hess_rest")] == ["hess_rest_k6.cost"]
    assert report.to_dict(waiting_after_s=10.0)["waiting"] == {"entries": 2,
                                                               "uncompiled_s": 22.5}
    info = hexopt("cache", env={"HEXOPT_CACHE": str(tmp_path)})
    assert info.returncode == 0, info.stderr
    assert "2 gait NLPs over 10 s of uncompiled Ipopt and no library yet (22 s in all, " \
        "the latest tallied" in info.stdout
    as_json = json.loads(hexopt("cache", "--json", env={"HEXOPT_CACHE": str(tmp_path)}).stdout)
    assert as_json["waiting"] == {"entries": 2, "uncompiled_s": 22.5}
    empty = hexopt("cache", env={"HEXOPT_CACHE": str(tmp_path / "none")})
    assert empty.returncode == 0 and "no library yet" not in empty.stdout
