"""A picture of a plan: segments and viewpoints from three sides, an unrolled map of every
view, the verified coverage and the method's own metrics.

One PNG for a person to judge a plan at a glance, for any number of viewpoints. matplotlib is
imported inside the functions (Agg backend) so that importing this module, and
`vantage --help`, stay fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from common.mesh import InspectionMesh
    from core.pipeline import PlanRun

__all__ = [
    "REGION_COLOURS",
    "metrics_text",
    "plan_figure",
    "render_plan",
    "segment_colours",
    "segment_neighbours",
]

#: Output resolution and size: 1800 × 1100 px.
_DPI = 150
_SIZE_IN = (1800 / _DPI, 1100 / _DPI)

#: Arrow length as a share of the part's largest extent (the real stand-off would dwarf it).
_ARROW_SHARE = 0.25

#: Above this many viewpoints the arrows are thinned (and shortened) and every view is shown
#: as a dot on the surface instead, so the picture does not turn into a hairball.
_MAX_ARROWS = 100

#: Arrows drawn at most once thinned, evenly spread over the visiting order.
_THINNED_ARROWS = 48

#: Plans with at most this many viewpoints get their order numbers written at the arrows.
_MAX_LABELLED = 80

#: Points drawn at most per panel (a fixed-seed subsample keeps rendering quick).
_MAX_DRAWN = 12000

#: The three 3D views (elevation, azimuth in degrees): front and back both from above.
_FRONT = (28.0, -60.0)
_BACK = (28.0, 120.0)
_BELOW = (-35.0, -60.0)

#: A point or viewpoint counts as facing the viewer when its normal's component toward the
#: viewer exceeds this; slightly negative, so points seen edge-on appear in both views.
_FACING = -0.1

#: The cut-away panel is shown when at least this share of the sample faces the part's
#: centre (inner walls such as bores); otherwise the part is seen from below.
_MIN_INSIDE = 0.1

#: One saturated colour per region (the legend's), apart from the pale segment colours.
REGION_COLOURS = {
    "top": "#d62728",
    "bottom": "#1f77b4",
    "front": "#9467bd",
    "back": "#8c564b",
    "left": "#2ca02c",
    "right": "#ff7f0e",
}
_OTHER_REGION = "#000000"

_COVERED = "#c8c8c8"
_UNCOVERED = "#d62728"


def render_plan(
    run: PlanRun, mesh: InspectionMesh, path: str | Path, *, title: str | None = None
) -> Path:
    """Write a PNG of ``run`` on ``mesh`` to ``path`` and return the path."""
    import matplotlib.pyplot as plt

    path = Path(path)
    fig = plan_figure(run, mesh, title=title)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def plan_figure(run: PlanRun, mesh: InspectionMesh, *, title: str | None = None) -> Any:
    """The plan's matplotlib figure (Agg): three 3D views, the unrolled map, the coverage and
    the metrics with the legend. Axes are in millimetres; the caller closes the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plan = run.plan
    geo = _Geometry.of(run, mesh)
    fig = plt.figure(figsize=_SIZE_IN, dpi=_DPI)
    grid = fig.add_gridspec(
        2, 3, left=0.0, right=0.99, bottom=0.02, top=0.93, wspace=0.02, hspace=0.06
    )
    fig.suptitle(
        title
        or f"{plan.part.name} — camera {plan.camera.name} — {plan.settings.method} "
        f"method — {len(plan.viewpoints)} viewpoints",
        fontsize=12,
    )
    _draw_side(fig, grid[0, 0], geo, _FRONT, "front, from above")
    _draw_side(fig, grid[0, 1], geo, _BACK, "back, from above")
    inward = np.einsum("ij,ij->i", geo.normals, geo.points - geo.centre) < 0.0
    if inward.mean() >= _MIN_INSIDE:
        keep = _cut_mask(geo, _FRONT)
        _draw_side(fig, grid[0, 2], geo, _FRONT, "cut-away: near half removed", keep=keep)
    else:
        _draw_side(fig, grid[0, 2], geo, _BELOW, "from below")
    _draw_unrolled(fig, grid[1, 0], geo)
    _draw_coverage(fig, grid[1, 1], run, geo)
    _draw_metrics(fig, grid[1, 2], run, geo)
    return fig


