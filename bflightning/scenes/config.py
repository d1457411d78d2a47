"""Generator configs: a YAML mapping merged over a robot's defaults and checked, one-line errors.

A config is plain data (``yaml.safe_load``, no tags executed; a key written twice in one mapping
is refused, aliases are allowed and checked like any value). Every allowed key has a default in
the robot's ``DEFAULT_CONFIG``; :func:`merge_config` rejects unknown keys and returns the full
config in the defaults' key order (so its JSON, and the manifest written from it, is the same
for every way of writing the YAML). :func:`check_fields` then checks every value against the
robot's schema (type, finiteness, range) before any work; its errors read ``FIELD: problem``,
and :func:`read_yaml`'s callers prefix the file (``FILE: FIELD: problem``).
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
import reprlib
import stat
from dataclasses import dataclass
from pathlib import Path

import yaml

__all__ = ["merge_config", "read_text", "read_parsed", "read_yaml", "check_integer", "check_number",
           "Int", "Num", "Bool", "Name", "Choice", "NumList", "Optional", "check_fields", "show",
           "MAX_CONFIG_BYTES", "DuplicateKeyError", "load_yaml_data", "MAX_JSON_BYTES",
           "MAX_JSON_DEPTH", "read_json", "json_depth"]

#: largest generator config read (bytes): the shipped ones are under 1 KiB
MAX_CONFIG_BYTES = 1 << 20
#: largest JSON input read (scene files, manifests), bytes: the medium tier's manifest is 100 KB
MAX_JSON_BYTES = 64 << 20
#: deepest JSON input read: a scene is 3 deep, a manifest 4
MAX_JSON_DEPTH = 32

_short = reprlib.Repr()
_short.maxstring = 40
_short.maxother = 40
_short.maxlist = 4
_short.maxdict = 4
_short.maxlevel = 2


def show(value) -> str:
    """A short repr of ``value`` for an error message (long or nested values are cut)."""
    return _short.repr(value)


def _kind(value) -> str:
    return {bool: "a boolean", str: "a string", list: "a list", dict: "a mapping",
            type(None): "null", int: "an integer", float: "a number"}.get(
        type(value), type(value).__name__)


def _cut(name: str, n: int = 60) -> str:
    return name if len(name) <= n else name[: n - 3] + "..."


def _got(value) -> str:
    return "null" if value is None else f"{_kind(value)} {show(value)}"


class _Spec:
    """One field's type and domain; ``check(value)`` returns a problem (str) or None."""

    def check(self, value):  # pragma: no cover - overridden
        raise NotImplementedError


@dataclass(frozen=True)
class Int(_Spec):
    """An integer (not a boolean) in ``[lo, hi]``."""

    lo: int
    hi: int

    def check(self, value):
        if isinstance(value, bool) or not isinstance(value, int):
            return f"must be an integer in [{self.lo}, {self.hi}], got {_got(value)}"
        if not self.lo <= value <= self.hi:
            return f"must be an integer in [{self.lo}, {self.hi}], got {show(value)}"
        return None


