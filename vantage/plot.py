"""A picture of a plan: segments and viewpoints from two sides, and the verified coverage.

One PNG for a person to judge a plan at a glance. matplotlib is imported inside `render_plan`
(Agg backend) so that importing this module, and `vantage --help`, stay fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from common.mesh import InspectionMesh
    from core.pipeline import PlanRun

__all__ = ["render_plan"]

#: Output resolution and size: 1600 × 900 px.
_DPI = 150
_SIZE_IN = (1600 / _DPI, 900 / _DPI)

#: Arrow length as a share of the part's largest extent (the real stand-off would dwarf it).
_ARROW_SHARE = 0.25

#: Plans with at most this many viewpoints get their order numbers written at the arrows.
_MAX_LABELLED = 80

#: Covered verification points drawn at most (a fixed-seed subsample keeps rendering quick).
_MAX_COVERED_DRAWN = 8000

#: The two viewing directions (elevation, azimuth in degrees): the second is the first's opposite.
_VIEWS = ((28.0, -60.0), (-28.0, 120.0))

#: A point or viewpoint counts as facing the viewer when its normal's component toward the
#: viewer exceeds this; slightly negative, so points seen edge-on appear in both views.
_FACING = -0.1

#: Screen height-to-width ratio of the scene above which the panels go in three columns.
_TALL = 0.6

_COVERED = "#c8c8c8"
_UNCOVERED = "#d62728"


def render_plan(
    run: PlanRun, mesh: InspectionMesh, path: str | Path, *, title: str | None = None
) -> Path:
    """Write a PNG of ``run`` on ``mesh`` to ``path`` and return the path.

    Panels: the planning sample coloured by segment with every viewpoint as an arrow to its
    focal point and the traversal path, seen from two opposite sides (points facing away from
    the viewer are left out, so each side reads clearly); then the verified coverage with the
    plan's metrics. Axes are in millimetres.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    plan = run.plan
    vps = plan.viewpoints
    scale = 1e3  # metres → millimetres

    directions = np.array([v.direction for v in vps], dtype=float).reshape(-1, 3)
    positions = np.array([v.position for v in vps], dtype=float).reshape(-1, 3)
    focus = np.array([v.focus_distance for v in vps], dtype=float)
    order = np.array([v.order for v in vps], dtype=np.int64)
    focal = positions + directions * focus[:, None]
    arrow_len = _ARROW_SHARE * float(np.max(mesh.extents))
    tails = focal - directions * arrow_len

    points = np.asarray(run.sample.points, dtype=float)
    normals = np.asarray(run.sample.normals, dtype=float)
    labels = np.asarray(run.view_of_point, dtype=np.int64)
    colours = _segment_colours(points, labels, len(vps))

    lo, hi = _limits(np.vstack([mesh.vertices, tails, focal]))

    fig = plt.figure(figsize=_SIZE_IN, dpi=_DPI)
    view_cells, cov_cell, text_cell = _layout(fig, lo, hi)
    fig.suptitle(
        title or f"{plan.part.name} — camera {plan.camera.name} — {len(vps)} viewpoints",
        fontsize=12,
    )

    for col, (elev, azim) in enumerate(_VIEWS):
        ax: Any = fig.add_subplot(view_cells[col], projection="3d", computed_zorder=False)
        eye = _eye(elev, azim)
        _setup_axes(ax, lo, hi, scale, elev, azim)
        front = normals @ eye > _FACING
        ax.scatter(
            *(points[front] * scale).T, c=colours[labels[front]], s=4, linewidths=0, alpha=1.0
        )
        _draw_viewpoints(ax, tails, directions, order, eye, arrow_len, scale)
        side = "front" if col == 0 else "back (opposite side)"
        _panel_title(fig, view_cells[col], f"segments and viewpoints — {side}")

    _draw_coverage(fig, cov_cell, run, lo, hi, scale)
    _draw_metrics(fig, text_cell, run)

    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def _draw_coverage(
    fig: Any,
    cell: Any,
    run: PlanRun,
    lo: np.ndarray,
    hi: np.ndarray,
    scale: float,
) -> None:
    """The verification points from the front: covered grey (a subsample), uncovered red, the
    uncovered on the far side as red rings; each point faces as its nearest sample point."""
    cov = run.coverage
    ax = fig.add_subplot(cell, projection="3d", computed_zorder=False)
    elev, azim = _VIEWS[0]
    eye = _eye(elev, azim)
    _setup_axes(ax, lo, hi, scale, elev, azim)
    vpoints = np.asarray(cov.points, dtype=float)
    covered = np.asarray(cov.covered, dtype=bool)
    _, nearest = cKDTree(np.asarray(run.sample.points, dtype=float)).query(vpoints)
    vfront = np.asarray(run.sample.normals, dtype=float)[nearest] @ eye > _FACING
    shown = np.flatnonzero(covered & vfront)
    if len(shown) > _MAX_COVERED_DRAWN:
        rng = np.random.default_rng(0)
        shown = np.sort(rng.choice(shown, _MAX_COVERED_DRAWN, replace=False))
    ax.scatter(*(vpoints[shown] * scale).T, c=_COVERED, s=2, linewidths=0)
    back_miss = ~covered & ~vfront
    front_miss = ~covered & vfront
    ax.scatter(
        *(vpoints[back_miss] * scale).T, facecolors="none", edgecolors=_UNCOVERED, s=10, lw=0.5
    )
    ax.scatter(*(vpoints[front_miss] * scale).T, c=_UNCOVERED, s=10, linewidths=0)
    _panel_title(fig, cell, "verified coverage — front")


