"""map_points: serial, process-pool and dask.distributed runs agree; failures and resume.

The reference is the serial sweep: the same real gait solves (protocol I, 10 Hz) run in
other processes must give the same spectral radii to 1e-12.
"""

import os
import time
from pathlib import Path

import numpy as np
import pytest

from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.params import Design, Params
from hexopt.app.parallel import LocalPool, map_all, map_points
from hexopt.model.laws import PROTOCOL_FREQUENCY

SPEEDS = [0.20, 0.25, 0.30, 0.35]


def gait_point(V):
    """One protocol-I gait solve as a JSON-able record (top level: picklable)."""
    try:
        g = solve_gait(Params(), Design(V, float(PROTOCOL_FREQUENCY[1](V))),
                       SolverOptions(verify=False))
        return {"status": "ok" if g.success else "failed", "message": g.message,
                "V_des": V, "spectral_radius": g.spectral_radius, "pid": os.getpid()}
    except Exception as exc:
        return {"status": "failed", "message": str(exc)}


def raising_point(V):
    """Breaks the contract for V = 0.25: the sweep must survive it."""
    if V == 0.25:
        raise RuntimeError("boom at 0.25")
    return {"status": "ok", "V_des": V}


def dying_point(V):
    if V == 0.25:
        os._exit(3)  # a worker that crashes (segfault-like)
    return {"status": "ok", "V_des": V}


class DictStore:
    """Minimal stand-in for hexopt.results.io.PointStore: done_keys / load / save."""

    def __init__(self, data=None):
        self.data, self.saved = dict(data or {}), []

    def done_keys(self):
        return set(self.data)

    def load(self, key):
        return self.data[key]

    def save(self, key, result):
        self.saved.append(key)
        self.data[key] = result


@pytest.fixture(scope="module")
def serial():
    out = map_points(gait_point, SPEEDS, workers=1, progress=False)
    assert all(r["status"] == "ok" for r in out), out
    return np.array([r["spectral_radius"] for r in out])


def test_serial_matches_direct_solves(serial):
    direct = [solve_gait(Params(), Design(V, 10.0), SolverOptions(verify=False)).spectral_radius
              for V in SPEEDS[:2]]
    np.testing.assert_allclose(serial[:2], direct, rtol=0, atol=1e-12)


def test_process_pool_matches_serial(serial):
    out = map_points(gait_point, SPEEDS, workers=2, progress=False)
    assert [r["V_des"] for r in out] == SPEEDS  # input order kept
    np.testing.assert_allclose([r["spectral_radius"] for r in out], serial, rtol=0, atol=1e-12)
    assert all(r["pid"] != os.getpid() for r in out)


def test_dask_local_cluster_matches_serial(serial):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        out = map_points(gait_point, SPEEDS, scheduler=cluster.scheduler_address,
                         progress=False)
    assert [r["V_des"] for r in out] == SPEEDS
    np.testing.assert_allclose([r["spectral_radius"] for r in out], serial, rtol=0, atol=1e-12)
    assert all(r["pid"] != os.getpid() for r in out)


def test_resume_skips_finished_keys(serial):
    keys = [f"V={V:.3f}" for V in SPEEDS]
    # an interrupted sweep: two points done, with marker values no solve would produce
    marker = {k: {"status": "ok", "V_des": V, "spectral_radius": -1.0}
              for k, V in list(zip(keys, SPEEDS))[::2]}
    store = DictStore(marker)
    out = map_points(gait_point, SPEEDS, keys=keys, store=store, progress=False)
    assert sorted(store.saved) == sorted(set(keys) - set(marker))
    rho = np.array([r["spectral_radius"] for r in out])
    np.testing.assert_array_equal(rho[::2], -1.0)
    np.testing.assert_allclose(rho[1::2], serial[1::2], rtol=0, atol=1e-12)
    # running again computes nothing
    again = map_points(gait_point, SPEEDS, keys=keys, store=store, progress=False)
    assert again == out and len(store.saved) == 2


def test_a_local_pool_serves_two_maps_with_the_same_workers(serial):
    """Two map_points calls on one LocalPool give the serial results on the same two worker
    processes; ``meanwhile`` runs once, in this process."""
    ran = []
    with LocalPool(2) as pool:
        first = map_points(gait_point, SPEEDS, pool=pool, progress=False,
                           meanwhile=lambda: ran.append(os.getpid()))
        second = map_points(gait_point, SPEEDS[::-1], pool=pool, progress=False)
    assert ran == [os.getpid()]
    for out, speeds in ((first, SPEEDS), (second, SPEEDS[::-1])):
        assert [r["V_des"] for r in out] == speeds
    np.testing.assert_allclose([r["spectral_radius"] for r in first], serial, rtol=0, atol=1e-12)
    np.testing.assert_allclose([r["spectral_radius"] for r in second[::-1]], serial, rtol=0,
                               atol=1e-12)
    pids = {r["pid"] for r in first + second}
    assert len(pids) <= 2 and os.getpid() not in pids


