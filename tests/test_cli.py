"""The command line without the numerical core: a stand-in runner records the calls."""

import json
import sys
import types

import pytest

from hexopt import __version__
from hexopt.cli import main
from hexopt.results.io import read_json, write_json_atomic


@pytest.fixture
def runner(monkeypatch):
    """Replace hexopt.app.runner by a stand-in returning ``runner.doc``."""
    fake = types.ModuleType("hexopt.app.runner")
    fake.calls = []
    fake.doc = {"gaits": [{"V_des": 0.25, "f_hz": 10.0, "mean_speed": 0.2498,
                           "spectral_radius": 0.63, "stable": True,
                           "solver": {"status": "Solve_Succeeded"}}],
                "summary": {"n_points": 1, "n_failed": 0}}

    def run_solve(problem, out_dir, **kw):
        fake.calls.append(("solve", problem, out_dir, kw))
        write_json_atomic(out_dir / "solution.json", fake.doc)
        return fake.doc

    def run_simulate(problem, out_dir, **kw):
        fake.calls.append(("simulate", problem, out_dir, kw))
        return {"gait_found": True, "start": "fixed point of the periodic gait", "files": []}

    fake.run_solve, fake.run_simulate = run_solve, run_simulate
    monkeypatch.setitem(sys.modules, "hexopt.app.runner", fake)
    return fake


@pytest.fixture
def problem_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "pref.yaml"
    path.write_text("protocol: {speeds: [0.25]}\n")
    return path


def test_solve_writes_to_results_name_and_prints_table(runner, problem_file, capsys):
    assert main(["solve", str(problem_file), "--set", "solver.intervals=8", "--workers", "3"]) == 0
    (kind, problem, out, kw), = runner.calls
    assert str(out) == "results/pref" and problem.solver.intervals == 8
    assert kw == {"workers": 3, "scheduler": None, "resume": False, "progress": True,
                  "verbose": False, "split_sweep": True}
    out_text = capsys.readouterr().out
    assert "spectral radius" in out_text and "0.6300" in out_text and "Solve_Succeeded" in out_text


def test_solve_uses_every_core_but_one_continuation_by_default(runner, problem_file):
    """Without --workers the pieces that give the same numbers in any process use every
    core, and the sweep is not split (its chunks would agree only to solver tolerance)."""
    from hexopt.cores import usable_cores
    assert main(["solve", str(problem_file)]) == 0
    (_, _, _, kw), = runner.calls
    assert kw["workers"] == usable_cores() and kw["split_sweep"] is False
    runner.calls.clear()
    assert main(["solve", str(problem_file), "--workers", "1"]) == 0
    assert runner.calls[0][3]["workers"] == 1


def test_solve_json_keeps_stdout_clean(runner, problem_file, capsys):
    assert main(["solve", str(problem_file), "--json", "--out", "o"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["summary"]["n_points"] == 1
    assert "spectral radius" in captured.err


def test_solve_quiet(runner, problem_file, capsys):
    assert main(["solve", str(problem_file), "-q"]) == 0
    assert capsys.readouterr().out == ""
    assert runner.calls[0][3]["progress"] is False


def test_solve_failure_exits_1(runner, problem_file, capsys):
    runner.doc = {"gaits": [], "summary": {"n_points": 2, "n_failed": 2, "failed_points": [
        {"V_des": 0.6, "message": "Ipopt: infeasible"}, {"V_des": 0.7, "message": "x"}]}}
    assert main(["solve", str(problem_file)]) == 1
    err = capsys.readouterr().err
    assert "2 of 2 points failed" in err and "V_des = 0.6" in err and "infeasible" in err


def test_rerun_moves_earlier_results(runner, problem_file, capsys):
    assert main(["solve", str(problem_file), "-q"]) == 0
    assert main(["solve", str(problem_file), "-q"]) == 0
    assert "previous" in capsys.readouterr().err
    (old,) = (problem_file.parent / "results" / "pref" / "previous").iterdir()
    assert read_json(old / "solution.json")["summary"]["n_points"] == 1


def test_simulate_strides_is_validated(runner, problem_file, capsys):
    assert main(["simulate", str(problem_file), "--strides", "4"]) == 0
    assert runner.calls[0][1].simulate.strides == 4
    assert str(runner.calls[0][2]) == "results/pref/simulate"
    assert main(["simulate", str(problem_file), "--strides", "0"]) == 2


@pytest.mark.parametrize("argv", [
    ["solve"],                                   # no FILE
    ["solve", "x.yaml", "--workers", "0"],
    ["solve", "x.yaml", "--resume", "--overwrite"],
    ["solve", "x.yaml", "-q", "-v"],
    ["frobnicate"],
    [],
])
def test_usage_errors_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_bad_problem_exits_2_before_solving(runner, problem_file, capsys):
    assert main(["solve", str(problem_file), "--set", "model.mass_kg=0"]) == 2
    assert runner.calls == []
    assert "model.mass_kg = 0" in capsys.readouterr().err


def test_out_is_a_file(runner, problem_file, capsys):
    (problem_file.parent / "f").write_text("")
    assert main(["solve", str(problem_file), "--out", "f"]) == 2
    assert "--out f" in capsys.readouterr().err


def test_version_and_help(capsys):
    assert main(["--version"]) == 0
    assert __version__ in capsys.readouterr().out
    for command in ("solve", "simulate", "validate", "export", "reproduce", "animate"):
        assert main([command, "--help"]) == 0
        assert "example:" in capsys.readouterr().out


def test_validate_prints_summary(problem_file, capsys):
    assert main(["validate", str(problem_file)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{problem_file}: valid") and "V_des = 0.25 m/s" in out


def test_console_entry_runs_exit_handlers_flushes_and_keeps_the_status(tmp_path):
    """``entry`` ends the process with os._exit: the exit handlers must still run, a piped
    stdout must arrive whole, and the exit status must be main's."""
    import subprocess
    from hexopt.cli import build_parser
    marker = tmp_path / "atexit_ran"
    code = ("import atexit, sys; path = sys.argv[1]; "
            "atexit.register(lambda: open(path, 'w').write('ran')); "
            "sys.argv = ['hexopt'] + sys.argv[2:]; from hexopt.cli import entry; entry()")
    proc = subprocess.run([sys.executable, "-c", code, str(marker), "--help"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert marker.read_text() == "ran"
    help_text = build_parser().format_help()
    assert proc.stdout.strip().splitlines()[-1] == help_text.strip().splitlines()[-1]
    assert len(proc.stdout) >= len(help_text) - 40  # the program name may differ
    bad = subprocess.run([sys.executable, "-c", code, str(marker), "validate",
                          str(tmp_path / "missing.yaml")], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "hexopt: error" in bad.stderr
    # under a profiler the ordinary exit is kept, so the profile is written
    prof = tmp_path / "cli.prof"
    run = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(prof), "-m", "hexopt.cli",
                          "--help"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and prof.stat().st_size > 0
