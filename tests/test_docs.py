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
