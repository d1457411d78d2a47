"""Generator configs: a YAML mapping merged over a robot's defaults and checked, one-line errors.

A config is plain data (``yaml.safe_load``, no tags executed). Every allowed key has a default
in the robot's ``DEFAULT_CONFIG``; :func:`merge_config` rejects unknown keys and returns the
full config in the defaults' key order (so its JSON, and the manifest written from it, is the
same for every way of writing the YAML).
"""

from __future__ import annotations

import copy
from pathlib import Path

import yaml

__all__ = ["merge_config", "read_text", "read_parsed", "read_yaml", "check_integer", "check_number"]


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
        raise ValueError(f"config {where or 'root'} must be a mapping, got {type(given).__name__}")
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        prefix = f"{where}." if where else ""
        raise ValueError(
            f"unknown config key {prefix}{unknown[0]} (allowed: {', '.join(sorted(defaults))})"
        )
    out = {}
    for key, default in defaults.items():
        if key not in given:
            out[key] = copy.deepcopy(default)
        elif isinstance(default, dict):
            out[key] = merge_config(default, given[key], f"{where}.{key}" if where else key)
        else:
            out[key] = given[key]
    return out


def check_integer(name: str, value, lo: int) -> None:
    """One-line ``ValueError`` unless ``value`` is an int (not a bool) ``>= lo``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ValueError(f"config {name} must be an integer >= {lo}, got {value!r}")


def check_number(name: str, value, lo: float, *, strict: bool) -> None:
    """One-line ``ValueError`` unless ``value`` is a number ``> lo`` (``strict``) or ``>= lo``."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    ok = ok and (value > lo if strict else value >= lo)
    if not ok:
        raise ValueError(
            f"config {name} must be a number {'>' if strict else '>='} {lo:g}, got {value!r}"
        )


def read_text(path, what: str) -> str:
    """A text file's contents, or a one-line ``ValueError`` naming ``what`` and the path.

    Parameters
    ----------
    path : str or Path
    what : str, what the file is for the message (e.g. ``"config file"``)

    Returns
    -------
    str
    """
    path = Path(path)
    try:
        return path.read_text()
    except (FileNotFoundError, NotADirectoryError):
        raise ValueError(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise ValueError(f"{what} {path} is a directory") from None
    except UnicodeDecodeError:
        raise ValueError(f"{what} {path} is not UTF-8 text") from None
    except OSError as exc:
        raise ValueError(f"{what} {path} cannot be read: {exc.strerror}") from None


def read_parsed(path, what: str, kind: str, parse, errors, detail):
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

    Returns
    -------
    object, what ``parse`` returned
    """
    text = read_text(path, what)
    try:
        return parse(text)
    except errors as exc:
        raise ValueError(f"{what} {path} is not valid {kind}: {detail(exc)}") from None


def read_yaml(path) -> dict:
    """Read a YAML file as data (``yaml.safe_load``); one-line errors for a missing or bad file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict, ``{}`` for an empty file
    """
    given = read_parsed(
        path,
        "config file",
        "YAML",
        yaml.safe_load,
        yaml.YAMLError,
        lambda exc: str(exc).splitlines()[0],
    )
    return given or {}
