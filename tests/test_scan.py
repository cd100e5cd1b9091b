"""hexopt scan: samplers, Sobol' indices on functions with known indices, the Parquet
contract, rows against independent solves, resume, Ctrl-C, and local / pool / dask runs
giving the same rows (also when a dask worker is killed mid-run)."""

import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from hexopt.analysis import sampling
from hexopt.analysis.gait import solve_gait
from hexopt.analysis.global_indices import sobol_indices
from hexopt.app.scan import run_scan
from hexopt.app.scan_problem import load_scan
from hexopt.cli import main
from hexopt.params import Design, Params

CONTRACT = ["success", "reason", "spectral_radius", "margin", "mean_speed", "stable"]
NAMES = ["m_kg", "k_N_per_m", "b3_e2"]
#: Columns that depend on the run (wall time), not on the sample.
VOLATILE = {"time_s"}

SMALL = """\
name: small
nominal: {V_des_mps: 0.25, f_hz: 10.0}
parameters:
  m_kg: {plus_minus_percent: 20}
  k_N_per_m: {lower: 0.8, upper: 1.2}
  b3_e2: {plus_minus_percent: 20}
sampler: {method: sobol, n: 16, seed: 3}
run: {batch_size: 4}
figures: {enabled: false}
"""


@pytest.fixture
def small(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text(SMALL)
    return path


def _rows(path):
    t = pq.read_table(path)
    return {c: t.column(c).to_pylist() for c in t.column_names if c not in VOLATILE}


def _assert_same_rows(a, b, rtol=1e-9):
    assert a.keys() == b.keys()
    for col in a:
        x, y = a[col], b[col]
        if col == "message":  # free text; the reason column carries the outcome
            continue
        if isinstance(x[0], float):
            np.testing.assert_allclose(np.array(x, float), np.array(y, float), rtol=rtol,
                                       atol=1e-12, equal_nan=True, err_msg=col)
        else:
            assert x == y, col


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory):
    """The small scan run serially in this process: the reference every other run must match."""
    d = tmp_path_factory.mktemp("local")
    (d / "small.yaml").write_text(SMALL)
    summary = run_scan(load_scan(d / "small.yaml"), d / "out", progress=False)
    return summary, _rows(d / "out" / "scan.parquet")


# --- samplers ------------------------------------------------------------------------------
def test_grid_covers_the_box_row_major():
    g = sampling.grid((3, 2))
    np.testing.assert_array_equal(g, [[0, 0], [0, 1], [0.5, 0], [0.5, 1], [1, 0], [1, 1]])


def test_sobol_needs_power_of_two_and_is_seeded():
    with pytest.raises(ValueError, match="power of two"):
        sampling.sobol(12, 2, 0)
    np.testing.assert_array_equal(sampling.sobol(8, 3, 5), sampling.sobol(8, 3, 5))
    assert not np.array_equal(sampling.sobol(8, 3, 5), sampling.sobol(8, 3, 6))


def test_saltelli_layout_is_salib_s():
    # SALib's calc_second_order=False layout: A, AB^(1..d), B; AB^(i) = A but column i of B
    d, n = 3, 8
    x = sampling.saltelli(n, d, 1).reshape(n, d + 2, d)
    a, b = x[:, 0], x[:, d + 1]
    for i in range(d):
        expect = a.copy()
        expect[:, i] = b[:, i]
        np.testing.assert_array_equal(x[:, i + 1], expect)
    assert np.all((x >= 0) & (x < 1))


