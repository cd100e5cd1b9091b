"""Faults injected into real runs (tests/faults.py): corrupt files, Ctrl-C mid-sweep, a
killed dask worker.  Each run is the real command in a fresh process; every one ends in a
clear message and, where the run can finish, in the clean run's answer (issue 14)."""

import json
import sys
from pathlib import Path

import pytest

from faults import corrupt, hexopt, kill_one_worker, sigint_when, start_hexopt, wait_for

sys.path.insert(0, str(Path(__file__).parent / "golden"))
import golden  # noqa: E402  (the comparison rules of the golden files: timings aside)

FAST = ["--set", "analysis.circling=false", "--set", "output.figures=false"]
THREE = ["--set", "protocol.speeds=[0.2,0.25,0.3]", *FAST]


def solution(out):
    return json.loads((Path(out) / "solution.json").read_text())


def same(clean, out, fd_rtol=None):
    """The golden rules (timings aside).  ``fd_rtol``: the finite-difference diagnostic
    (|exact - FD Jacobian|, mostly the adaptive integrator's noise) compared to this
    relative tolerance instead of the golden one (1e-3)."""
    res = golden.compare(solution(clean), solution(out))
    failures = res["failures"]
    if fd_rtol is not None:
        fd = [f for f in failures if f[3] == "finite-difference diagnostic"]
        for path, g, n, _ in fd:
            assert abs(g - n) <= fd_rtol * max(abs(g), abs(n)), (path, g, n)
        failures = [f for f in failures if f not in fd]
    assert res["n_numbers"] > 50 and not failures, failures[:5]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "out"
    proc = hexopt("solve", "problems/protocol1.yaml", *THREE, "--out", out, "-q")
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.parametrize("name, how, flags, said", [
    ("points/V=0.25_f=10.json", "truncate", ["--resume"], "V=0.25_f=10.json: unreadable"),
    ("points/V=0.25_f=10.json", "garbage", ["--resume"], "V=0.25_f=10.json: unreadable"),
    # Points are not fsynced (PointStore.save): what a power cut can leave of one.
    ("points/V=0.25_f=10.json", "empty", ["--resume"], "V=0.25_f=10.json: unreadable"),
    ("points/run.json", "garbage", ["--resume"], "run.json: unreadable"),
    (".hexopt-manifest.json", "garbage", [], "moved to"),
    (".hexopt-manifest.json", "truncate", ["--overwrite"], ""),
])
def test_a_corrupt_file_is_named_and_the_run_gives_the_clean_answer(tmp_path, clean, name, how,
                                                                    flags, said):
    out = tmp_path / "out"
    assert hexopt("solve", "problems/protocol1.yaml", *THREE, "--out", out, "-q").returncode == 0
    corrupt(out / name, how)
    proc = hexopt("solve", "problems/protocol1.yaml", *THREE, "--out", out, *flags)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and said in proc.stderr
    same(clean, out)


def test_a_corrupt_lock_is_taken_over(tmp_path, clean):
    out = tmp_path / "out"
    out.mkdir()
    (out / ".hexopt.lock").write_bytes(b"\x00\xff")
    proc = hexopt("solve", "problems/protocol1.yaml", *THREE, "--out", out, "-q")
    assert proc.returncode == 0, proc.stderr
    same(clean, out)


# --- Ctrl-C mid-sweep, then --resume: the clean run's solution ------------------------------
# Through Ipopt every point takes about 0.1 s, so a sweep of 21 speeds runs for seconds.
SLOW = ["--set", "protocol.speeds={start: 0.2, stop: 0.3, num: 21}", "--set",
        "solver.method=ipopt", *FAST]


@pytest.fixture(scope="module")
def clean_slow(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean_slow") / "out"
    proc = hexopt("solve", "problems/protocol1.yaml", *SLOW, "--out", out, "-q")
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.parametrize("after", [2, 12])
def test_a_sweep_interrupted_at_a_point_and_resumed_gives_the_clean_solution(tmp_path, clean_slow,
                                                                            after):
    """SIGINT once ``after`` points are saved: exit 130 with the resume hint, the saved
    points kept; ``--resume`` then writes the solution.json a clean run writes: every
    number to the golden rules (gaits and eigenvalues to 1e-9).  The resumed points start
    from a saved record's state, not from the neighbour's Ipopt solution and multipliers,
    so they converge to the same gait within the solver tolerance but not to the same
    bits; the finite-difference diagnostic, integrator noise, then moves by up to about 1 %
    (seen: 1.29e-6 against 1.27e-6), hence 5 % for it alone."""
    out = tmp_path / "out"
    points = out / "points"
    proc = start_hexopt("solve", "problems/protocol1.yaml", *SLOW, "--out", out, "-q")
    sigint_when(proc, lambda: points.is_dir() and
                len([p for p in points.glob("V=*.json")]) >= after)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "--resume" in err and "Traceback" not in err
    saved = len(list(points.glob("V=*.json")))
    assert after <= saved < 21 and not (out / "solution.json").exists()
    resumed = hexopt("solve", "problems/protocol1.yaml", *SLOW, "--out", out, "--resume", "-q")
    assert resumed.returncode == 0, resumed.stderr
    same(clean_slow, out, fd_rtol=0.05)


# --- a dask worker killed mid-run ------------------------------------------------------------
def test_a_killed_dask_worker_costs_no_point(tmp_path, clean_slow):
    """Two local workers; one is killed with SIGKILL once the first points are saved.  The
    scheduler gives its work to the other (or to the restarted one): the run completes
    with exit 0 and the clean run's gaits."""
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        proc = start_hexopt("solve", "problems/protocol1.yaml", *SLOW, "--out", out, "-q",
                            "--scheduler", cluster.scheduler_address)
        points = out / "points"
        wait_for(lambda: points.is_dir() and any(points.glob("V0=*.json")) or
                 proc.poll() is not None, timeout=240, what="the first finished chunk")
        assert proc.poll() is None, "finished before a worker could be killed"
        kill_one_worker(client)
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    gaits = {round(g["V_des"], 9): g for g in solution(out)["gaits"]}
    ref = {round(g["V_des"], 9): g for g in solution(clean_slow)["gaits"]}
    assert sorted(gaits) == sorted(ref)
    for V, g in ref.items():
        assert gaits[V]["status"] == "found"
        assert abs(gaits[V]["spectral_radius"] - g["spectral_radius"]) < 1e-9
