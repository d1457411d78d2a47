"""PNG figures of scenes and trajectories (matplotlib, Agg backend; imported only when drawing)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cli.atomic import atomic_output


def _pyplot():
    """matplotlib's pyplot on the Agg backend (no display)."""
    import matplotlib  # optional heavy dependency: loaded only when drawing

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional heavy dependency: loaded only when drawing

    return plt


def _save(plt, fig, path) -> Path:
    """Lay out ``fig``, write it to ``path`` atomically (a full disk leaves the previous
    picture; the format is the suffix's, PNG by default) and close it."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as f:
        fig.savefig(f, format=path.suffix.lstrip(".").lower() or "png")
    plt.close(fig)
    return path


def _axes(ax, scene):
    import matplotlib.patches as mpatches  # optional heavy dependency: loaded only when drawing

    cx, cy, hw, hh, ang = scene.workspace
    ws = mpatches.Rectangle((-hw, -hh), 2 * hw, 2 * hh, fill=False, lw=1.5, ec="k")
    _place(ax, ws, cx, cy, ang)
    for x, y, r in scene.circles:
        ax.add_patch(mpatches.Circle((x, y), r, color="0.35"))
    for x, y, w, h, a in scene.boxes:
        _place(ax, mpatches.Rectangle((-w, -h), 2 * w, 2 * h, color="0.35"), x, y, a)
    ax.set_aspect("equal")
    r = np.hypot(hw, hh)
    ax.set_xlim(cx - r * 1.02, cx + r * 1.02)
    ax.set_ylim(cy - r * 1.02, cy + r * 1.02)


def _place(ax, patch, x, y, angle):
    # optional heavy dependency: loaded only when drawing
    import matplotlib.transforms as mtransforms

    patch.set_transform(mtransforms.Affine2D().rotate(angle).translate(x, y) + ax.transData)
    ax.add_patch(patch)


def draw_plan(path, scene, trajectories, valid, start, goal, *, title: str = "") -> Path:
    """Draw candidates ``(K, N, 2)`` on the scene: valid in colour, invalid in black."""
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    _axes(ax, scene)
    for x, ok in zip(trajectories, valid, strict=True):
        if ok:
            ax.plot(x[:, 0], x[:, 1], color="#e8a500", lw=1.0, alpha=0.9, zorder=3)
        else:
            ax.plot(x[:, 0], x[:, 1], color="k", lw=0.6, alpha=0.5, zorder=2)
    ax.plot(*start, "o", color="tab:green", ms=7, zorder=4, label="start")
    ax.plot(*goal, "*", color="tab:red", ms=11, zorder=4, label="goal")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title, fontsize=8)
    return _save(plt, fig, path)


def draw_scene_tasks(path, scene, starts, goals, trajectories, *, title: str = "") -> Path:
    """Draw a scene with its tasks' expert trajectories ``(T, K, N, 2)``, one colour per task,
    starts as circles and goals as stars (world frame)."""
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    _axes(ax, scene)
    colours = plt.get_cmap("tab10")
    for t, (s, g, xs) in enumerate(zip(starts, goals, trajectories, strict=True)):
        col = colours(t % 10)
        for x in xs:
            ax.plot(x[:, 0], x[:, 1], color=col, lw=0.7, alpha=0.7, zorder=3)
        ax.plot(*s, "o", color=col, mec="k", ms=6, zorder=4)
        ax.plot(*g, "*", color=col, mec="k", ms=10, zorder=4)
    ax.set_title(title, fontsize=8)
    return _save(plt, fig, path)


def draw_flow_steps(path, fs, *, margin: float = 0.01) -> Path:
    """The paper's Fig. 3 for one task: the flow's state after each Euler step in the world frame
    (top row) and in the task's canonical frame (bottom row); valid final candidates in colour,
    invalid ones in grey.

    Parameters
    ----------
    path : PNG file to write
    fs : :class:`bflightning.evaluation.figure.FlowSteps`
        (:func:`bflightning.evaluation.figure.flow_steps`)
    margin : float, obstacles are drawn where the signed distance is below it
    """
    plt = _pyplot()

    S = len(fs.world) - 1
    valid = fs.valid
    fig, axes = plt.subplots(2, S + 1, figsize=(2.2 * (S + 1), 4.6), dpi=110, squeeze=False)
    rows = (
        (fs.world, fs.sdf_world, fs.extent_world, fs.ends_world),
        (fs.canon, fs.sdf_canon, fs.extent_canon, fs.ends_canon),
    )
    for row, (states, sdf, ext, ends) in enumerate(rows):
        for k in range(S + 1):
            ax = axes[row, k]
            ax.imshow(
                sdf < margin,
                origin="lower",
                extent=ext,
                cmap="Greys",
                vmin=0,
                vmax=1.6,
                interpolation="nearest",
            )
            for x, ok in zip(states[k], valid, strict=True):
                ax.plot(
                    x[:, 0],
                    x[:, 1],
                    color="#e8a500" if ok else "0.45",
                    lw=0.7 if ok else 0.4,
                    alpha=0.9 if ok else 0.5,
                    zorder=3 if ok else 2,
                )
            ax.plot(*ends[0], "o", color="tab:green", ms=4, zorder=4)
            ax.plot(*ends[1], "*", color="tab:red", ms=6, zorder=4)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_aspect("equal")
            ax.set_xlim(ext[0], ext[1])
            ax.set_ylim(ext[2], ext[3])
            if row == 0:
                ax.set_title(f"t = {k / S:.2f}", fontsize=8)
        axes[row, 0].set_ylabel("world frame" if row == 0 else "canonical frame", fontsize=8)
    fig.suptitle(
        f"{fs.name}: {S} Euler steps, {int(valid.sum())}/{len(valid)} valid (orange)",
        fontsize=9,
    )
    return _save(plt, fig, path)


def plot_learning_curve(rows, path, *, x: str = "train_cpu_s"):
    """Draw valid rate, success rate and collision intensity against ``x`` (a CSV column:
    ``train_cpu_s`` (default), ``train_wall_s``, ``global_step`` or ``samples``), one line per
    split and step count; written atomically to ``path`` (PNG).

    Parameters
    ----------
    rows : list of dict, the curve's rows
        (:func:`bflightning.evaluation.learning_curve.read_curve` of its CSV)
    path : PNG file

    Returns
    -------
    pathlib.Path
    """
    if x not in ("train_cpu_s", "train_wall_s", "global_step", "samples"):
        raise ValueError(f"x must be a time, step or samples column, got {x!r}")
    scale, label = {"train_cpu_s": (1 / 60, "training CPU minutes (instrument excluded)"),
                    "train_wall_s": (1 / 60, "training wall minutes (instrument excluded)"),
                    "global_step": (1, "optimiser steps"),
                    "samples": (1e-6, "trajectory samples seen (millions)")}[x]
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), dpi=100)
    keys = sorted({(r["split"], r["steps"]) for r in rows})
    for split, s in keys:
        sel = [r for r in rows if r["split"] == split and r["steps"] == s]
        xs = np.array([r[x] for r in sel], dtype=np.float64) * scale
        style = "-" if split == "train" else "--"
        for ax, key in zip(axes, ("valid_rate", "success_rate", "collision_intensity"),
                           strict=True):
            pct = 1.0 if key == "collision_intensity" else 100.0  # CI is in percent already
            ax.plot(xs, [pct * r[key] for r in sel], style, marker="o", ms=3,
                    label=f"{split} scenes, {s} steps")
    for ax, title in zip(axes, ("valid rate (%)", "success rate (%)", "collision intensity (%)"),
                         strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    if rows:
        last = rows[-1]
        sizes = ", ".join(f"{sp} {n}" for sp, n in sorted({(r["split"], r["tasks"]) for r in rows
                                                            if r["point"] == last["point"]}))
        fig.suptitle(f"learning curve: step {last['global_step']}, {last['samples']:,} samples; "
                     f"tasks {sizes} x {last['candidates']} candidates; "
                     f"instrument {last['instrument_cpu_s']:.0f} CPU s", fontsize=9)
    return _save(plt, fig, path)