# --- Sobol' indices through hexopt's index code ---------------------------------------------
def _ishigami(x, a=7.0, b=0.1):
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def test_sobol_indices_of_ishigami_match_the_analytic_values():
    a, b = 7.0, 0.1
    # analytic (Ishigami & Homma 1990): V = a^2/8 + b pi^4/5 + b^2 pi^8/18 + 1/2
    v = a ** 2 / 8 + b * math.pi ** 4 / 5 + b ** 2 * math.pi ** 8 / 18 + 0.5
    v1 = 0.5 * (1 + b * math.pi ** 4 / 5) ** 2
    v2 = a ** 2 / 8
    v13 = b ** 2 * math.pi ** 8 * (1 / 18 - 1 / 50)
    s1 = np.array([v1, v2, 0.0]) / v
    st = np.array([v1 + v13, v2, v13]) / v
    x = sampling.scale(sampling.saltelli(4096, 3, 11), [-math.pi] * 3, [math.pi] * 3)
    table = sobol_indices(_ishigami(x), ["x1", "x2", "x3"], "y", num_resamples=100)
    np.testing.assert_allclose(table.S1, s1, atol=0.02)
    np.testing.assert_allclose(table.ST, st, atol=0.02)
    assert table.blocks_used == 4096 and table.blocks_dropped == 0
    assert all(0 < c < 0.05 for c in table.S1_conf)


def test_sobol_indices_of_a_linear_function_and_failed_blocks():
    # y = sum c_i x_i, x_i uniform: S1_i = ST_i = c_i^2 / sum c^2 (no interactions)
    c = np.array([3.0, 1.0, 0.5, 0.0])
    expect = c ** 2 / np.sum(c ** 2)
    x = sampling.saltelli(2048, 4, 2)
    y = x @ c
    y[[1, 2, 60, 7000]] = np.nan  # failed samples in blocks (of 6 rows) 0, 0, 10 and 1166
    table = sobol_indices(y, ["a", "b", "c", "d"])
    assert (table.blocks_used, table.blocks_dropped) == (2045, 3)
    np.testing.assert_allclose(table.S1, expect, atol=0.01)
    np.testing.assert_allclose(table.ST, expect, atol=0.01)


# --- the Parquet contract and the rows ------------------------------------------------------
def test_parquet_has_the_contract_columns_one_row_per_sample(local_rows, small):
    summary, rows = local_rows
    scan = load_scan(small)
    n = scan.n_samples()
    assert rows["sample"] == list(range(n))
    for col in NAMES + CONTRACT:
        assert col in rows and len(rows[col]) == n, col
    np.testing.assert_allclose(np.array([rows[k] for k in NAMES]).T, scan.samples(), rtol=0,
                               atol=0)
    lo, hi = scan.bounds()
    np.testing.assert_allclose(lo, [0.002, 0.8, -0.012])
    np.testing.assert_allclose(hi, [0.003, 1.2, -0.008])
    margin, rho = np.array(rows["margin"]), np.array(rows["spectral_radius"])
    np.testing.assert_allclose(margin, 1 - rho)
    assert rows["stable"] == [bool(s and r < 1) for s, r in zip(rows["success"], rho)]
    assert set(rows["reason"]) <= {"found", "no_convergence", "verification_failed",
                                   "implausible", "invalid_parameters", "error"}
    assert summary.n_samples == n and summary.stable_fraction == sum(rows["stable"]) / n


def test_a_row_equals_an_independent_solve_gait(local_rows):
    _, rows = local_rows
    for k in (0, 7, 13):
        assert rows["success"][k]
        feet = ((-0.011, 0.020), (0.013, 0.007), (-0.013, rows["b3_e2"][k]))
        params = Params(m=rows["m_kg"][k], k=rows["k_N_per_m"][k], feet=feet)
        g = solve_gait(params, Design(V_des=0.25, f_hz=10.0))  # from the design path
        assert g.success
        assert rows["spectral_radius"][k] == pytest.approx(g.spectral_radius, rel=1e-8)
        assert rows["mean_speed"][k] == pytest.approx(g.mean_speed, rel=1e-9)
        assert rows["v"][k] == pytest.approx(g.fixed_point[0], rel=1e-9)
        lam = sorted((z for i, z in enumerate(g.spectrum.eigenvalues) if i != g.spectrum.trivial),
                     key=abs, reverse=True)
        got = [complex(rows[f"lambda{j}_re"][k], rows[f"lambda{j}_im"][k]) for j in (1, 2, 3)]
        np.testing.assert_allclose(np.abs(got), np.abs(lam), rtol=1e-8)
        assert abs(got[0]) == pytest.approx(rows["spectral_radius"][k], rel=1e-12)


