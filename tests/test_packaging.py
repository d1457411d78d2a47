"""bfref stays NumPy/SciPy-only; `bf --help` stays light."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

BLOCKER = r"""
import importlib, importlib.abc, pkgutil, sys
BLOCK = {"torch", "lightning", "pytorch_lightning", "fcl", "pybullet", "trimesh", "click",
         "matplotlib"}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCK:
            raise ImportError("bfref imported " + name)
sys.meta_path.insert(0, Block())
import bfref
for m in pkgutil.walk_packages(bfref.__path__, "bfref."):
    importlib.import_module(m.name)
print("ok", sorted(k for k in sys.modules if k.split(".")[0] in BLOCK))
"""


def test_bfref_imports_without_heavy_dependencies():
    out = subprocess.run([sys.executable, "-c", BLOCKER], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok []"


def test_bf_help_does_not_import_torch_or_lightning():
    code = ("import sys; from cli.main import bf; from click.testing import CliRunner; "
            "r = CliRunner().invoke(bf, ['--help']); assert r.exit_code == 0, r.output; "
            "print(sorted(m for m in ('torch', 'lightning', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_public_api_has_numpydoc_docstrings():
    import inspect

    import bfref

    for modname in ("se2", "canon", "prior", "flow", "coupling", "cfg", "sampler", "scene",
                    "metrics", "testing"):
        mod = getattr(bfref, modname)
        for name in mod.__all__:
            obj = getattr(mod, name)
            if inspect.isfunction(obj) or inspect.isclass(obj):
                assert obj.__doc__ and len(obj.__doc__.strip()) > 20, (
                    f"{modname}.{name} lacks a docstring"
                )
