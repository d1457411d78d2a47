"""PNG figures of scenes and trajectories (matplotlib, Agg backend; imported only when drawing)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cli.atomic import atomic_output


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
    import matplotlib  # optional heavy dependency: loaded only when drawing

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional heavy dependency: loaded only when drawing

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
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as f:  # a full disk leaves the previous picture
        fig.savefig(f, format=path.suffix.lstrip(".").lower() or "png")
    plt.close(fig)
    return path


def draw_scene_tasks(path, scene, starts, goals, trajectories, *, title: str = "") -> Path:
    """Draw a scene with its tasks' expert trajectories ``(T, K, N, 2)``, one colour per task,
    starts as circles and goals as stars (world frame)."""
    import matplotlib  # optional heavy dependency: loaded only when drawing

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional heavy dependency: loaded only when drawing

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
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as f:  # a full disk leaves the previous picture
        fig.savefig(f, format=path.suffix.lstrip(".").lower() or "png")
    plt.close(fig)
    return path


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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional heavy dependency: loaded only when drawing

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
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as f:  # a full disk leaves the previous picture
        fig.savefig(f, format=path.suffix.lstrip(".").lower() or "png")
    plt.close(fig)
    return path
