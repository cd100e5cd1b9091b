"""Start-up costs only what the command uses (issue 13): the modules a fresh CLI process
has imported when it is done.

``hexopt --help`` and ``validate`` import no plotting, no dask and no scipy; a one-gait
``solve`` imports no dask and no scipy.optimize (0.5 s of imports), no scipy.io or
scipy.sparse (0.18 s; its schedules' .mat file has a writer of its own), and no matplotlib
when its figures are off.  Each command runs in a fresh interpreter (``sys.modules`` of this
test process says nothing), through the CLI's own ``main``.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("matplotlib", "dask", "distributed", "scipy.optimize", "scipy.integrate")

PROBE = r"""
import json, sys
from hexopt import cli
try:
    cli.main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in
                        ("matplotlib", "dask", "distributed", "scipy"))), file=sys.stderr)
"""


def _modules(args, tmp_path) -> set:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-c", PROBE, *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    last = proc.stderr.strip().splitlines()[-1]
    return set(json.loads(last))


def _loaded(mods, name):
    return any(m == name or m.startswith(name + ".") for m in mods)


@pytest.mark.parametrize("args", [["--help"],
                                  ["validate", str(ROOT / "problems" / "protocol4.yaml")]])
def test_help_and_validate_import_no_numerics_or_plotting(args, tmp_path):
    mods = _modules(args, tmp_path)
    assert not any(_loaded(mods, h) for h in (*HEAVY, "scipy")), sorted(mods)


def test_one_gait_solve_imports_only_what_it_uses(tmp_path):
    problem = str(ROOT / "problems" / "preferred.yaml")
    mods = _modules(["solve", problem, "--out", str(tmp_path / "a"), "-q",
                     "--set", "output.figures=false"], tmp_path)
    assert (tmp_path / "a" / "solution.json").exists()
    assert (tmp_path / "a" / "schedules.mat").exists()
    assert not any(_loaded(mods, h) for h in (*HEAVY, "scipy.io", "scipy.sparse")), \
        sorted(m for m in mods if m.count(".") < 2)
    # with its figure it draws, and still needs no dask or scipy.optimize
    mods = _modules(["solve", problem, "--out", str(tmp_path / "b"), "-q"], tmp_path)
    assert _loaded(mods, "matplotlib")
    assert not any(_loaded(mods, h) for h in ("dask", "distributed", "scipy.optimize"))
