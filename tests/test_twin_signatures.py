"""Every public bfref function the planner uses has a torch twin in bflightning with the same
parameter names in the same order and the same defaults (ignoring ``rng``/``generator``).

Documented differences, and only these, are allowed:

- ``TORCH_ONLY_KEYWORDS``: extra keyword-only parameters after all of bfref's (``dtype``,
  ``device``: a tensor's dtype/device cannot be inferred from an integer ``n``);
- ``TWIN_ONLY_KEYWORDS``: extra keyword-only parameters of one named twin, with the reason;
- ``RENAMED``: parameters a twin generalises (``sampler.plan`` plans a task batch, so its
  ``scene`` becomes ``scenes``, a list of B scenes);
- ``NO_TWIN``: bfref names deliberately without a twin, with the reason;
- ``Scene2D`` methods are twinned as functions of the scene (``scene.signed_distance(points)`` ->
  ``signed_distance(scene, points)``).
"""

import ast
import inspect
from pathlib import Path

import pytest

import bflightning.twins
import bflightning.twins.canon
import bflightning.twins.cfg
import bflightning.twins.coupling
import bflightning.twins.flow
import bflightning.twins.prior
import bflightning.twins.refine
import bflightning.twins.sampler
import bflightning.twins.scene
import bflightning.twins.se2
import bfref
import bfref.canon
import bfref.cfg
import bfref.coupling
import bfref.flow
import bfref.prior
import bfref.refine
import bfref.sampler
import bfref.scene
import bfref.se2

MODULES = ["se2", "canon", "prior", "flow", "coupling", "cfg", "sampler", "scene", "refine"]
IGNORED = {"rng", "generator"}
TORCH_ONLY_KEYWORDS = {"dtype", "device"}
#: torch-only keywords of one twin: ``sampler.plan(canonicalize=False)`` plans the world-frame
#: baselines (bflightning.twins.frames), which bfref, the spec of the canonical method, does not
#: define
TWIN_ONLY_KEYWORDS = {("sampler", "plan"): {"canonicalize"}}
RENAMED = {
    ("sampler", "plan"): {"scene": "scenes"},
    # refinement is batched over tasks too: (B, K, N, 2) trajectories and a list of B scenes
    ("refine", "refine"): {"scene": "scenes"},
    ("refine", "refine_cost"): {"scene": "scenes"},
}
NO_TWIN = {
    ("scene", "Scene2D"): "the scene is plain geometry: torch twins take a bfref Scene2D itself "
    "(bflightning.twins.scene re-exports it); its geometry methods are twinned "
    "below as functions, its io (to_dict/from_dict/save/load) and "
    "transformed() are NumPy data handling, not maths the planner runs",
}
SCENE_METHODS = [
    "signed_distance",
    "signed_distance_and_gradient",
    "term_distances_and_gradients",
    "occupied",
    "canonical_signed_distance",
    "canonical_occupancy",
    "canonical_sdf_gradient",
]
SCENE_METHODS_WITHOUT_TWIN = {"transformed", "to_dict", "from_dict", "save", "load"}


def _ref(module):
    return getattr(bfref, module)


def _twin(module):
    return getattr(bflightning.twins, module)


def _params(fn, *, drop_first=False):
    ps = list(inspect.signature(fn).parameters.values())
    if drop_first:
        ps = ps[1:]
    return [p for p in ps if p.name not in IGNORED]


def assert_same_signature(
    ref_fn, twin_fn, *, where, renamed=None, drop_self=False, drop_scene=False, allowed=()
):
    ref = _params(ref_fn, drop_first=drop_self)
    twin = _params(twin_fn, drop_first=drop_scene)
    extra = twin[len(ref) :]
    for p in extra:
        keyword_only = p.kind is inspect.Parameter.KEYWORD_ONLY
        assert p.name in TORCH_ONLY_KEYWORDS | set(allowed) and keyword_only, (
            f"{where}: extra twin parameter {p.name!r} is not an allowed torch-only keyword"
        )
    twin = twin[: len(ref)]
    renamed = renamed or {}
    assert [renamed.get(p.name, p.name) for p in ref] == [p.name for p in twin], where
    for r, t in zip(ref, twin, strict=True):
        assert r.kind == t.kind, f"{where}: parameter {r.name!r} kind {r.kind} vs {t.kind}"
        assert r.default == t.default, (
            f"{where}: default of {r.name!r} {r.default!r} vs {t.default!r}"
        )


def public_names():
    for module in MODULES:
        for name in _ref(module).__all__:
            yield module, name


