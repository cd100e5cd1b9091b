"""Scale of ``hexopt scan`` (issue 15, item 4), measured.

    python benchmarks/scan.py            # everything (~3 min on 2 idle cores)
    python benchmarks/scan.py --quick    # smaller workloads

Measures, on the variability box of ``problems/scan_variability.yaml`` (9 parameters,
+-20 % of Table 1):

- ``throughput``: verified gaits per second on one core (batches solved in this process,
  after the nominal gait; no I/O);
- ``dask_speedup``: the same scan on a dask scheduler and 1, then 2, workers, each a separate
  process (``dask scheduler`` / ``dask worker`` on 127.0.0.1), warmed by a small scan first;
- ``per_10k``: wall time, peak memory (client and each worker, max RSS) and Parquet size of
  10^4 samples on the 2-worker cluster;
- ``cli_4096``: ``python -m hexopt.cli scan problems/scan_variability.yaml`` with 4096 Sobol'
  samples (no Saltelli rows) and ``--workers 2``, as a fresh process, warm compile cache
  (target: <= 60 s).

Writes ``benchmarks/scan.json`` and the measured part of ``benchmarks/scan.md``.  Absolute
times move with the load of the machine (the cores may be shared); ratios measured in one
run are the robust numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

VARIABILITY = ROOT / "problems" / "scan_variability.yaml"
DASK = Path(sys.executable).with_name("dask")


def _scan(n, *, batch=128, extra=()):
    from hexopt.app.scan_problem import load_scan
    return load_scan(VARIABILITY, [f"sampler.n={n}", "indices.sobol=false",
                                   "figures.enabled=false", f"run.batch_size={batch}", *extra])


def throughput(n: int) -> dict:
    from hexopt.analysis.scan import BatchTask, nominal_gait, solve_batch
    scan = _scan(n)
    setup = scan.setup()
    nominal_gait(setup.params, setup.design, setup.options)
    x = scan.samples()
    solve_batch(BatchTask(setup, 0, tuple(map(tuple, x[:16].tolist()))))  # warm
    t0, ok = time.perf_counter(), 0
    for a in range(0, n, 128):
        rows = solve_batch(BatchTask(setup, a, tuple(map(tuple, x[a:a + 128].tolist()))))
        ok += sum(r.success for r in rows)
    dt = time.perf_counter() - t0
    return {"samples": n, "verified_gaits": ok, "time_s": dt,
            "gaits_per_s_per_core": ok / dt, "ms_per_sample": 1e3 * dt / n}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """``dask scheduler`` and ``dask worker`` processes on loopback."""

    def __init__(self):
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
        self.procs = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port",
                                        str(self.port), "--no-dashboard"], env=self.env,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        self.workers = []
        from distributed import Client
        self.client = Client(self.address, timeout=30)

    def add_worker(self):
        p = subprocess.Popen([str(DASK), "worker", self.address, "--nthreads", "1",
                              "--nworkers", "1", "--no-dashboard", "--memory-limit", "0"],
                             env=self.env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.procs.append(p)
        self.workers.append(p)
        self.client.wait_for_workers(len(self.workers), timeout=60)

    def worker_rss_mb(self) -> list:
        def rss():
            import resource as r
            return r.getrusage(r.RUSAGE_SELF).ru_maxrss / 1024.0
        return sorted(self.client.run(rss).values())

    def worker_cpu_s(self) -> float:
        """CPU seconds used so far by all workers together."""
        def cpu():
            import resource as r
            u = r.getrusage(r.RUSAGE_SELF)
            return u.ru_utime + u.ru_stime
        return float(sum(self.client.run(cpu).values()))

    def close(self):
        self.client.close()
        for p in reversed(self.procs):  # only the processes this benchmark started
            p.terminate()
        for p in self.procs:
            p.wait(timeout=30)


def dask_runs(n: int, n10k: int) -> dict:
    from hexopt.app.scan import run_scan
    cluster = Cluster()
    out = {}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            times = {}
            for k in (1, 2):
                cluster.add_worker()
                run_scan(_scan(64, batch=16), tmp / f"warm{k}", scheduler=cluster.client,
                         progress=False)  # every worker imports and builds once
                cpu0, t0 = cluster.worker_cpu_s(), time.perf_counter()
                s = run_scan(_scan(n), tmp / f"w{k}", scheduler=cluster.client, progress=False)
                times[k] = time.perf_counter() - t0
                cores = (cluster.worker_cpu_s() - cpu0) / times[k]
                out[f"workers_{k}"] = {"samples": n, "time_s": times[k],
                                       "samples_per_s": n / times[k], "found": s.n_success,
                                       "worker_cores_used": cores}
            out["speedup_1_to_2"] = times[1] / times[2]
            # what the second worker would give with its own core: the rate per CPU-core used
            out["speedup_per_core"] = (out["workers_2"]["samples_per_s"] / out["workers_2"]["worker_cores_used"]) \
                / (out["workers_1"]["samples_per_s"] / out["workers_1"]["worker_cores_used"])
            t0 = time.perf_counter()
            s = run_scan(_scan(n10k, batch=256, extra=("sampler.method=lhs",)), tmp / "10k",
                         scheduler=cluster.client,
                         progress=False)
            dt = time.perf_counter() - t0
            size = (tmp / "10k" / "scan.parquet").stat().st_size
            parts = sum(p.stat().st_size for p in (tmp / "10k" / "parts").glob("*.parquet"))
            out["per_10k"] = {
                "samples": n10k, "time_s_per_1e4": dt * 1e4 / n10k, "workers": 2,
                "found": s.n_success, "stable_fraction": s.stable_fraction,
                "client_max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                "worker_max_rss_mb": cluster.worker_rss_mb(),
                "parquet_bytes_per_1e4": size * 1e4 / n10k,
                "parts_bytes_per_1e4": parts * 1e4 / n10k}
    finally:
        cluster.close()
    return out


def cli_4096(n: int = 4096) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    with tempfile.TemporaryDirectory() as tmp:
        argv = [sys.executable, "-m", "hexopt.cli", "scan", str(VARIABILITY), "--out", tmp,
                "--set", f"sampler.n={n}", "--set", "indices.sobol=false", "--workers", "2",
                "-q", "--json"]
        warm = [a if a != f"sampler.n={n}" else "sampler.n=64" for a in argv]
        subprocess.run(warm + ["--overwrite"], env=env, check=True,
                       capture_output=True)  # warm: the compile cache
        t0 = time.perf_counter()
        res = subprocess.run(argv + ["--overwrite"], env=env, check=True, capture_output=True,
                             text=True)
        dt = time.perf_counter() - t0
    doc = json.loads(res.stdout)
    return {"samples": n, "workers": 2, "wall_s": dt, "target_s": 60.0, "met": dt <= 60.0,
            "found": doc["n_success"], "stable_fraction": doc["stable_fraction"]}


def on_paper(tp: dict, d: dict) -> dict:
    """What 10^6 samples need, extrapolated from the measured figures."""
    per_core = tp["gaits_per_s_per_core"]
    eff = d["speedup_per_core"]  # per CPU-second: what a core per worker gives
    core_hours = 1e6 / per_core / 3600.0
    out = {"samples": 1_000_000, "core_hours_at_measured_rate": core_hours,
           "parallel_efficiency_1_to_2": eff,
           "parquet_mb": d["per_10k"]["parquet_bytes_per_1e4"] * 100 / 1e6,
           "parts_mb": d["per_10k"]["parts_bytes_per_1e4"] * 100 / 1e6}
    out["hours_on"] = {str(w): core_hours / (w * min(eff, 1.0)) for w in (16, 64, 256)}
    return out


def write_md(res: dict, path: Path):
    tp, d, c, p = res["throughput"], res["dask"], res["cli_4096"], res["on_paper"]
    w1, w2, k = d["workers_1"], d["workers_2"], d["per_10k"]
    lines = [
        "# `hexopt scan` at scale (issue 15, item 4)", "",
        "<!-- The tables are written by `python benchmarks/scan.py`; the text below them",
        "is by hand. -->", "",
        f"Machine: {res['machine']}.  Measured {res['date']}, load average "
        f"{res.get('load_average', float('nan')):.2f} at the start (other jobs may share the "
        "cores: absolute times are noisy, ratios of one run less so).", "",
        "| what | measured |", "| --- | --- |",
        f"| throughput, one core (batches in-process) | {tp['gaits_per_s_per_core']:.0f} verified "
        f"gaits/s ({tp['ms_per_sample']:.2f} ms a sample, {tp['verified_gaits']}/{tp['samples']} found) |",
        f"| dask, 1 worker ({w1['samples']} samples) | {w1['time_s']:.1f} s ({w1['samples_per_s']:.0f}/s; "
        f"the worker got {w1['worker_cores_used']:.2f} cores of CPU time) |",
        f"| dask, 2 workers | {w2['time_s']:.1f} s ({w2['samples_per_s']:.0f}/s; the workers got "
        f"{w2['worker_cores_used']:.2f} cores) |",
        f"| speed-up 1 -> 2 workers (scheduler + workers separate processes on 127.0.0.1) | "
        f"{d['speedup_1_to_2']:.2f}x wall; with a core per worker {2 * d['speedup_per_core']:.2f}x "
        f"(2 x the ratio of samples per CPU-second, 2 workers / 1) |",
        f"| time per 10^4 samples, 2 workers | {k['time_s_per_1e4']:.1f} s |",
        f"| peak memory (max RSS): client / each worker | {k['client_max_rss_mb']:.0f} MB / "
        f"{', '.join(f'{m:.0f}' for m in k['worker_max_rss_mb'])} MB |",
        f"| scan.parquet per 10^4 samples (+ parts/, same rows) | {k['parquet_bytes_per_1e4'] / 1e6:.2f} MB "
        f"(+ {k['parts_bytes_per_1e4'] / 1e6:.2f} MB) |",
        f"| `hexopt scan` 4096 samples, `--workers 2`, whole process, warm | {c['wall_s']:.1f} s "
        f"(target <= 60 s: {'met' if c['met'] else 'NOT met'}) |", "",
        "## 10^6 samples, on paper", "",
        f"- Work: 10^6 / {tp['gaits_per_s_per_core']:.0f} gaits/s = {p['core_hours_at_measured_rate']:.1f} "
        "core-hours at the measured one-core rate (verification with the finite-difference "
        "Jacobian included; `run.fd_jacobian: false` saves about a third).",
        f"- Parallel efficiency 1 -> 2 workers per CPU-second: {p['parallel_efficiency_1_to_2']:.2f} "
        "(both workers on the 2 cores the client and scheduler also use).  Batches are "
        "independent, so on a cluster it is bounded by the client writing the parts and the "
        "scheduler's per-task cost, both per *batch*: at batch_size 1024 a batch is a few "
        "seconds of work, ~1000 tasks in all, a few in flight per worker.",
        "- Wall time at that efficiency, a core per worker: " + ", ".join(
            f"{w} workers {60 * h:.0f} min" for w, h in p["hours_on"].items())
        + " (plus worker start-up and the final combine of the parts, not measured here).  "
        "At 256 workers the client receives ~70 batches of 1024 a second and writes each as "
        "a part: that, not the scheduler, is the next limit (larger batches move it).",
        f"- Output: scan.parquet ~{p['parquet_mb']:.0f} MB, the parts/ directory as much again "
        "(delete it after the run, or keep it to resume); the client holds one batch at a time "
        "and reads only the summary columns at the end.",
        "- Client memory: the samples (10^6 x d doubles, 72 MB for d = 9) plus one batch; "
        "tasks are built lazily as batches are submitted.  (A Sobol' scan of 10^6 is "
        "`sampler.n: 1048576`, the power of two above.)",
        "- Command: `hexopt scan FILE --scheduler tcp://HEAD:8786 --set run.batch_size=1024`, "
        "`--resume` after an interruption.", ""]
    path.write_text("\n".join(lines))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller workloads")
    parser.add_argument("--md-only", action="store_true",
                        help="rewrite scan.md from scan.json without measuring")
    args = parser.parse_args(argv)
    if args.md_only:
        write_md(json.loads((HERE / "scan.json").read_text()), HERE / "scan.md")
        return 0
    n_tp, n_dask, n_10k = (512, 1024, 2048) if args.quick else (2048, 4096, 10_000)
    res = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, Python "
                      f"{platform.python_version()}",
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "quick": args.quick,
           "load_average": os.getloadavg()[0]}
    res["throughput"] = throughput(n_tp)
    print("throughput", json.dumps(res["throughput"]), flush=True)
    res["dask"] = dask_runs(n_dask, n_10k)
    print("dask", json.dumps(res["dask"]), flush=True)
    res["cli_4096"] = cli_4096()
    print("cli", json.dumps(res["cli_4096"]), flush=True)
    res["on_paper"] = on_paper(res["throughput"], res["dask"])
    (HERE / "scan.json").write_text(json.dumps(res, indent=2))
    write_md(res, HERE / "scan.md")
    print((HERE / "scan.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
