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


# --- the import style of docs/architecture.md ------------------------------------------------
# Each check below lists every offence as ``file:line`` so that one run names all of them.

LIBRARY = {str(p.relative_to(ROOT)): p for p in project_files()}


def _tree(rel: str) -> ast.Module:
    return ast.parse(LIBRARY[rel].read_text(), rel)


def _functions(tree: ast.AST):
    """``(qualified name, node)`` of every function, methods as ``Class.method``."""
    def walk(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield f"{prefix}{child.name}", child
                yield from walk(child, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, f"{prefix}{child.name}.")
            else:
                yield from walk(child, prefix)
    yield from walk(tree, "")


def test_no_relative_imports():
    """``from . import x`` and ``from .mod import y`` hide which room a name comes from; the
    room check reads absolute imports only, so a relative one would slip past it."""
    found = [f"{rel}:{node.lineno}" for rel in LIBRARY for node in ast.walk(_tree(rel))
             if isinstance(node, ast.ImportFrom) and node.level]
    assert found == [], f"relative imports (write them absolute): {found}"


#: The loads by name (``importlib.import_module``, ``__import__``) that the room check cannot
#: see, each kept on purpose: ``(file, function) -> why``. Any other such load is a failure.
DYNAMIC_LOADS = {
    # the COMMANDS table: a command's module is imported only when that command runs, which
    # keeps torch and Lightning off `bf --help` (the targets are cli modules: checked below)
    ("cli/main.py", "LazyGroup.get_command"): "cli.main.COMMANDS",
    # the face's lazy names: `import bflightning` loads no torch
    # (test_the_face_is_lazy_and_complete)
    ("bflightning/__init__.py", "__getattr__"): "bflightning._FACE, bflightning._ALIASES",
    # a config's `class_path` (the user's data, not a project import), resolved to compare
    # the settings of `bf fit --resume` with the checkpoint's
    ("cli/commands/fit.py", "_resolve"): "class_path of a config",
}


def _is_dynamic_load(node: ast.AST) -> bool:
    if not isinstance(node, ast.Call):
        return False
    f = node.func
    name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
    return name in ("import_module", "__import__")


def test_loads_by_name_are_the_listed_ones():
    found, seen = [], set()
    for rel in LIBRARY:
        tree = _tree(rel)
        inside = {}
        for qual, fn in _functions(tree):
            for node in ast.walk(fn):
                inside[id(node)] = qual  # innermost function wins: _functions goes outside in
        for node in ast.walk(tree):
            if _is_dynamic_load(node):
                key = (rel, inside.get(id(node), "<module>"))
                seen.add(key)
                if key not in DYNAMIC_LOADS:
                    found.append(f"{rel}:{node.lineno} ({key[1]})")
    assert found == [], ("loads by name outside the allow-list of tests/test_architecture.py "
                         f"(write an import, or list it with its reason): {found}")
    stale = set(DYNAMIC_LOADS) - seen
    assert not stale, f"allow-list entries with no load: {stale}"


def _module_of(target: str) -> str:
    return target.split(":")[0]


def test_the_lazy_tables_follow_the_room_table():
    """What the allow-listed loads import: every COMMANDS module is a file of the cli room; the
    face's names come from rooms of the library (the face itself imports nothing at import
    time)."""
    import bflightning
    from cli.main import COMMANDS

    bad = [f"COMMANDS[{name!r}] = {t!r}" for name, t in COMMANDS.items()
           if room_of_module(_module_of(t)) != "cli"]
    targets = {**bflightning._FACE, **bflightning._ALIASES}
    bad += [f"bflightning: {name!r} -> {m!r}" for name, m in targets.items()
            if room_of_module(m) in (None, "cli", "face")]
    assert bad == [], bad


def test_no_private_names_across_rooms():
    """A ``_name`` is its room's own: another room importing it depends on what the owner may
    change freely. Make it public (no underscore) where another room needs it."""
    found = []
    for rel in LIBRARY:
        (room,) = room_of_path(rel)
        for node in ast.walk(_tree(rel)):
            if not (isinstance(node, ast.ImportFrom) and node.level == 0 and node.module
                    and node.module.split(".")[0] in PROJECT):
                continue
            for a in node.names:
                private = a.name.startswith("_") and not a.name.startswith("__")
                target = room_of_module(f"{node.module}.{a.name}") or room_of_module(node.module)
                if private and target != room:
                    found.append(f"{rel}:{node.lineno} imports {node.module}.{a.name} ({target})")
    assert found == [], f"private names imported from another room: {found}"


def _comment_lines(source: str) -> set[int]:
    import io
    import tokenize

    return {tok.start[0] for tok in tokenize.generate_tokens(io.StringIO(source).readline)
            if tok.type == tokenize.COMMENT}


def uncommented_function_imports(rel: str) -> list[int]:
    """Lines of the function-level imports with no comment on their line or the line above; the
    comment of a run of imports (one import a line, blank lines between groups) covers the run."""
    source = LIBRARY[rel].read_text()
    comments, lines = _comment_lines(source), source.splitlines()
    imports = sorted({node for _, fn in _functions(ast.parse(source, rel)) for node in ast.walk(fn)
                      if isinstance(node, (ast.Import, ast.ImportFrom))},
                     key=lambda n: n.lineno)
    covered_end, out = set(), []
    for node in imports:
        above = node.lineno - 1
        while above > 0 and not lines[above - 1].strip():
            above -= 1  # the run goes on across a blank line
        ok = (node.lineno in comments or above in covered_end
              or (above == node.lineno - 1 and above in comments))
        if ok:
            covered_end.add(node.end_lineno)
        else:
            out.append(node.lineno)
    return out


#: files whose function-level imports are not checked yet: they are being changed on another
#: branch (the MoveIt benchmark, issue 31), which says why or moves them up when it lands; take a
#: file off this list then
NOT_YET_CHECKED = set()


def test_function_level_imports_say_why():
    """docs/architecture.md: "a function-level import is kept only for an optional heavy
    dependency ... or to keep a heavy model off an import path that does not need it, with a
    comment saying so". Imports without that reason belong at the top of the file."""
    found = [f"{rel}:{line}" for rel in sorted(set(LIBRARY) - NOT_YET_CHECKED)
             for line in uncommented_function_imports(rel)]
    assert found == [], (f"{len(found)} function-level imports with no comment saying why "
                         f"(move them to the top, or say why): {found}")


def import_graph() -> dict[str, set[str]]:
    """``{module: project modules it imports}``, every import counted (module level, inside a
    function, relative ones resolved); ``from a import b`` is an arrow to ``a.b`` when that is a
    module, else to ``a``. A package's own submodules and its parent package are no arrows: a
    package importing its parts, or a module its package's ``__init__``, runs no cycle."""
    modules = {}
    for rel in LIBRARY:
        name = rel[:-3].replace("/", ".")
        modules[name.removesuffix(".__init__")] = rel
    graph = {}
    for name, rel in modules.items():
        package = name if rel.endswith("__init__.py") else name.rpartition(".")[0]
        targets = set()
        for node in ast.walk(_tree(rel)):
            if isinstance(node, ast.Import):
                wanted = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")
                    base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
                wanted = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for w in wanted:
                while w and w not in modules:  # ``a.b.name``: the module ``a.b``
                    w = w.rpartition(".")[0]
                if w and w != name and not name.startswith(w + ".") and w != package:
                    targets.add(w)
        graph[name] = targets
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``graph``: its strongly connected components of two or more modules
    (iterative depth-first search, Kosaraju: finish order, then the reversed graph)."""
    order, seen = [], set()
    for root in graph:
        if root in seen:
            continue
        seen.add(root)
        stack = [(root, iter(sorted(graph[root])))]
        while stack:
            node, children = stack[-1]
            for child in children:
                if child not in seen:
                    seen.add(child)
                    stack.append((child, iter(sorted(graph.get(child, ())))))
                    break
            else:
                stack.pop()
                order.append(node)
    reverse = {n: set() for n in graph}
    for n, targets in graph.items():
        for t in targets:
            reverse.setdefault(t, set()).add(n)
    found, assigned = [], set()
    for root in reversed(order):
        if root in assigned:
            continue
        component, todo = [], [root]
        assigned.add(root)
        while todo:
            n = todo.pop()
            component.append(n)
            for m in reverse[n] - assigned:
                assigned.add(m)
                todo.append(m)
        if len(component) > 1:
            found.append(sorted(component))
    return found


def test_cycles_are_found():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    """docs/architecture.md: no import cycle among the project's modules, function-level imports
    included (the check of ``../shared/tools/import_cycles.py . bfref bflightning cli``)."""
    graph = import_graph()
    assert len(graph) > 100  # every module of bfref, bflightning and cli
    found = cycles(graph)
    assert found == [], "import cycles: " + "; ".join(" <-> ".join(c) for c in found)
