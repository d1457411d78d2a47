"""The docs stay true to the code."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_api_md_is_generated_from_the_code():
    spec = importlib.util.spec_from_file_location("gen_api", ROOT / "docs" / "gen_api.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert (ROOT / "docs" / "api.md").read_text() == gen.render(), \
        "docs/api.md is stale: run python docs/gen_api.py"


def test_docs_pages_exist():
    for page in ("method.md", "conventions.md", "api.md", "metrics.md"):
        assert (ROOT / "docs" / page).stat().st_size > 500, page


def _readme_block(heading: str) -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_readme_planner_snippet_runs(monkeypatch):
    monkeypatch.chdir(ROOT)
    env = {}
    exec(_readme_block("Using a trained planner from Python"), env)
    assert tuple(env["x"].shape) == (1, 40, env["planner"].n_waypoints, 2)


def test_pyproject_names_only_docs_that_exist():
    import re

    for page in re.findall(r"docs/[\w./-]+\.md", (ROOT / "pyproject.toml").read_text()):
        assert (ROOT / page).exists(), page
