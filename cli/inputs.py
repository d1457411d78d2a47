"""Scene files read as inputs: regular files only, bounded size and depth, no duplicate keys,
numbers where numbers go, a bounded obstacle count; one-line errors naming the option and file.

The JSON itself is read by :func:`bflightning.scenes.config.read_json` (the dataset manifests'
reader too); this module adds what a scene must hold before its class sees it.
"""

from __future__ import annotations

from bflightning.scenes.config import read_json, show
from cli.limits import MAX_JSON_BYTES, MAX_JSON_DEPTH, MAX_OBSTACLES_2D, MAX_OBSTACLES_ARM

__all__ = ["read_json_input", "load_scene_2d", "load_tabletop_scene"]


def _is_number(v) -> bool:
    """An int or float, not a boolean, that converts to a float (a 400-digit int does not)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        float(v)
    except OverflowError:
        return False
    return True


def read_json_input(path, option: str):
    """The JSON value of the file ``path`` given as ``option`` (:func:`read_json` with the CLI's
    limits :data:`cli.limits.MAX_JSON_BYTES` and :data:`cli.limits.MAX_JSON_DEPTH`)."""
    return read_json(path, option, max_bytes=MAX_JSON_BYTES, max_depth=MAX_JSON_DEPTH)


def _rows(d: dict, key: str, width: int, where: str) -> int:
    rows = d.get(key, [])
    if not isinstance(rows, list):
        raise ValueError(f"{where}: '{key}' must be a list of [{width} numbers] rows, got "
                         f"{show(rows)}")
    for i, row in enumerate(rows):
        if not (isinstance(row, list) and len(row) == width and all(map(_is_number, row))):
            raise ValueError(f"{where}: {key}[{i}] must be {width} numbers, got {show(row)}")
    return len(rows)


def load_scene_2d(path, option: str = "--scene"):
    """A :class:`bfref.scene.Scene2D` from a 2D scene file: a JSON object with ``circles``
    (rows ``[cx, cy, r]``), ``boxes`` (rows ``[cx, cy, half_w, half_h, angle]``) and optionally
    ``workspace`` (5 numbers), at most :data:`cli.limits.MAX_OBSTACLES_2D` obstacles; booleans
    and strings are refused where numbers go."""
    from bfref.scene import Scene2D  # NumPy; the commands that draw scenes import it anyway

    d = read_json_input(path, option)
    where = f"{option} {path}"
    if not isinstance(d, dict):
        raise ValueError(f"{where}: a scene file holds a JSON object, got "
                         f"{type(d).__name__}")
    unknown = sorted(set(d) - {"circles", "boxes", "workspace"})
    if unknown:
        raise ValueError(f"{where}: unknown scene keys: {unknown}")
    n = _rows(d, "circles", 3, where) + _rows(d, "boxes", 5, where)
    if n > MAX_OBSTACLES_2D:
        raise ValueError(f"{where}: {n} obstacles, over the limit of {MAX_OBSTACLES_2D}")
    ws = d.get("workspace")
    if ws is not None and not (isinstance(ws, list) and len(ws) == 5 and all(map(_is_number, ws))):
        raise ValueError(f"{where}: 'workspace' must be 5 numbers, got {show(ws)}")
    try:
        return Scene2D.from_dict(d)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def load_tabletop_scene(path, option: str = "--scene"):
    """A :class:`bflightning.franka.scene.TabletopScene` from a tabletop scene file: a JSON
    object whose ``obstacles`` are rows of 7 numbers (at most
    :data:`cli.limits.MAX_OBSTACLES_ARM`), every other value a number or a list of numbers."""
    from bflightning.franka.scene import TabletopScene  # the arm's module, only for an arm scene

    d = read_json_input(path, option)
    where = f"{option} {path}"
    if not isinstance(d, dict):
        raise ValueError(f"{where}: a tabletop scene is a JSON object, got {type(d).__name__}")
    if "obstacles" not in d:
        raise ValueError(f"{where}: not a tabletop scene (missing key 'obstacles')")
    n = _rows(d, "obstacles", 7, where)
    if n > MAX_OBSTACLES_ARM:
        raise ValueError(f"{where}: {n} obstacles, over the limit of {MAX_OBSTACLES_ARM}")
    for key, value in d.items():
        if key == "obstacles":
            continue
        ok = _is_number(value) or (isinstance(value, list) and all(map(_is_number, value)))
        if not ok:
            raise ValueError(f"{where}: '{key}' must be a number (or a list of numbers), got "
                             f"{show(value)}")
    try:
        return TabletopScene.from_dict(d)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{where}: not a tabletop scene ({exc})") from None
