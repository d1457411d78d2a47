"""Evaluation rows as a markdown table in the paper's layout."""

from __future__ import annotations

import numpy as np

__all__ = ["markdown_table"]


def _fmt(v, nd):
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def markdown_table(rows) -> str:
    """The rows as a markdown table in the paper's layout (method x steps; SR, VR, intensity,
    length, diversity, time), each rate followed by its 95% bootstrap interval."""
    head = (
        "| Method | Steps | Split | SR (%) [95% CI] | VR (%) [95% CI] | Intensity (%) [95% CI] | "
        "Avg length | Diversity | Time (s) | Tasks |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in rows:

        def rate(k, nd=1, r=r):
            lo, hi = r.get(f"{k}_ci", (float("nan"), float("nan")))
            return f"{_fmt(r[k], nd)} [{_fmt(lo, nd)}, {_fmt(hi, nd)}]"

        lines.append(
            f"| {r['method']} | {r['steps']} | {r['split']} | {rate('success_rate', 0)} | "
            f"{rate('valid_rate', 2)} | {rate('collision_intensity', 2)} | "
            f"{_fmt(r['path_length'], 4)} | {_fmt(r['diversity'], 4)} | {_fmt(r['time_s'], 4)} | "
            f"{r.get('tasks', '')} |"
        )
    return "\n".join(lines)