class _Geometry:
    """The arrays every panel draws, in millimetres."""

    def __init__(self, run: PlanRun, mesh: InspectionMesh) -> None:
        vps = run.plan.viewpoints
        self.directions = np.array([v.direction for v in vps], dtype=float).reshape(-1, 3)
        positions = np.array([v.position for v in vps], dtype=float).reshape(-1, 3) * 1e3
        focus = np.array([v.focus_distance for v in vps], dtype=float) * 1e3
        self.order = np.array([v.order for v in vps], dtype=np.int64)
        self.regions = [v.region for v in vps]
        self.focal = positions + self.directions * focus[:, None]
        extent = float(np.max(mesh.extents)) * 1e3
        share = _ARROW_SHARE if len(vps) <= _MAX_ARROWS else _ARROW_SHARE / 2
        self.arrow_mm = share * extent
        self.tails = self.focal - self.directions * self.arrow_mm
        self.points = np.asarray(run.sample.points, dtype=float) * 1e3
        self.normals = np.asarray(run.sample.normals, dtype=float)
        self.labels = np.asarray(run.view_of_point, dtype=np.int64)
        self.colours = segment_colours(self.points, self.labels, len(vps))
        self.centre = np.asarray(mesh.vertices, dtype=float).mean(axis=0) * 1e3
        self.lo, self.hi = _limits(np.vstack([np.asarray(mesh.vertices) * 1e3, self.tails]))
        self.drawn = _subsample(len(self.points), _MAX_DRAWN)

    @classmethod
    def of(cls, run: PlanRun, mesh: InspectionMesh) -> _Geometry:
        """The geometry of ``run`` on ``mesh``."""
        return cls(run, mesh)

    def region_colours(self) -> list[str]:
        """Each viewpoint's region colour."""
        return [REGION_COLOURS.get(r, _OTHER_REGION) for r in self.regions]


def _draw_side(
    fig: Any,
    cell: Any,
    geo: _Geometry,
    view: tuple[float, float],
    label: str,
    *,
    keep: np.ndarray | None = None,
) -> None:
    """Segments and viewpoints from ``view``; ``keep`` restricts both (the cut-away)."""
    ax: Any = fig.add_subplot(cell, projection="3d", computed_zorder=False)
    eye = _eye(*view)
    _setup_axes(ax, geo.lo, geo.hi, *view)
    shown = np.zeros(len(geo.points), dtype=bool)
    shown[geo.drawn] = True
    shown &= geo.normals @ eye > _FACING
    if keep is not None:
        shown &= keep
    ax.scatter(*geo.points[shown].T, c=geo.colours[geo.labels[shown]], s=3, linewidths=0)
    views = np.ones(len(geo.focal), dtype=bool)
    if keep is not None:
        views = (geo.focal - geo.centre) @ eye <= 0.0
    _draw_viewpoints(ax, geo, eye, views)
    _panel_title(fig, cell, label)


def _cut_mask(geo: _Geometry, view: tuple[float, float]) -> np.ndarray:
    """Sample points behind the plane through the centre facing the viewer, that face the
    viewer: what a cut-away shows (the inside of bores and hollows)."""
    eye = _eye(*view)
    behind = (geo.points - geo.centre) @ eye <= 0.0
    return behind & (geo.normals @ eye > 0.2)


def _draw_viewpoints(ax: Any, geo: _Geometry, eye: np.ndarray, views: np.ndarray) -> None:
    """Viewpoints coloured by region: arrows toward the focal points (thinned above
    ``_MAX_ARROWS`` views, where every view is a dot on the surface), the visiting path
    between views on the viewer's side, and order numbers for small plans."""
    if not views.any():
        return
    colours = np.array(geo.region_colours(), dtype=object)
    front = (-(geo.directions @ eye) > _FACING) & views
    many = len(geo.focal) > _MAX_ARROWS
    if not many:  # above that the unrolled map carries the path
        _draw_path(ax, geo, front)
    if many:
        ax.scatter(*geo.focal[front].T, c=list(colours[front]), s=9, linewidths=0)
    arrows = front & _thinned(geo.order, _THINNED_ARROWS if many else len(geo.order))
    vec = geo.directions * geo.arrow_mm
    for i in np.flatnonzero(arrows):
        ax.quiver(*geo.tails[i], *vec[i], color=colours[i], lw=0.8, arrow_length_ratio=0.25)
    if len(geo.focal) <= _MAX_LABELLED:
        at = geo.tails - geo.directions * 0.12 * geo.arrow_mm
        for i in np.flatnonzero(front):
            ax.text(*at[i], str(geo.order[i]), fontsize=5.5, ha="center", va="center")