# --- the homotopy -------------------------------------------------------------------------
def test_homotopy_walks_where_a_direct_start_fails(monkeypatch):
    """With a solver that only converges from guesses within 0.1 N/m of k, a sample 0.35 N/m
    from the nominal is reached by the walk p(s), and it is the gait solve_gait finds there."""
    import hexopt.analysis.scan as scan_mod
    from hexopt.analysis.gait import Gait
    real = scan_mod._solve
    tried = []

    def short_sighted(setup, values, guess):
        tried.append(float(values[0]))
        if abs(values[0] - guess.params.k) > 0.1:
            return Gait(guess.params, guess.design, True, False, "too far (test)")
        return real(setup, values, guess)

    monkeypatch.setattr(scan_mod, "_solve", short_sighted)
    setup = scan_mod.ScanSetup(Params(), Design(0.25, 10.0), ("k_N_per_m",), (0.5,), (1.5,))
    nom = scan_mod.nominal_gait(setup.params, setup.design, setup.options)
    row, g = scan_mod.solve_sample(setup, 0, (1.35,), nom, (1.0,))
    assert row.success and row.homotopy_steps >= 4  # 0.35 / 0.1 -> at least 4 steps
    assert tried[0] == 1.35 and max(np.diff(tried[1:])) <= 0.35 / 8 + 1e-12  # s steps <= 1/8
    ref = solve_gait(Params(k=1.35), Design(0.25, 10.0))
    assert row.spectral_radius == pytest.approx(ref.spectral_radius, rel=1e-8)
    assert row.mean_speed == pytest.approx(ref.mean_speed, rel=1e-9)


def test_homotopy_gives_up_with_the_reason(monkeypatch):
    import hexopt.analysis.scan as scan_mod
    from hexopt.analysis.gait import Gait
    monkeypatch.setattr(scan_mod, "_solve", lambda setup, values, guess: Gait(
        guess.params, guess.design, True, False, "never (test)"))
    setup = scan_mod.ScanSetup(Params(), Design(0.25, 10.0), ("k_N_per_m",), (0.5,), (1.5,))
    nom = scan_mod.nominal_gait(setup.params, setup.design, setup.options)
    row, g = scan_mod.solve_sample(setup, 0, (1.35,), nom, (1.0,))
    # direct, then 1/8 halved to 1/64: 1 + 4 tries; nothing found
    assert g is None and row.reason.value == "no_convergence" and row.homotopy_steps == 4
    assert math.isnan(row.spectral_radius) and not row.stable


def test_invalid_parameter_values_are_a_reason_not_a_crash():
    import hexopt.analysis.scan as scan_mod
    setup = scan_mod.ScanSetup(Params(), Design(0.25, 10.0), ("A1_x",), (-0.01,), (0.01,))
    rows = scan_mod.solve_batch(scan_mod.BatchTask(setup, 0, ((0.0,), (0.0051,))))
    assert [r.reason.value for r in rows] == ["invalid_parameters", "found"]
    assert "A_x" in rows[0].message or "amplitudes" in rows[0].message


# --- resume and Ctrl-C ---------------------------------------------------------------------
def _interrupt_after(monkeypatch, batches):
    import hexopt.app.scan as app_scan
    real, calls = app_scan.solve_batch, {"n": 0}

    def flaky(task):
        if calls["n"] >= batches:
            raise KeyboardInterrupt
        calls["n"] += 1
        return real(task)

    monkeypatch.setattr(app_scan, "solve_batch", flaky)


def test_ctrl_c_exits_130_keeps_finished_batches_and_resume_equals_clean(
        small, tmp_path, monkeypatch, local_rows, capsys):
    out = tmp_path / "out"
    with monkeypatch.context() as m:
        _interrupt_after(m, 2)
        assert main(["scan", str(small), "--out", str(out), "-q"]) == 130
    assert "--resume" in capsys.readouterr().err
    assert len(list((out / "parts").glob("part-*.parquet"))) == 2
    assert not (out / "scan.parquet").exists()
    assert main(["scan", str(small), "--out", str(out), "--resume", "-q", "--json"]) == 0
    import json
    doc = json.loads(capsys.readouterr().out)
    assert doc["solved_here"] == 8  # 2 of 4 batches were on disk: solved once only
    _assert_same_rows(_rows(out / "scan.parquet"), local_rows[1])