def test_a_local_pool_whose_worker_died_gives_the_next_map_fresh_workers():
    with LocalPool(2) as pool:
        first = map_points(dying_point, SPEEDS, pool=pool, progress=False)
        second = map_points(raising_point, [0.2, 0.3], pool=pool, progress=False)
    assert first[1]["status"] == "failed" and "died" in first[1]["message"]
    assert [r["status"] for r in second] == ["ok", "ok"]


def test_meanwhile_runs_once_without_workers_too():
    ran = []
    out = map_points(raising_point, [0.2, 0.3], workers=1, progress=False,
                     meanwhile=lambda: ran.append(len(ran)))
    assert ran == [0] and [r["status"] for r in out] == ["ok", "ok"]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_an_interrupt_inside_a_local_pool_kills_its_workers():
    def alive(pid):  # a killed worker may linger as a zombie until it is reaped
        try:
            return Path(f"/proc/{pid}/stat").read_text().split()[2] not in ("Z", "X")
        except (FileNotFoundError, ProcessLookupError):
            return False

    with pytest.raises(KeyboardInterrupt):
        with LocalPool(2) as pool:
            pids = {r["pid"] for r in map_points(gait_point, SPEEDS[:2], pool=pool,
                                                   progress=False)}
            raise KeyboardInterrupt
    deadline = time.monotonic() + 10
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert pids and not any(alive(p) for p in pids)


@pytest.mark.parametrize("workers", [1, 2])
def test_raising_point_is_reported_and_rest_completes(workers):
    store = DictStore()
    out = map_points(raising_point, SPEEDS, workers=workers, store=store, progress=False,
                     keys=[str(v) for v in SPEEDS])
    assert out[1]["status"] == "failed" and "boom at 0.25" in out[1]["message"]
    assert [r["status"] for i, r in enumerate(out) if i != 1] == ["ok"] * 3
    assert set(store.saved) == {str(v) for v in SPEEDS}  # failures are results too


def test_dead_worker_is_reported_not_stored():
    store = DictStore()
    out = map_points(dying_point, SPEEDS, workers=2, store=store, progress=False,
                     keys=[str(v) for v in SPEEDS])
    assert out[1]["status"] == "failed" and "died" in out[1]["message"]
    assert "0.25" not in store.saved  # a resumed sweep will try it again


def test_bad_arguments():
    with pytest.raises(ValueError, match="keys"):
        map_points(raising_point, [1, 2], keys=["a"], progress=False)
    with pytest.raises(ValueError, match="unique"):
        map_points(raising_point, [1, 2], keys=["a", "a"], progress=False)
    with pytest.raises(ValueError, match="workers"):
        map_points(raising_point, [1, 2], workers=0, progress=False)


def test_resume_with_point_store_on_disk(tmp_path):
    io = pytest.importorskip("hexopt.results.io")
    store = io.PointStore(tmp_path)
    keys = [io.point_key(V=V) for V in SPEEDS]
    store.save(keys[0], {"status": "ok", "V_des": -1.0})  # finished before the interruption
    out = map_points(raising_point, SPEEDS, keys=keys, store=store, progress=False)
    assert out[0] == {"status": "ok", "V_des": -1.0}
    assert out[1]["status"] == "failed" and [r["V_des"] for r in out[2:]] == SPEEDS[2:]
    assert store.done_keys() == set(keys)
    assert map_points(raising_point, SPEEDS, keys=keys, store=store, progress=False) == out


def test_map_all_names_every_failed_point_after_running_the_rest():
    with pytest.raises(RuntimeError,
                       match=r"speeds: 1 of 3 failed: V 0.25: RuntimeError: boom at 0.25") as err:
        map_all(raising_point, [0.2, 0.25, 0.3], keys=["V 0.2", "V 0.25", "V 0.3"],
                what="speeds", workers=1, progress=False)
    assert "V 0.2:" not in str(err.value) and "V 0.3:" not in str(err.value)
    assert map_all(abs_point, [-1, 2], keys=["a", "b"], what="abs", progress=False) == \
        [{"status": "ok", "value": 1}, {"status": "ok", "value": 2}]


def abs_point(x):
    return {"status": "ok", "value": abs(x)}