def _draw_path(ax: Any, geo: _Geometry, shown: np.ndarray) -> None:
    """The visiting order as a line through the arrow tails, broken wherever a step leaves
    the views shown (a line to the far side would cross the picture)."""
    seq = np.argsort(geo.order, kind="stable")
    xyz = geo.tails[seq].copy()
    xyz[~shown[seq]] = np.nan
    ax.plot(*xyz.T, color="0.3", lw=0.6, alpha=0.8)


def _draw_unrolled(fig: Any, cell: Any, geo: _Geometry) -> None:
    """Every view at once on a map unrolled about the vertical axis through the centre
    (azimuth × height): the surface grey, views by region; the marker says what a view looks
    at (outer walls, inner walls such as a bore, or a top or bottom face)."""
    ax = fig.add_subplot(cell)
    box = cell.get_position(fig)
    ax.set_position([box.x0 + 0.045, box.y0 + 0.05, box.width - 0.06, box.height - 0.1])
    pts = geo.points[geo.drawn]
    ax.scatter(
        _azimuth(pts - geo.centre), pts[:, 2], s=0.5, c="0.85", linewidths=0, rasterized=True
    )
    rel = geo.focal - geo.centre
    az = _azimuth(rel)
    colours = np.array(geo.region_colours(), dtype=object)
    _draw_unrolled_path(ax, np.column_stack([az, geo.focal[:, 2]]), geo, colours)
    for kind, (marker, filled) in _LOOKS.items():
        mask = _look_kind(geo.directions, rel) == kind
        if mask.any():
            face = list(colours[mask]) if filled else "none"
            ax.scatter(
                az[mask],
                geo.focal[mask, 2],
                s=14,
                marker=marker,
                c=face,
                edgecolors=list(colours[mask]),
                linewidths=0.8,
            )
    ax.set_xlim(-180, 180)
    ax.set_xticks(range(-180, 181, 60))
    ax.set_xlabel("azimuth about the vertical axis (deg)", fontsize=7)
    ax.set_ylabel("z (mm)", fontsize=7)
    ax.tick_params(labelsize=6)
    _panel_title(fig, cell, "unrolled: every view, path in visiting order")


def _draw_unrolled_path(ax: Any, xy: np.ndarray, geo: _Geometry, colours: np.ndarray) -> None:
    """The visiting path on the unrolled map: each step within a region in its colour; the
    jumps between regions, and steps across the map's seam, are left out."""
    from matplotlib.collections import LineCollection

    seq = np.argsort(geo.order, kind="stable")
    a, b = seq[:-1], seq[1:]
    regions = np.asarray(geo.regions, dtype=object)
    step = (regions[a] == regions[b]) & (np.abs(xy[a, 0] - xy[b, 0]) <= 180.0)
    alpha = 0.8 if len(seq) <= _MAX_ARROWS else 0.45
    lines = np.stack([xy[a[step]], xy[b[step]]], axis=1)
    ax.add_collection(LineCollection(lines, colors=list(colours[a[step]]), lw=0.6, alpha=alpha))


#: Marker and fill per kind of view on the unrolled map.
_LOOKS = {
    "outer wall": ("o", True),
    "inner wall": ("o", False),
    "top face": ("v", True),
    "bottom face": ("^", True),
}


