"""Every module-level number of the packages is a documented constant (params.CONSTANTS), a tunable still to
be folded by its owner (params.PENDING), or gone into Params: a new `THRESHOLD = 0.3` fails here."""
from __future__ import annotations

import ast
from pathlib import Path

from grasplib.params import CONSTANTS, PENDING

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("grasplib", "ingest", "index")


def _has_number(node) -> bool:
    """True when an assigned value is built from number literals (``3``, ``0.5 * CM``, ``{"m": 1.0}``)."""
    for n in ast.walk(node):
        if isinstance(n, ast.Constant) and isinstance(n.value, (int, float)) and not isinstance(n.value, bool):
            return True
    return False


def module_numbers() -> dict[str, int]:
    """``{"package.module.NAME": line}`` of every module-level assignment of a value holding a number."""
    found = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).with_suffix("")
            module = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
            for node in ast.parse(path.read_text(encoding="utf-8")).body:
                if isinstance(node, ast.Assign):
                    targets, value = [t for t in node.targets if isinstance(t, ast.Name)], node.value
                elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value:
                    targets, value = [node.target], node.value
                else:
                    continue
                if targets and _has_number(value) and not targets[0].id.startswith("__"):
                    found[f"{module}.{targets[0].id}"] = node.lineno
    return found


def test_no_undocumented_module_level_number():
    found = module_numbers()
    assert len(found) > 40  # the scan sees the packages
    unknown = sorted(f"{name} (line {line})" for name, line in found.items() if name not in CONSTANTS | PENDING)
    assert unknown == [], ("module-level numbers outside Params: fold each into grasplib.params.Params, or, if it "
                           f"is a unit, format, data or internal constant, list it in params.CONSTANTS: {unknown}")


def test_every_listed_constant_says_why():
    assert all(isinstance(v, str) and len(v) > 10 for v in (CONSTANTS | PENDING).values())
    assert not set(CONSTANTS) & set(PENDING)


def test_the_scan_sees_a_new_constant(tmp_path, monkeypatch):
    mod = tmp_path / "grasplib" / "newmod.py"
    mod.parent.mkdir()
    mod.write_text("import math\nTHRESHOLD = 0.3 * math.pi\nNAME = 'x'\nLIMIT: int = 7\n")
    for pkg in PACKAGES[1:]:
        (tmp_path / pkg).mkdir()
    monkeypatch.setattr(__import__(__name__), "REPO", tmp_path)
    assert module_numbers() == {"grasplib.newmod.THRESHOLD": 2, "grasplib.newmod.LIMIT": 4}


def test_grasplib_never_imports_ingest_or_index():
    """The dependency direction of docs/architecture.md: ``ingest -> grasplib``, ``index -> grasplib``; only
    the CLI (which composes the stages) and the package facade's lazy ``build_index`` name them."""
    allowed = {REPO / "grasplib" / "__init__.py"}
    bad = []
    for path in sorted((REPO / "grasplib").rglob("*.py")):
        if path in allowed or (REPO / "grasplib" / "cli") in path.parents:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            bad += [f"{path.relative_to(REPO)}:{node.lineno} {n}" for n in names
                    if n.split(".")[0] in ("ingest", "index")]
    assert bad == []
