"""The generated references in docs/ are what docs/make_reference.py makes from the code
(if not: run python docs/make_reference.py)."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _make_reference():
    spec = importlib.util.spec_from_file_location("make_reference", ROOT / "docs" / "make_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_problem_reference_is_current():
    """docs/problem_reference.md from the pydantic schema of the problem files."""
    current = (ROOT / "docs" / "problem_reference.md").read_text(encoding="utf-8")
    assert current == _make_reference().render(), "run: python docs/make_reference.py"


def test_solution_reference_is_current():
    """docs/solution_reference.md from the records of hexopt/results/schema.py."""
    current = (ROOT / "docs" / "solution_reference.md").read_text(encoding="utf-8")
    assert current == _make_reference().render_solution(), "run: python docs/make_reference.py"
