"""Shared click parameter types."""

from __future__ import annotations

import click


class Point(click.ParamType):
    """A 2D point written ``x,y``."""

    name = "x,y"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        try:
            parts = [float(v) for v in str(value).split(",")]
        except ValueError:
            self.fail(f"{value!r} is not a point x,y", param, ctx)
        if len(parts) != 2:
            self.fail(f"{value!r} is not a point x,y (needs two numbers)", param, ctx)
        return tuple(parts)


class IntList(click.ParamType):
    """A comma-separated list of integers, e.g. ``2,3,5``."""

    name = "n[,n...]"

    def convert(self, value, param, ctx):
        if isinstance(value, (list, tuple)):
            return list(value)
        try:
            return [int(v) for v in str(value).split(",") if v]
        except ValueError:
            self.fail(f"{value!r} is not a comma-separated list of integers", param, ctx)


POINT = Point()
INT_LIST = IntList()
