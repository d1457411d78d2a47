"""Structure counts of the project's Python code: files over a line limit, function-level imports
of project modules, and functions over a length limit.

Usage::

    python tools/structure_counts.py [--max-file-lines 500] [--max-function-lines 80] [--list]

Near-identical block pairs are counted by the workplace's ``duplicates`` command
(``duplicates --repo bflightning --most 200``), not here.
"""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

ROOTS = ("bfref", "bflightning", "cli")
PROJECT = ("bfref", "bflightning", "cli")


def _files(top: Path):
    for root in ROOTS:
        yield from sorted((top / root).rglob("*.py"))


def _local_imports(tree: ast.AST) -> list[tuple[int, str]]:
    """Imports inside a function body: (line, module)."""
    out = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                out += [(node.lineno, a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                out.append((node.lineno, node.module))
            elif isinstance(node, ast.ImportFrom) and node.level > 0:
                out.append((node.lineno, "." * node.level + (node.module or "")))
    return sorted(set(out))


def _long_functions(tree: ast.AST, limit: int) -> list[tuple[int, str, int]]:
    out = []
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = fn.end_lineno - fn.lineno + 1
            if n > limit:
                out.append((fn.lineno, fn.name, n))
    return out


def counts(top: Path, max_file_lines: int = 500, max_function_lines: int = 80) -> dict:
    """The counts and the offending places, as a dict."""
    big, local_project, local_other, long_fns = [], [], [], []
    for path in _files(top):
        rel = path.relative_to(top).as_posix()
        text = path.read_text(encoding="utf-8")
        n = text.count("\n") + (not text.endswith("\n") and bool(text))
        if n > max_file_lines:
            big.append((rel, n))
        tree = ast.parse(text, filename=rel)
        for line, mod in _local_imports(tree):
            own = mod.split(".")[0] in PROJECT or mod.startswith(".")
            (local_project if own else local_other).append((rel, line, mod))
        for line, name, k in _long_functions(tree, max_function_lines):
            long_fns.append((rel, line, name, k))
    return {"files_over_limit": big, "function_level_imports_project": local_project,
            "function_level_imports_other": local_other, "functions_over_limit": long_fns}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-file-lines", type=int, default=500)
    ap.add_argument("--max-function-lines", type=int, default=80)
    ap.add_argument("--list", action="store_true", help="list the places, not only the counts")
    a = ap.parse_args()
    c = counts(Path(__file__).resolve().parents[1], a.max_file_lines, a.max_function_lines)
    for key, rows in c.items():
        print(f"{key}: {len(rows)}")
        if a.list:
            for row in rows:
                print("   ", *row)


if __name__ == "__main__":
    main()