def test_resume_with_a_changed_scan_file_is_refused(small, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["scan", str(small), "--out", str(out), "-q"]) == 0
    code = main(["scan", str(small), "--out", str(out), "--resume", "-q",
                 "--set", "parameters.m_kg={plus_minus_percent: 10}"])
    err = capsys.readouterr().err
    assert code == 2 and "another scan" in err and "m_kg" in err and "Traceback" not in err


@pytest.mark.parametrize("override, words", [
    ("parameters.m_g={plus_minus_percent: 5}", ["parameters.m_g", "m_kg"]),
    ("sampler.n=12", ["sampler.n", "power of two"]),
    ("sampler.method=grid", []),  # valid: a grid
    ("parameters.k_N_per_m={lower: 1.0, upper: 0.5}", ["upper", "lower"]),
    ("parameters.m_kg={plus_minus_percent: 120}", ["m_kg", "> 0"]),
    ("indices.sobol=true", []),  # valid with sobol
])
def test_scan_file_errors_name_the_key(small, override, words, capsys):
    code = main(["validate", str(small), "--set", override, "-q"])
    err = capsys.readouterr().err
    assert code == (2 if words else 0), err
    for w in words:
        assert w in err
    assert "Traceback" not in err and len(err.strip().splitlines()) <= 3


def test_indices_need_the_sobol_sampler(small, capsys):
    code = main(["validate", str(small), "--set", "sampler.method=lhs", "--set",
                 "indices.sobol=true"])
    assert code == 2 and "indices.sobol" in capsys.readouterr().err


def test_shipped_scan_files_are_valid():
    from pathlib import Path
    root = Path(__file__).parents[1] / "problems"
    var = load_scan(root / "scan_variability.yaml")
    assert var.names == ("m_kg", "I_kg_m2", "k_N_per_m", "b1_e1", "b1_e2", "b2_e1", "b2_e2",
                         "b3_e1", "b3_e2")
    lo, hi = var.bounds()
    nom = np.array([0.0025, 2.04e-7, 1.0, -0.011, 0.020, 0.013, 0.007, -0.013, -0.010])
    np.testing.assert_allclose(lo, np.minimum(0.8 * nom, 1.2 * nom))
    np.testing.assert_allclose(hi, np.maximum(0.8 * nom, 1.2 * nom))
    assert var.n_samples() >= 4096 and var.indices.sobol
    grid = load_scan(root / "scan_map.yaml")
    assert grid.map_axes() == ("k_N_per_m", "b3_e2")


# --- parallel runs give the same rows --------------------------------------------------------
def test_pool_of_two_workers_gives_the_local_rows(small, tmp_path, local_rows):
    run_scan(load_scan(small), tmp_path / "pool", workers=2, progress=False)
    _assert_same_rows(_rows(tmp_path / "pool" / "scan.parquet"), local_rows[1])


def _kill_when_first_part(parts: Path, victims, seen):
    """In a thread: SIGKILL one process of ``victims()`` once the first batch is on disk."""
    def run():
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:
            done = list(parts.glob("part-*.parquet")) if parts.is_dir() else []
            pids = victims()
            if done and pids:
                seen["parts_at_kill"], seen["pid"] = len(done), pids[0]
                os.kill(pids[0], signal.SIGKILL)
                return
            time.sleep(0.005)
    thread = threading.Thread(target=run)
    thread.start()
    return thread


