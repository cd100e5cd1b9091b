"""The layers of docs/design.md ("Architecture") import one way, and nothing cites files
outside the repository.

Every ``import`` of every module, also those inside functions, is read with :mod:`ast`; a
module may import its own layer and the layers below it, never one above.
"""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "hexopt"

#: Layers from the bottom up (docs/design.md, "Architecture").
LAYERS = [
    {"errors", "compiled", "cache", "interrupt", "cores", "numerics"},
    {"results"},
    {"params"},
    {"model"},
    {"sim"},
    {"transcription"},
    {"maps"},
    {"analysis"},
    {"design"},
    {"plots"},
    {"app"},
    {"paper"},
    {"cli"},
]


def layer_of(module: str) -> int | None:
    """Layer index of ``hexopt.X...`` (None for the package root)."""
    parts = module.split(".")
    if parts[0] != "hexopt" or len(parts) < 2 or parts[1].startswith("__"):
        return None  # the package root and its attributes (__version__)
    for i, names in enumerate(LAYERS):
        if parts[1] in names:
            return i
    raise AssertionError(f"{module}: not in any layer of docs/design.md; add it there and here")


def import_statements(path: Path):
    """``(line, module, names)`` of every import statement of ``path``, also those inside
    functions: ``names`` are what a ``from module import ...`` imports (empty for a plain
    ``import module``).  A relative import is resolved against the package of ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                here = module_name(path).split(".")
                package = here if path.name == "__init__.py" else here[:-1]
                module = ".".join(package[:len(package) - node.level + 1] +
                                  ([node.module] if node.module else []))
            yield node.lineno, module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, []


def imports(path: Path):
    """``(line, module)`` of every module or package ``path`` imports: "from hexopt import
    a, b" names hexopt.a and hexopt.b, "from hexopt.x import f" names hexopt.x."""
    for line, module, names in import_statements(path):
        if module == "hexopt" and names:
            yield from ((line, f"hexopt.{n}") for n in names)
        else:
            yield line, module


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    return ".".join(p for p in rel.parts if p != "__init__")


MODULES = sorted(p for p in PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer():
    for path in MODULES:
        layer_of(module_name(path))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_run_one_way(path):
    own = layer_of(module_name(path))
    if own is None:
        return
    upward = [(line, mod) for line, mod in imports(path)
              if mod.startswith("hexopt.") and (layer_of(mod) or 0) > own]
    assert not upward, f"{path.relative_to(ROOT)} imports upwards: {upward}"


def test_layer_check_catches_an_upward_import(tmp_path):
    """The check itself can fail: a model module importing the app layer is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from hexopt.app.runner import run_solve\n")
    found = [m for _, m in imports(bad) if layer_of(m) > layer_of("hexopt.model.dynamics")]
    assert found == ["hexopt.app.runner"]


OUTSIDE = re.compile(r"DESIGN\.md|\.\./shared|shared/paper")


def test_nothing_cites_documents_outside_the_repository():
    files = [p for p in ROOT.rglob("*") if p.is_file() and p.suffix in {".py", ".md", ".yaml", ".ipynb", ".toml"}
             and not any(part.startswith(".") for part in p.relative_to(ROOT).parts)
             and "results" not in p.relative_to(ROOT).parts[:1]]
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in files if p != Path(__file__)
            for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
            if OUTSIDE.search(line)]
    assert not hits, f"references to documents outside the repository: {hits}"