def _draw_metrics(fig: Any, cell: Any, run: PlanRun) -> None:
    """The plan's metrics as text, with the legend of the coverage panel."""
    from matplotlib.lines import Line2D

    text_ax = fig.add_subplot(cell)
    text_ax.axis("off")
    text_ax.text(
        0.04, 0.98, _metrics_text(run), va="top", ha="left", family="monospace", fontsize=8
    )
    text_ax.legend(
        handles=[
            Line2D([], [], ls="", marker="o", ms=4, color=_COVERED, label="covered"),
            Line2D([], [], ls="", marker="o", ms=4, color=_UNCOVERED, label="uncovered"),
            Line2D(
                [],
                [],
                ls="",
                marker="o",
                ms=4,
                mfc="none",
                mec=_UNCOVERED,
                label="uncovered, far side",
            ),
        ],
        loc="upper right",
        fontsize=7,
        frameon=False,
    )


def _segment_colours(points: np.ndarray, labels: np.ndarray, k: int) -> np.ndarray:
    """An RGBA colour per segment, touching segments different (greedy graph colouring).

    Colours come from tab10 and Dark2 (18 hues that all read on white), each segment taking
    the least used colour its neighbours leave free; segments are visited in a fixed-seed
    shuffle so colours do not band along the part.
    """
    from matplotlib import colormaps

    palette = np.array([*colormaps["tab10"].colors, *colormaps["Dark2"].colors])
    k = max(k, int(labels.max()) + 1 if len(labels) else 0)
    if k == 0:
        return np.zeros((0, 4))
    adjacent: list[set[int]] = [set() for _ in range(k)]
    if len(points) > 1:
        tree = cKDTree(points)
        gap = np.median(tree.query(points, k=2)[0][:, 1])
        pairs = tree.query_pairs(2.0 * gap, output_type="ndarray")
        a, b = labels[pairs[:, 0]], labels[pairs[:, 1]]
        for i, j in {(int(x), int(y)) for x, y in zip(a, b, strict=True) if x != y}:
            adjacent[i].add(j)
            adjacent[j].add(i)
    colour = np.full(k, -1, dtype=np.int64)
    uses = np.zeros(len(palette), dtype=np.int64)
    for seg in np.random.default_rng(0).permutation(k):
        used = {int(colour[n]) for n in adjacent[seg]}
        free = [c for c in range(len(palette)) if c not in used] or list(range(len(palette)))
        colour[seg] = min(free, key=lambda c: (uses[c], c))
        uses[colour[seg]] += 1
    rgba = np.ones((k, 4))
    rgba[:, :3] = palette[colour]
    return rgba


def _layout(fig: Any, lo: np.ndarray, hi: np.ndarray) -> tuple[list[Any], Any, Any]:
    """Cells for the two views, the coverage view and the metrics, shaped to the part.

    A part that looks tall on screen gets three tall columns; a flat or wide one a 2 × 2 grid,
    so the 3D boxes fill their cells either way.
    """
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    elev, azim = np.radians(_VIEWS[0])
    right = np.array([-np.sin(azim), np.cos(azim), 0.0])
    up = np.array([-np.sin(elev) * np.cos(azim), -np.sin(elev) * np.sin(azim), np.cos(elev)])
    tall = np.ptp(corners @ up) > _TALL * np.ptp(corners @ right)
    if tall:
        grid = fig.add_gridspec(
            2,
            3,
            width_ratios=(1.1, 1.1, 1),
            height_ratios=(3.3, 1),
            left=0.0,
            right=0.97,
            bottom=0.0,
            top=0.93,
            wspace=0.0,
            hspace=0.0,
        )
        return [grid[:, 0], grid[:, 1]], grid[0, 2], grid[1, 2]
    grid = fig.add_gridspec(
        2, 2, left=0.0, right=0.97, bottom=0.0, top=0.93, wspace=0.0, hspace=0.02
    )
    return [grid[0, 0], grid[0, 1]], grid[1, 0], grid[1, 1]