@dataclass(frozen=True)
class Num(_Spec):
    """A finite number (int or float, not a boolean) in ``[lo, hi]`` (``(lo, hi]`` with
    ``lo_open``)."""

    lo: float
    hi: float
    lo_open: bool = False

    def describe(self) -> str:
        return f"a finite number in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]"

    def check(self, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            hint = ""
            if isinstance(value, str) and re.fullmatch(r"[-+]?\d+[eE][-+]?\d+", value.strip()):
                hint = " (YAML reads 1e-3 as text: write 1.0e-3)"
            return f"must be {self.describe()}, got {_got(value)}{hint}"
        if isinstance(value, float) and not math.isfinite(value):
            return f"must be {self.describe()}, got {value}"
        # an int is compared as it is (a 400-digit one has no float)
        if value < self.lo or (self.lo_open and value == self.lo) or value > self.hi:
            shown = f"{value:g}" if isinstance(value, float) else show(value)
            return f"must be {self.describe()}, got {shown}"
        return None


@dataclass(frozen=True)
class Bool(_Spec):
    """``true`` or ``false``."""

    def check(self, value):
        if not isinstance(value, bool):
            return f"must be true or false, got {_got(value)}"
        return None


@dataclass(frozen=True)
class Name(_Spec):
    """A dataset name: one path component of letters, digits, ``.``, ``_``, ``-`` (not starting
    with ``.``), at most 100 characters, so ``data/<name>`` stays inside ``data/``."""

    def check(self, value):
        if not isinstance(value, str):
            return f"must be a string, got {_got(value)}"
        if not re.fullmatch(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}", value):
            return (f"must be one folder name (letters, digits, '.', '_', '-', not starting with "
                    f"'.', at most 100 characters), got {show(value)}")
        return None


@dataclass(frozen=True)
class Choice(_Spec):
    """One of ``choices`` (strings)."""

    choices: tuple

    def check(self, value):
        if not (isinstance(value, str) and value in self.choices):
            return f"must be one of {', '.join(map(repr, self.choices))}, got {show(value)}"
        return None


@dataclass(frozen=True)
class NumList(_Spec):
    """A list of ``min_len`` to ``max_len`` numbers, each as ``item`` (:class:`Num`)."""

    item: Num
    min_len: int
    max_len: int

    def check(self, value):
        what = f"a list of {self.min_len} to {self.max_len} numbers"
        if not isinstance(value, list):
            return f"must be {what}, got {_got(value)}"
        if not self.min_len <= len(value) <= self.max_len:
            return f"must be {what}, got {len(value)}"
        for i, v in enumerate(value):
            problem = self.item.check(v)
            if problem:
                return f"item {i} {problem}"
        return None


@dataclass(frozen=True)
class Optional(_Spec):
    """``null`` or ``spec``."""

    spec: _Spec

    def check(self, value):
        if value is None:
            return None
        problem = self.spec.check(value)
        return f"{problem} (or null)" if problem else None


def check_fields(schema: dict, cfg: dict, where: str = "") -> None:
    """Check every value of a merged config against ``schema`` (the defaults' shape, each leaf a
    spec: :class:`Int`, :class:`Num`, ...; a nested dict a section, a callable a custom check
    returning a problem or None). Raises a one-line ``ValueError`` ``FIELD: problem`` for the
    first field (in the schema's order) that is wrong."""
    for key, spec in schema.items():
        name = f"{where}.{key}" if where else key
        value = cfg[key]
        if isinstance(spec, dict):
            check_fields(spec, value, name)
            continue
        problem = spec.check(value) if isinstance(spec, _Spec) else spec(value)
        if problem:
            raise ValueError(f"{name}: {problem}")


def merge_config(defaults: dict, given: dict, where: str = "") -> dict:
    """``given`` merged over ``defaults``, recursively, in the defaults' key order.

    Parameters
    ----------
    defaults : dict, every allowed key with its default (nested dicts are sections)
    given : dict, the keys a config file sets
    where : str, dotted name of the section (for error messages)

    Returns
    -------
    dict, a deep copy; raises a one-line ``ValueError`` naming an unknown key or a section that
    is not a mapping
    """
    if not isinstance(given, dict):
        raise ValueError(f"{where or 'config'}: must be a mapping, got {_got(given)}")
    prefix = f"{where}." if where else ""
    odd = [k for k in given if not isinstance(k, str)]
    if odd:
        raise ValueError(f"{prefix}{show(odd[0])}: config keys are names, got {_kind(odd[0])}")
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise ValueError(
            f"{prefix}{_cut(unknown[0])}: unknown config key "
            f"(allowed: {', '.join(sorted(defaults))})"
        )
    out = {}
    for key, default in defaults.items():
        if key not in given:
            out[key] = copy.deepcopy(default)
        elif isinstance(default, dict):
            out[key] = merge_config(default, given[key], f"{where}.{key}" if where else key)
        else:
            out[key] = copy.deepcopy(given[key])
    return out


def check_integer(name: str, value, lo: int) -> None:
    """One-line ``ValueError`` unless ``value`` is an int (not a bool) ``>= lo``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ValueError(f"{name}: must be an integer >= {lo}, got {show(value)}")


def check_number(name: str, value, lo: float, *, strict: bool) -> None:
    """One-line ``ValueError`` unless ``value`` is a finite number ``> lo`` (``strict``) or
    ``>= lo``."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    ok = ok and (isinstance(value, int) or math.isfinite(value))
    ok = ok and (value > lo if strict else value >= lo)
    if not ok:
        raise ValueError(
            f"{name}: must be a finite number {'>' if strict else '>='} {lo:g}, got {show(value)}"
        )


def read_text(path, what: str, max_bytes: int | None = None) -> str:
    """A text file's contents, or a one-line ``ValueError`` naming ``what`` and the path.

    Only a regular file is read: a directory, a FIFO, a socket or a device is refused before it
    is opened (a FIFO would block forever), and so is a file over ``max_bytes``.

    Parameters
    ----------
    path : str or Path
    what : str, what the file is for the message (e.g. ``"config file"``)
    max_bytes : int or None, the largest size read

    Returns
    -------
    str
    """
    path = Path(path)
    try:
        st = os.stat(path)
        if stat.S_ISDIR(st.st_mode):
            raise ValueError(f"{what} {path} is a directory")
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{what} {path} is not a regular file (a FIFO, socket or device)")
        if max_bytes is not None and st.st_size > max_bytes:
            raise ValueError(f"{what} {path} is {st.st_size:,} bytes, over the limit of "
                             f"{max_bytes:,} bytes")
        with open(path, "rb") as fh:
            raw = fh.read() if max_bytes is None else fh.read(max_bytes + 1)
        if max_bytes is not None and len(raw) > max_bytes:
            raise ValueError(f"{what} {path} is over the limit of {max_bytes:,} bytes")
        return raw.decode("utf-8")
    except (FileNotFoundError, NotADirectoryError):
        raise ValueError(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise ValueError(f"{what} {path} is a directory") from None
    except UnicodeDecodeError:
        raise ValueError(f"{what} {path} is not UTF-8 text") from None
    except OSError as exc:
        raise ValueError(f"{what} {path} cannot be read: {exc.strerror}") from None


def read_parsed(path, what: str, kind: str, parse, errors, detail, max_bytes: int | None = None):
    """``parse`` of a text file's contents, or a one-line ``ValueError`` naming ``what``, the
    path and the parser's complaint.

    Parameters
    ----------
    path : str or Path
    what : str, what the file is (e.g. ``"dataset manifest"``)
    kind : str, the format's name for the message (e.g. ``"JSON"``)
    parse : callable(str) -> object, e.g. ``json.loads`` or ``yaml.safe_load``
    errors : exception type(s) ``parse`` raises for bad input
    detail : callable(exception) -> str, the one-line complaint
    max_bytes : int or None, the largest file read (:func:`read_text`)

    Returns
    -------
    object, what ``parse`` returned
    """
    text = read_text(path, what, max_bytes)
    try:
        return parse(text)
    except errors as exc:
        raise ValueError(f"{what} {path} is not valid {kind}: {detail(exc)}") from None
    except RecursionError:
        raise ValueError(f"{what} {path} is nested too deeply to be read") from None


class DuplicateKeyError(yaml.YAMLError):
    """A key written twice in one YAML mapping (:func:`load_yaml_data`)."""

    def __init__(self, field: str, first: int, again: int):
        super().__init__(f"{field}: duplicate key (line {first}, again line {again})")
        self.field = field


_MERGE = "tag:yaml.org,2002:merge"


def _refuse_duplicates(node, where: str, seen: set) -> None:
    """Raise :class:`DuplicateKeyError` for the first mapping of the composed ``node`` tree that
    writes one key twice (``<<`` merge keys may be overridden, as YAML allows)."""
    if id(node) in seen:  # an alias: its anchor was walked already (also ends a cycle)
        return
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        first: dict = {}
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE:
                _refuse_duplicates(value_node, where, seen)
                continue
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
            name = f"{where}.{key}" if where and key is not None else (key or where or "?")
            if key is not None:
                line = key_node.start_mark.line + 1
                if (key_node.tag, key) in first:
                    raise DuplicateKeyError(name, first[(key_node.tag, key)], line)
                first[(key_node.tag, key)] = line
            _refuse_duplicates(value_node, name, seen)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _refuse_duplicates(item, f"{where}[{i}]", seen)


def load_yaml_data(text: str):
    """``yaml.safe_load(text)`` that refuses a key written twice in one mapping (PyYAML keeps
    the last one silently) with :class:`DuplicateKeyError`."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _refuse_duplicates(node, "", set())
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _yaml_detail(exc) -> str:
    return str(exc).splitlines()[0]


def read_yaml(path) -> dict:
    """Read a YAML file as data (:func:`load_yaml_data`: ``yaml.safe_load``, duplicate keys
    refused); one-line errors for a missing, odd, oversized (over :data:`MAX_CONFIG_BYTES`) or
    bad file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict, ``{}`` for an empty file
    """
    text = read_text(path, "config file", MAX_CONFIG_BYTES)
    try:
        given = load_yaml_data(text)
    except DuplicateKeyError as exc:
        raise ValueError(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"config file {path} is not valid YAML: {_yaml_detail(exc)}") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ValueError(f"config file {path} is not valid YAML: {show(str(exc))}") from None
    except RecursionError:
        raise ValueError(f"config file {path} is nested too deeply to be read") from None
    return given or {}


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_JSON_BRACKET = re.compile(r"[\[\]{}]")


def json_depth(text: str, limit: int) -> int:
    """The bracket nesting depth of JSON ``text`` (strings skipped), counted up to ``limit + 1``
    (so a crafted file is never walked further than needed)."""
    depth = best = 0
    for m in _JSON_BRACKET.finditer(_JSON_STRING.sub('""', text)):
        if m.group() in "[{":
            depth += 1
            if depth > best:
                best = depth
                if best > limit:
                    return best
        else:
            depth -= 1
    return best


def _unique_keys(pairs):
    out = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {show(key)}")
        out[key] = value
    return out


def read_json(path, what: str, *, max_bytes: int = MAX_JSON_BYTES,
              max_depth: int = MAX_JSON_DEPTH):
    """A JSON file's value, or a one-line ``ValueError`` naming ``what`` and the path: only a
    regular file of at most ``max_bytes`` (:func:`read_text`), nested at most ``max_depth``
    deep, with no key written twice in one object.

    Parameters
    ----------
    path : str or Path
    what : str, what the file is (e.g. ``"scene file"``)
    max_bytes, max_depth : int, the limits (defaults :data:`MAX_JSON_BYTES`,
        :data:`MAX_JSON_DEPTH`)

    Returns
    -------
    object, the parsed value (``NaN`` and ``Infinity`` parse as floats; the caller checks)
    """
    text = read_text(path, what, max_bytes)
    if json_depth(text, max_depth) > max_depth:
        raise ValueError(f"{what} {path} is nested deeper than {max_depth} levels")
    try:
        return json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"{what} {path} is not valid JSON: {exc.msg} (line {exc.lineno})"
        ) from None
    except ValueError as exc:  # a duplicate key (_unique_keys)
        raise ValueError(f"{what} {path}: {exc}") from None
    except RecursionError:
        raise ValueError(f"{what} {path} is nested too deeply to be read") from None
