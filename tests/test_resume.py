"""Resume is keyed by content (issue 14): points are reused only by a run of the same
problem, solver settings and hexopt version; corrupt or edited point files are named and
solved again; an interrupted and resumed sweep writes the solution a clean run writes.
Every case runs the real command in a fresh process."""

import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "golden"))
import golden  # noqa: E402  (the comparison rules of the golden files)

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--set", "protocol.speeds=[0.2,0.25,0.3]", "--set", "analysis.circling=false",
        "--set", "output.figures=false"]


def solve(problem, out, *extra):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "hexopt.cli", "solve", f"problems/{problem}.yaml",
                           *FAST, "--out", str(out), *extra], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def gaits(out):
    return json.loads((Path(out) / "solution.json").read_text())


def test_resume_under_another_problem_is_refused(tmp_path):
    """The case of issue 14: protocol I's points must not be reported as the upright
    posture's.  Exit 2 before any solve, naming what differs; the first run is kept."""
    out = tmp_path / "r"
    assert solve("protocol1", out, "-q").returncode == 0
    before = (out / "solution.json").read_text()
    proc = solve("upright", out, "--resume", "-q")
    assert proc.returncode == 2, proc.stderr
    assert "model.posture" in proc.stderr and "'upright'" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert (out / "solution.json").read_text() == before


def test_resume_with_another_mass_is_refused(tmp_path):
    out = tmp_path / "r"
    assert solve("protocol1", out, "-q").returncode == 0
    proc = solve("protocol1", out, "--resume", "-q", "--set", "model.mass_kg=0.003")
    assert proc.returncode == 2
    assert "model.mass_kg: 0.0025 -> 0.003" in proc.stderr


def test_corrupt_and_edited_points_are_named_and_solved_again(tmp_path):
    clean, out = tmp_path / "clean", tmp_path / "r"
    assert solve("protocol1", clean, "-q").returncode == 0
    assert solve("protocol1", out, "-q").returncode == 0
    broken = out / "points" / "V=0.25_f=10.json"
    broken.write_text('{"run": tru')                          # a crash mid-write elsewhere
    edited = out / "points" / "V=0.3_f=10.json"
    doc = json.loads(edited.read_text())
    doc["point"]["spectral_radius"] = 0.123                  # hand-edited: not to be trusted
    edited.write_text(json.dumps(doc))
    proc = solve("protocol1", out, "--resume")
    assert proc.returncode == 0, proc.stderr
    assert "V=0.25_f=10.json: unreadable" in proc.stderr
    assert "V=0.3_f=10.json: edited" in proc.stderr
    res = golden.compare(gaits(clean), gaits(out))
    assert not res["failures"], res["failures"][:5]


def test_an_interrupted_sweep_resumed_equals_a_clean_run(tmp_path):
    """Points lost to an interruption (deleted here) are solved on resume; the result is
    the clean run's, timings aside (the golden comparison rules)."""
    clean, out = tmp_path / "clean", tmp_path / "r"
    assert solve("protocol1", clean, "-q").returncode == 0
    assert solve("protocol1", out, "-q").returncode == 0
    (out / "points" / "V=0.3_f=10.json").unlink()
    (out / "solution.json").unlink()
    proc = solve("protocol1", out, "--resume", "-q")
    assert proc.returncode == 0, proc.stderr
    res = golden.compare(gaits(clean), gaits(out))
    assert res["n_numbers"] > 50 and not res["failures"], res["failures"][:5]