def _panel_title(fig: Any, cell: Any, text: str) -> None:
    """A panel's title at the top left of its grid cell (a 3D axes' own title floats)."""
    box = cell.get_position(fig)
    fig.text(box.x0 + 0.01, box.y1 - 0.005, text, fontsize=9, va="top", ha="left")


def _limits(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners of a box around ``xyz`` with a small margin."""
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    pad = 0.03 * float(np.max(hi - lo))
    return lo - pad, hi + pad


def _eye(elev_deg: float, azim_deg: float) -> np.ndarray:
    """Unit vector from the scene toward the viewer of a 3D axes at (elev, azim)."""
    e, a = np.radians(elev_deg), np.radians(azim_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _setup_axes(
    ax: Any, lo: np.ndarray, hi: np.ndarray, scale: float, elev: float, azim: float
) -> None:
    """Orthographic view, equal aspect, limits in mm, small ticks and axis labels."""
    from matplotlib.ticker import MaxNLocator

    ax.set_proj_type("ortho")
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlim(lo[0] * scale, hi[0] * scale)
    ax.set_ylim(lo[1] * scale, hi[1] * scale)
    ax.set_zlim(lo[2] * scale, hi[2] * scale)
    ax.set_box_aspect(tuple(np.maximum(hi - lo, 1e-3 * np.max(hi - lo))), zoom=0.92)
    ax.tick_params(labelsize=6, pad=0)
    ax.set_facecolor("none")  # so a neighbouring panel's overhanging tick labels stay visible
    span = (hi - lo) / np.max(hi - lo)
    for axis, share in zip((ax.xaxis, ax.yaxis, ax.zaxis), span, strict=True):
        bins = int(np.clip(round(6 * share), 2, 6))  # ticks about equally far apart
        axis.set_major_locator(MaxNLocator(nbins=bins, steps=(1, 2, 2.5, 5, 10)))
    for name in ("x", "y", "z"):
        getattr(ax, f"set_{name}label")(f"{name} (mm)", fontsize=7, labelpad=-4)


def _draw_viewpoints(
    ax: Any,
    tails: np.ndarray,
    directions: np.ndarray,
    order: np.ndarray,
    eye: np.ndarray,
    arrow_len: float,
    scale: float,
) -> None:
    """Arrows toward the focal points, the traversal path through their tails, order labels.

    Viewpoints looking at the side away from the viewer are drawn faint and unlabelled.
    """
    if len(tails) == 0:
        return
    path = tails[np.argsort(order, kind="stable")] * scale
    ax.plot(*path.T, color="0.35", lw=0.6, alpha=0.8)
    front = -(directions @ eye) > _FACING
    vec = directions * arrow_len * scale
    for mask, colour, alpha in ((~front, "0.55", 0.5), (front, "black", 1.0)):
        if mask.any():
            ax.quiver(
                *(tails[mask] * scale).T,
                *vec[mask].T,
                color=colour,
                alpha=alpha,
                lw=0.7,
                arrow_length_ratio=0.2,
            )
    if len(tails) <= _MAX_LABELLED:
        # just beyond the tail, so the number sits off the arrow's line
        at = (tails - directions * 0.12 * arrow_len) * scale
        for i in np.flatnonzero(front):
            x, y, z = at[i]
            ax.text(x, y, z, str(order[i]), fontsize=5.5, color="black", ha="center", va="center")


def _metrics_text(run: PlanRun) -> str:
    """The plan's headline metrics, one per line."""
    m = run.plan.metrics
    return "\n".join(
        [
            f"viewpoints       {m.viewpoints}",
            f"planar patches   {m.planar_patches}",
            f"coverage         {100 * m.coverage:.2f} %",
            f"uncovered        {m.uncovered_mm2:.2f} mm²",
            f"CV               {m.constraint_violation:.4f}",
            f"PE               {m.packing_efficiency:.3f}",
        ]
    )