def test_a_killed_pool_worker_is_replaced_and_nothing_is_lost(tmp_path, caplog):
    import multiprocessing
    path = tmp_path / "kill.yaml"
    path.write_text(SMALL.replace("n: 16", "n: 256").replace("batch_size: 4", "batch_size: 8"))
    scan = load_scan(path)
    run_scan(scan, tmp_path / "serial", progress=False)
    before = {p.pid for p in multiprocessing.active_children()}
    seen = {}
    victims = lambda: [p.pid for p in multiprocessing.active_children()  # noqa: E731
                       if p.pid not in before]
    thread = _kill_when_first_part(tmp_path / "pool" / "parts", victims, seen)
    run_scan(scan, tmp_path / "pool", workers=2, progress=False)
    thread.join()
    assert 0 < seen["parts_at_kill"] < 32, "the worker was not killed mid-run"
    assert "submitted again" in caplog.text  # the pool was rebuilt
    rows = _rows(tmp_path / "pool" / "scan.parquet")
    assert rows["sample"] == list(range(256))
    _assert_same_rows(rows, _rows(tmp_path / "serial" / "scan.parquet"))


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c, distributed.Client(c) as client:
        yield c, client


def test_two_worker_dask_cluster_gives_the_local_rows(small, tmp_path, local_rows, cluster):
    _, client = cluster
    run_scan(load_scan(small), tmp_path / "dask", scheduler=client, progress=False)
    _assert_same_rows(_rows(tmp_path / "dask" / "scan.parquet"), local_rows[1])


def test_a_killed_dask_worker_loses_and_duplicates_nothing(tmp_path, cluster):
    _, client = cluster
    path = tmp_path / "kill.yaml"
    path.write_text(SMALL.replace("n: 16", "n: 512").replace("batch_size: 4", "batch_size: 8"))
    scan = load_scan(path)
    serial = tmp_path / "serial"
    run_scan(scan, serial, progress=False)
    pids = list(client.run(os.getpid).values())
    seen = {}
    thread = _kill_when_first_part(tmp_path / "dask" / "parts", lambda: pids, seen)
    run_scan(scan, tmp_path / "dask", scheduler=client, progress=False)
    thread.join()
    assert 0 < seen["parts_at_kill"] < 64, "the worker was not killed mid-run"
    assert pids[0] not in client.run(os.getpid).values()  # that process is gone
    rows = _rows(tmp_path / "dask" / "scan.parquet")
    assert rows["sample"] == list(range(512))  # nothing lost, nothing twice
    _assert_same_rows(rows, _rows(serial / "scan.parquet"))


def test_sobol_scan_writes_indices_and_figures(small, tmp_path, capsys):
    out = tmp_path / "sobol"
    code = main(["scan", str(small), "--out", str(out), "--json", "-q", "--set", "sampler.n=8",
                 "--set", "indices.sobol=true", "--set", "figures={map: [k_N_per_m, m_kg]}"])
    assert code == 0
    import json
    doc = json.loads(capsys.readouterr().out)
    rows = _rows(out / "scan.parquet")
    assert len(rows["sample"]) == 8 * (3 + 2)  # Saltelli: N (d + 2)
    for name in ("margin", "mean_speed"):
        table = doc["indices"][name]
        assert table["blocks_used"] + table["blocks_dropped"] == 8
        assert set(table["indices"]) == set(NAMES)
        expect = sobol_indices(np.array(rows[name], float), NAMES, num_resamples=200, seed=3)
        assert [table["indices"][n]["ST"] for n in NAMES] == pytest.approx(list(expect.ST))
    for f in ("summary.json", "margin_histogram.png", "map_k_N_per_m_m_kg.png",
              "sobol_indices.png"):
        assert (out / f).is_file(), f
    assert doc["stable_fraction"] == sum(rows["stable"]) / 40


def test_cli_scheduler_address_gives_the_local_rows(small, tmp_path, local_rows, cluster):
    c, _ = cluster
    out = tmp_path / "cli"
    assert main(["scan", str(small), "--out", str(out), "--scheduler", c.scheduler_address,
                 "-q"]) == 0
    _assert_same_rows(_rows(out / "scan.parquet"), local_rows[1])


def test_cli_unreachable_scheduler_is_bad_input(small, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("HEXOPT_SCHEDULER_TIMEOUT", "0.5")
    code = main(["scan", str(small), "--out", str(tmp_path / "x"), "--scheduler",
                 "tcp://127.0.0.1:9", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "tcp://127.0.0.1:9" in err and "Traceback" not in err