def _look_kind(directions: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """What each view looks at: a top or bottom face (steep views), else an outer wall (the
    camera looks toward the axis) or an inner wall (it looks away from it)."""
    radial = rel[:, :2] / np.maximum(np.linalg.norm(rel[:, :2], axis=1, keepdims=True), 1e-9)
    inward = np.einsum("ij,ij->i", directions[:, :2], radial) < 0.0
    kind = np.where(inward, "outer wall", "inner wall").astype(object)
    kind[directions[:, 2] < -0.7] = "top face"
    kind[directions[:, 2] > 0.7] = "bottom face"
    return kind


def _draw_coverage(fig: Any, cell: Any, run: PlanRun, geo: _Geometry) -> None:
    """The verification points from the front: covered grey (a subsample), uncovered red, the
    uncovered on the far side as red rings; each point faces as its nearest sample point."""
    cov = run.coverage
    ax = fig.add_subplot(cell, projection="3d", computed_zorder=False)
    eye = _eye(*_FRONT)
    _setup_axes(ax, geo.lo, geo.hi, *_FRONT)
    vpoints = np.asarray(cov.points, dtype=float) * 1e3
    covered = np.asarray(cov.covered, dtype=bool)
    _, nearest = cKDTree(geo.points).query(vpoints)
    vfront = geo.normals[nearest] @ eye > _FACING
    shown = np.flatnonzero(covered & vfront)
    shown = shown[_subsample(len(shown), _MAX_DRAWN)]
    ax.scatter(*vpoints[shown].T, c=_COVERED, s=2, linewidths=0)
    back_miss, front_miss = ~covered & ~vfront, ~covered & vfront
    ax.scatter(*vpoints[back_miss].T, facecolors="none", edgecolors=_UNCOVERED, s=10, lw=0.5)
    ax.scatter(*vpoints[front_miss].T, c=_UNCOVERED, s=10, linewidths=0)
    _panel_title(fig, cell, "verified coverage — front")


def _draw_metrics(fig: Any, cell: Any, run: PlanRun, geo: _Geometry) -> None:
    """The method's metrics as text, and the legend: regions, view kinds, coverage."""
    text_ax = fig.add_subplot(cell)
    text_ax.axis("off")
    text_ax.text(
        0.02, 0.96, metrics_text(run), va="top", ha="left", family="monospace", fontsize=7.5
    )
    text_ax.legend(
        handles=_legend_handles(sorted(set(geo.regions), key=_region_rank)),
        loc="upper left",
        bbox_to_anchor=(0.63, 1.0),
        fontsize=6.5,
        frameon=False,
        title="legend",
        title_fontsize=8,
    )


def _region_rank(region: str) -> int:
    """The legend's order of regions: as in ``REGION_COLOURS``, unknown ones last."""
    names = list(REGION_COLOURS)
    return names.index(region) if region in names else len(names)


def _legend_handles(regions: list[str]) -> list[Any]:
    """Legend entries: one per region present, the view kinds, the path, the coverage."""
    from matplotlib.lines import Line2D

    def dot(label: str, **kw: Any) -> Any:
        return Line2D([], [], ls="", marker=kw.pop("marker", "o"), ms=5, label=label, **kw)

    handles = [dot(f"region {r}", color=REGION_COLOURS.get(r, _OTHER_REGION)) for r in regions]
    for kind, (marker, filled) in _LOOKS.items():
        handles.append(
            dot(f"view of {kind}", marker=marker, mec="0.2", mfc="0.2" if filled else "none")
        )
    handles.append(Line2D([], [], color="0.3", lw=0.8, label="visiting path"))
    handles.append(Line2D([], [], color="0.3", lw=0.8, alpha=0.5, label="  (map: within regions)"))
    handles.append(dot("segment (pale)", color="#aec7e8"))
    handles.append(dot("covered", color=_COVERED))
    handles.append(dot("uncovered", color=_UNCOVERED))
    handles.append(dot("uncovered, far side", mfc="none", mec=_UNCOVERED))
    return handles


#: What the cover method's two kinds of uncovered area mean, under its metrics.
_COVER_NOTES = (
    "blind: no camera at the",
    "  stand-off can see it",
    "left out: seeable, but",
    "  the plan did not cover it",
)


def metrics_text(run: PlanRun) -> str:
    """The plan's headline metrics, one per line: common ones, then the method's own."""
    plan = run.plan
    m = plan.metrics
    lines = [
        f"viewpoints       {m.viewpoints}",
        f"coverage         {100 * m.coverage:.2f} %",
        f"uncovered        {m.uncovered_mm2:.2f} mm²",
    ]
    if plan.settings.method == "cover":
        cam = plan.camera
        if plan.settings.footprint == "square":
            w, h = (1e3 * s for s in cam.footprint_m)
            footprint = f"square {w:.2f} × {h:.2f} mm"
        else:
            footprint = f"circle Ø {1e3 * cam.fov_diameter_m:.2f} mm"
        lines += [
            f"  blind          {m.blind_mm2 or 0.0:.2f} mm²",
            f"  left out       {m.unplanned_mm2 or 0.0:.2f} mm²",
            f"footprint        {footprint}",
            f"candidates       {m.candidates or 0}",
        ]
        notes = _COVER_NOTES
    else:
        lines += [
            f"planar patches   {m.planar_patches}",
            f"CV               {m.constraint_violation:.4f}",
            f"PE               {m.packing_efficiency:.3f}",
        ]
        notes = ()
    lines.append(f"regions          {len({v.region for v in plan.viewpoints})}")
    return "\n".join([*lines, "", *notes] if notes else lines)


def segment_colours(points: np.ndarray, labels: np.ndarray, k: int) -> np.ndarray:
    """An RGBA colour per segment, touching segments different (greedy graph colouring).

    Colours are tab20's ten pale hues, so the saturated region colours of the viewpoints
    stand out on them; each segment takes the least used colour its neighbours (segments
    with points among a point's eight nearest) leave free, visited in a fixed-seed shuffle
    so colours do not band along the part.
    """
    from matplotlib import colormaps

    palette = np.array(colormaps["tab20"].colors[1::2])
    k = max(k, int(labels.max()) + 1 if len(labels) else 0)
    if k == 0:
        return np.zeros((0, 4))
    adjacent = segment_neighbours(points, labels, k)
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


def segment_neighbours(points: np.ndarray, labels: np.ndarray, k: int) -> list[set[int]]:
    """For each of ``k`` segments, the segments it touches: those holding one of the eight
    nearest points, within three median spacings, of one of its points."""
    adjacent: list[set[int]] = [set() for _ in range(k)]
    if len(points) < 2:
        return adjacent
    tree = cKDTree(points)
    gap = float(np.median(tree.query(points, k=2)[0][:, 1]))
    dist, idx = tree.query(points, k=min(9, len(points)), distance_upper_bound=3.0 * gap)
    near = np.isfinite(dist)
    a = np.broadcast_to(labels[:, None], idx.shape)[near]
    b = labels[np.minimum(idx, len(points) - 1)][near]
    for i, j in set(zip(a.tolist(), b.tolist(), strict=True)):
        if i != j:
            adjacent[i].add(j)
            adjacent[j].add(i)
    return adjacent


def _thinned(order: np.ndarray, count: int) -> np.ndarray:
    """A mask of at most ``count`` views spread evenly over the visiting order."""
    keep = np.zeros(len(order), dtype=bool)
    if count >= len(order):
        keep[:] = True
        return keep
    ranks = np.argsort(np.argsort(order, kind="stable"), kind="stable")
    step = len(order) / max(count, 1)
    keep[np.isin(ranks, np.floor(np.arange(count) * step).astype(np.int64))] = True
    return keep


def _subsample(n: int, most: int) -> np.ndarray:
    """Indices of at most ``most`` of ``n`` items, a fixed-seed sorted choice."""
    if n <= most:
        return np.arange(n)
    return np.sort(np.random.default_rng(0).choice(n, most, replace=False))


def _azimuth(rel: np.ndarray) -> np.ndarray:
    """Azimuth (deg, −180 to 180) of offsets from the vertical axis, front (−y) at 0."""
    return np.degrees(np.arctan2(rel[:, 0], -rel[:, 1]))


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


def _setup_axes(ax: Any, lo: np.ndarray, hi: np.ndarray, elev: float, azim: float) -> None:
    """Orthographic view, equal aspect, limits in mm, small ticks and axis labels."""
    from matplotlib.ticker import MaxNLocator

    ax.set_proj_type("ortho")
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    size = hi - lo
    zoom = 0.8 if size[2] > np.max(size[:2]) else 1.0  # a tall box would leave its cell
    ax.set_box_aspect(tuple(np.maximum(size, 1e-3 * np.max(size))), zoom=zoom)
    ax.tick_params(labelsize=6, pad=0)
    ax.set_facecolor("none")  # so a neighbouring panel's overhanging tick labels stay visible
    span = (hi - lo) / np.max(hi - lo)
    for axis, share in zip((ax.xaxis, ax.yaxis, ax.zaxis), span, strict=True):
        bins = int(np.clip(round(6 * share), 2, 6))  # ticks about equally far apart
        axis.set_major_locator(MaxNLocator(nbins=bins, steps=(1, 2, 2.5, 5, 10)))
    for name in ("x", "y", "z"):
        getattr(ax, f"set_{name}label")(f"{name} (mm)", fontsize=7, labelpad=-4)