@pytest.mark.parametrize("module,name", list(public_names()))
def test_twin_exists_with_same_signature(module, name):
    ref = getattr(_ref(module), name)
    if (module, name) in NO_TWIN:
        assert NO_TWIN[(module, name)]
        return
    assert name in _twin(module).__all__, (
        f"bflightning.twins.{module} lacks a twin of bfref.{module}.{name}"
    )
    twin = getattr(_twin(module), name)
    where = f"{module}.{name}"
    if inspect.isclass(ref) and hasattr(ref, "_fields"):  # NamedTuple: same fields
        assert twin._fields == ref._fields, where
    elif inspect.isclass(ref):
        members = [
            m for m, _ in inspect.getmembers(ref) if not m.startswith("_") or m == "__matmul__"
        ]
        for m in members:
            r, t = inspect.getattr_static(ref, m), inspect.getattr_static(twin, m, None)
            assert t is not None, f"{where}.{m} has no twin"
            if isinstance(r, property) or not callable(getattr(ref, m)):
                continue
            is_method = not isinstance(r, (classmethod, staticmethod))
            assert_same_signature(
                getattr(ref, m),
                getattr(twin, m),
                where=f"{where}.{m}",
                drop_self=is_method,
                drop_scene=is_method,
            )
        fields = getattr(ref, "__dataclass_fields__", {})
        assert list(getattr(twin, "__dataclass_fields__", {})) == list(fields), where
    elif callable(ref):
        assert_same_signature(ref, twin, where=where, renamed=RENAMED.get((module, name)),
                              allowed=TWIN_ONLY_KEYWORDS.get((module, name), ()))
    else:  # a constant
        assert twin == ref, where


@pytest.mark.parametrize("method", SCENE_METHODS)
def test_scene_methods_twinned_as_functions(method):
    ref = getattr(bfref.scene.Scene2D, method)
    twin = getattr(bflightning.twins.scene, method)
    assert_same_signature(ref, twin, where=f"Scene2D.{method}", drop_self=True, drop_scene=True)
    assert list(inspect.signature(twin).parameters)[0] == "scene"


def test_every_scene_method_is_accounted_for():
    public = {m for m in vars(bfref.scene.Scene2D) if not m.startswith("_")}
    assert public == set(SCENE_METHODS) | SCENE_METHODS_WITHOUT_TWIN


def test_renames_and_extras_are_really_used():
    # the allowance lists must not drift into dead entries that would hide a real mismatch
    plan = inspect.signature(bflightning.twins.sampler.plan).parameters
    assert "scenes" in plan and "scene" not in plan and "dtype" in plan
    for fn in (bflightning.twins.refine.refine, bflightning.twins.refine.refine_cost):
        assert list(inspect.signature(fn).parameters)[:2] == ["trajectories", "scenes"]
    assert "dtype" in inspect.signature(bflightning.twins.prior.bridge_gamma).parameters
    sample_bridge = bflightning.twins.prior.sample_bridge
    assert list(inspect.signature(sample_bridge).parameters)[4] == "generator"


def test_the_walker_catches_a_mismatch():
    def ref(a, b, *, c=1):
        pass

    def swapped(b, a, *, c=1):
        pass

    def other_default(a, b, *, c=2):
        pass

    def extra(a, b, *, c=1, scale=3):
        pass

    for bad in (swapped, other_default, extra):
        with pytest.raises(AssertionError):
            assert_same_signature(ref, bad, where="probe")


#: bfref modules without a twin file, with the reason
SPEC_WITHOUT_TWIN_FILE = {
    "__init__": "the package face",
    "fields": "closed-form reference fields for the sampler tests; the twins take any torch field",
    "metrics": "evaluation scores run in NumPy on planned trajectories (bfref.metrics itself)",
    "testing": "hypothesis strategies and random motions for tests",
}
#: twin files without a spec module: frames (the fixed world frame of the baselines)
TWIN_WITHOUT_SPEC = {"__init__", "frames"}


def test_twins_mirror_bfref_file_for_file():
    twins = Path(bflightning.twins.__file__).parent
    spec = Path(bfref.__file__).parent
    twin_stems = {p.stem for p in twins.glob("*.py")}
    spec_stems = {p.stem for p in spec.glob("*.py")}
    assert twin_stems - TWIN_WITHOUT_SPEC == spec_stems - set(SPEC_WITHOUT_TWIN_FILE)
    for stem in sorted(twin_stems - {"__init__"}):
        doc = ast.get_docstring(ast.parse((twins / f"{stem}.py").read_text())) or ""
        if stem in TWIN_WITHOUT_SPEC:
            assert "Mirrors no bfref module" in doc, stem
        else:
            assert f"Mirrors bfref.{stem}." in doc, f"twins/{stem}.py lacks its Mirrors line"
