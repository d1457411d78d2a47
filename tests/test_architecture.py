"""The room table of docs/architecture.md is the import rule of the code, checked by path prefix.

Each row of the table names a room, the path prefixes it holds (``where``, in backticks) and the
rooms it may import (``may import``, room names in backticks). Every project import in every
file (module level or inside a function) must point to the file's own room or one it may import;
every file of the library lives in exactly one room; the top level of ``bflightning/`` holds only
``__init__.py`` and packages; ``bfref`` imports nothing but NumPy, SciPy and the standard library.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("bfref", "bflightning", "cli")


def room_table() -> dict[str, tuple[list[str], set[str]]]:
    """``{room: (path prefixes, rooms it may import)}`` from the doc's table."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    section = text.split("## The rooms", 1)[1].split("\n## ", 1)[0]
    rooms = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4 or not cells[0].startswith("`"):
            continue
        name = cells[0].strip("`")
        prefixes = re.findall(r"`([^`]+)`", cells[1])
        rooms[name] = (prefixes, set(re.findall(r"`([^`]+)`", cells[3])))
    return rooms


ROOMS = room_table()


def room_of_path(rel: str) -> list[str]:
    return [r for r, (prefixes, _) in ROOMS.items() if any(rel.startswith(p) for p in prefixes)]


def room_of_module(module: str) -> str | None:
    path = module.replace(".", "/")
    for cand in (f"{path}.py", f"{path}/__init__.py"):
        if (ROOT / cand).exists():
            found = room_of_path(cand)
            return found[0] if len(found) == 1 else None
    return None


def project_files() -> list[Path]:
    return sorted(p for root in PROJECT for p in (ROOT / root).rglob("*.py"))


def imported_modules(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, module) of every absolute import: ``from a import b`` counts as ``a.b`` when that
    is a module, else as ``a``."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                is_module = any((ROOT / f"{sub.replace('.', '/')}{s}").exists()
                                for s in (".py", "/__init__.py"))
                out.append((node.lineno, sub if is_module else node.module))
    return out


def test_the_table_is_read():
    assert {"spec", "twins", "models", "spaces", "planners", "training", "evaluation",
            "cli"} <= set(ROOMS)
    for name, (_, may) in ROOMS.items():
        assert may <= set(ROOMS), f"room {name} may import unknown rooms {may - set(ROOMS)}"


@pytest.mark.parametrize("path", project_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_import_follows_the_room_table(path):
    rel = str(path.relative_to(ROOT))
    rooms = room_of_path(rel)
    assert len(rooms) == 1, f"{rel} is in rooms {rooms} of docs/architecture.md (needs one)"
    room = rooms[0]
    allowed = ROOMS[room][1] | {room}
    for line, module in imported_modules(ast.parse(path.read_text())):
        if module.split(".")[0] not in PROJECT:
            continue
        target = room_of_module(module)
        assert target is not None, f"{rel}:{line} imports {module}, which is in no room"
        assert target in allowed, (
            f"{rel}:{line} ({room}) imports {module} ({target}); docs/architecture.md lets "
            f"{room} import only {sorted(allowed - {room})}"
        )


def test_training_never_imports_evaluation_nor_the_library_cli():
    may = {r: m for r, (_, m) in ROOMS.items()}
    assert "evaluation" not in may["training"] and "cli" not in may["training"]
    assert all("cli" not in m for r, m in may.items() if r != "cli")


def test_top_level_of_bflightning_holds_only_packages():
    top = ROOT / "bflightning"
    loose = sorted(p.name for p in top.glob("*.py") if p.name != "__init__.py")
    assert loose == [], f"modules at the top of bflightning/: {loose}"


def test_bfref_imports_only_numpy_scipy_and_the_standard_library():
    allowed = {"numpy", "scipy", "bfref", "__future__"} | set(sys.stdlib_module_names)
    for path in sorted((ROOT / "bfref").rglob("*.py")):
        for line, module in imported_modules(ast.parse(path.read_text())):
            top = module.split(".")[0]
            assert top in allowed, f"{path.relative_to(ROOT)}:{line} imports {module}"


def test_the_face_is_lazy_and_complete():
    import subprocess

    code = ("import sys, bflightning; assert 'torch' not in sys.modules; "
            "from bflightning import load, Planner, FlowSettings, DiffusionSettings, "
            "PlanarSpace, JointSpace; from bflightning.planners import load as l2; "
            "assert load is l2 and sorted(bflightning.__all__) == sorted(['load', 'Planner', "
            "'FlowSettings', 'DiffusionSettings', 'PlanarSpace', 'JointSpace'])")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
