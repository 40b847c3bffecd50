"""Pictures people look at: view grids of a cloud coloured by affordance scores, depth-image grids
(what the 2D backbone sees), heatmaps of metric tables, and the corruption gallery.

Renders go through ``geal.render`` (Gaussian splatting with ``geal_splat``); drawing is matplotlib
with the Agg backend. PNGs are written atomically (a temporary file in the same folder, then
``os.replace``).

Colours: scores use a heat colour on grey — a point with score 0 is light grey, higher scores blend
towards matplotlib's ``YlOrRd`` colour of that score. Views are shaded by depth (nearer is brighter)
and composited over a white page.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from geal.atomic import atomic_save

GREY = 0.78  # colour of a score-0 point
SCORE_CMAP = "YlOrRd"
PICTURE_SIZE = 224  # pixels per view in pictures (GEAL's own renders are 112)
GALLERY_VIEW = "right front"
ADDED_COLOR = (0.12, 0.42, 0.85)  # points added by add_global / add_local in the gallery
GALLERY_MAX_SIGMA = 0.012  # pictures of corrupted clouds: isolated outliers stay dots, not blobs


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path) -> Path:
    """Save a matplotlib figure as PNG atomically and close it.

    Args:
        fig: matplotlib Figure.
        path: destination ``.png`` file (its folder is created).

    Returns:
        The path written.
    """
    plt = _pyplot()
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"picture path must end in .png, got {path}")
    try:
        atomic_save(path, lambda tmp: fig.savefig(tmp, format="png", dpi=fig.dpi))
    finally:
        plt.close(fig)
    return path


def score_colors(scores: np.ndarray) -> np.ndarray:
    """Per-point colours: grey at score 0, blending into the heat colour map as the score rises.

    Args:
        scores: float array [N] in [0, 1].

    Returns:
        float32 array [N, 3] in [0, 1].
    """
    import matplotlib

    s = np.clip(np.asarray(scores, dtype=np.float64), 0, 1)[:, None]
    heat = matplotlib.colormaps[SCORE_CMAP](0.3 + 0.7 * s[:, 0])[:, :3]
    blend = np.sqrt(s)  # lift low scores so small affordance regions stay visible
    return ((1 - blend) * GREY + blend * heat).astype(np.float32)


def shaded_views(points: np.ndarray, colors: np.ndarray, image_size: int = PICTURE_SIZE, views=None,
                 normalize: bool = True, max_sigma: Optional[float] = None, background: float = 1.0) -> np.ndarray:
    """Render coloured points and shade them by depth for display.

    Args:
        points: float array [N, 3].
        colors: float array [N, 3] in [0, 1].
        image_size: pixels per view side.
        views: indices into the 12 views of ``geal.render.VIEWS`` (default all).
        normalize, max_sigma: passed to ``geal.render.render_views``.
        background: grey level of the page behind the object.

    Returns:
        float32 array [V, S, S, 3] in [0, 1].
    """
    import torch

    from geal import render

    pts = torch.as_tensor(np.asarray(points, dtype=np.float32))[None]
    col = torch.as_tensor(np.asarray(colors, dtype=np.float32))[None]
    rgb, depth, alpha = render.render_views(pts, col, normalize=normalize, max_sigma=max_sigma,
                                            image_size=image_size, views=views)
    rgb, depth, alpha = rgb[0].permute(0, 2, 3, 1).numpy(), depth[0].numpy(), alpha[0].numpy()
    covered = alpha > 0.05
    images = []
    for v in range(rgb.shape[0]):
        d = depth[v]
        if covered[v].any():
            lo, hi = d[covered[v]].min(), d[covered[v]].max()
            near = 1 - np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1)  # 1 at the nearest surface
        else:
            near = np.ones_like(d)
        shade = 0.55 + 0.45 * near
        # rgb is already composited over black (premultiplied by alpha): put it over the page.
        image = rgb[v] * shade[..., None] + (1 - alpha[v][..., None]) * background
        images.append(np.clip(image, 0, 1))
    return np.stack(images).astype(np.float32)


def view_grid(images: np.ndarray, names: Sequence[str], path, title: Optional[str] = None, columns: int = 6,
              colorbar: Optional[str] = None) -> Path:
    """Draw V images in a grid with their view names and save it as PNG.

    Args:
        images: float array [V, H, W, 3] in [0, 1].
        names: V captions.
        path: destination PNG.
        title: figure title.
        columns: images per row.
        colorbar: label of a score colour bar to add (heat on grey), or None.

    Returns:
        The path written.
    """
    plt = _pyplot()
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[-1] != 3 or len(names) != images.shape[0]:
        raise ValueError(f"images must be [V, H, W, 3] with one name each, got {images.shape} and {len(names)} names")
    count = images.shape[0]
    columns = min(columns, count)
    rows = int(np.ceil(count / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(2.1 * columns, 2.25 * rows + (0.4 if title else 0)), dpi=100,
                             squeeze=False)
    for index, ax in enumerate(axes.flat):
        ax.axis("off")
        if index < count:
            ax.imshow(images[index], interpolation="bilinear")
            ax.set_title(names[index], fontsize=9)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0, 0.93 if colorbar else 1, 1))
    if colorbar:  # after tight_layout, which cannot place a free-standing colour-bar axis
        _score_colorbar(fig, colorbar)
    return save_figure(fig, path)


def _score_colorbar(fig, label: str):
    import matplotlib
    from matplotlib.colors import ListedColormap

    cmap = ListedColormap(score_colors(np.linspace(0, 1, 256)))
    ax = fig.add_axes([0.945, 0.15, 0.015, 0.7])
    fig.colorbar(matplotlib.cm.ScalarMappable(norm=matplotlib.colors.Normalize(0, 1), cmap=cmap), cax=ax,
                 label=label)


def draw_score_views(points: np.ndarray, scores: Optional[np.ndarray], path, title: Optional[str] = None,
                     image_size: int = PICTURE_SIZE, label: str = "score") -> Path:
    """The 12 views of a cloud coloured by per-point scores (grey when ``scores`` is None).

    Args:
        points: float array [N, 3] (any scale; normalised like GEAL's renders).
        scores: float array [N] in [0, 1], or None.
        path: destination PNG.
        title: figure title.
        image_size: pixels per view.
        label: colour-bar label.

    Returns:
        The path written.
    """
    from geal import render

    points = np.asarray(points, dtype=np.float32)
    if scores is None:
        colors = np.full((len(points), 3), GREY, dtype=np.float32)
    else:
        scores = np.asarray(scores, dtype=np.float32).reshape(-1)
        if scores.shape[0] != points.shape[0]:
            raise ValueError(f"scores has {scores.shape[0]} values but the cloud has {points.shape[0]} points")
        if not np.isfinite(scores).all() or scores.min() < 0 or scores.max() > 1:
            raise ValueError("scores must be finite values in [0, 1]")
        colors = score_colors(scores)
    images = shaded_views(points, colors, image_size=image_size)
    return view_grid(images, render.VIEW_NAMES, path, title=title, colorbar=None if scores is None else label)


def draw_depth_views(points: np.ndarray, path, title: Optional[str] = None) -> Path:
    """The 2D backbone's input: the 12 viridis expected-depth images of GEAL (112², ImageNet
    normalisation undone for display).

    Args:
        points: float array [N, 3].
        path: destination PNG.
        title: figure title.

    Returns:
        The path written.
    """
    import torch

    from geal import render

    images = render.render_depth_images(torch.as_tensor(np.asarray(points, dtype=np.float32))[None])[0]
    mean = torch.tensor(render.IMAGENET_MEAN)[:, None, None]
    std = torch.tensor(render.IMAGENET_STD)[:, None, None]
    rgb = (images * std + mean).clamp(0, 1).permute(0, 2, 3, 1).numpy()
    return view_grid(rgb, render.VIEW_NAMES, path, title=title)


# Colour ranges of the metric columns of geal's tables: percentages and fractions on their own scales.
METRIC_RANGES = {"AUC %": (0.0, 100.0), "aIoU %": (0.0, 100.0), "SIM": (0.0, 1.0), "MAE": (0.0, 1.0)}


def metric_column_ranges(column_labels: Sequence[str]):
    """Per-column colour ranges for a table whose columns are metrics of :data:`METRIC_RANGES` of
    different scales (AUC % next to SIM), else None (one scale fits the table)."""
    ranges = [METRIC_RANGES.get(label) for label in column_labels]
    if any(r is None for r in ranges) or len(set(ranges)) < 2:
        return None
    return ranges


def table_colors(table: np.ndarray, column_labels: Sequence[str], column_ranges="auto", cmap: str = "viridis",
                 colorbar_label: Optional[str] = None):
    """Cell colours of :func:`heatmap`: one colour scale for the table, or one per column range.

    Args:
        table: float array [R, C] (NaN = blank cell).
        column_labels: C labels (``"auto"`` ranges are looked up by label in :data:`METRIC_RANGES`).
        column_ranges: ``"auto"``, ``None`` or a (low, high) pair per column, as in :func:`heatmap`.
        cmap: matplotlib colour map.
        colorbar_label: label of the one colour bar of a one-scale table.

    Returns:
        (rgba [R, C, 4] with blank cells transparent white, each cell's position on its scale
        [R, C] in [0, 1] (NaN for blanks), [(Normalize, label) per colour bar]).
    """
    import matplotlib
    from matplotlib.colors import Normalize

    table = np.asarray(table, dtype=np.float64)
    if isinstance(column_ranges, str):
        if column_ranges != "auto":
            raise ValueError(f"column_ranges must be 'auto', None or one (low, high) per column, got {column_ranges!r}")
        column_ranges = metric_column_ranges(column_labels)
    if column_ranges is not None:
        column_ranges = [tuple(float(x) for x in r) for r in column_ranges]
        if len(column_ranges) != table.shape[1] or any(len(r) != 2 or not r[0] < r[1] for r in column_ranges):
            raise ValueError(f"column_ranges must hold one (low, high) with low < high per column "
                             f"({table.shape[1]} columns), got {column_ranges}")
    colour_map = matplotlib.colormaps[cmap]
    groups = []  # (norm, labels of its columns)
    if column_ranges is None:
        finite = table[np.isfinite(table)]
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        norms = [Normalize(lo, hi if hi > lo else lo + 1)] * table.shape[1]
        groups.append((norms[0], colorbar_label))
    else:
        norms, by_range = [], {}
        for label, r in zip(column_labels, column_ranges):
            norms.append(Normalize(*r))
            by_range.setdefault(r, []).append(label)
        groups = [(Normalize(*r), ", ".join(labels)) for r, labels in by_range.items()]
    scaled = np.stack([np.clip((table[:, j] - norms[j].vmin) / (norms[j].vmax - norms[j].vmin), 0, 1)
                       for j in range(table.shape[1])], axis=1)  # NaN stays NaN
    rgba = colour_map(np.nan_to_num(scaled, nan=0.0))
    rgba[~np.isfinite(table)] = (1.0, 1.0, 1.0, 0.0)  # blank cells
    return rgba, scaled, groups


def heatmap(values: np.ndarray, row_labels: Sequence[str], column_labels: Sequence[str], path,
            title: Optional[str] = None, value_format: str = "{:.2f}", cmap: str = "viridis",
            colorbar_label: Optional[str] = None, column_ranges="auto") -> Path:
    """A labelled heatmap of a table (e.g. a metric per corruption kind x level), values written in
    the cells; NaN or None cells are left blank.

    Columns on different scales (AUC % from 0 to 100 beside SIM and MAE from 0 to 1) get colour
    scales of their own, one colour bar per range, labelled with its columns; otherwise one colour
    scale spans the table's values.

    Args:
        values: float array [R, C].
        row_labels, column_labels: R and C labels.
        path: destination PNG.
        title: figure title.
        value_format: format of the numbers in the cells.
        cmap: matplotlib colour map.
        colorbar_label: label of the colour bar (one-scale tables).
        column_ranges: ``"auto"`` (per-column ranges when every column label is a metric of
            :data:`METRIC_RANGES` and their ranges differ), ``None`` (one scale), or a (low, high)
            pair per column.

    Returns:
        The path written.
    """
    import matplotlib

    plt = _pyplot()
    table = np.array([[np.nan if v is None else float(v) for v in row] for row in values], dtype=np.float64)
    if table.ndim != 2 or table.shape != (len(row_labels), len(column_labels)):
        raise ValueError(f"values must be [{len(row_labels)}, {len(column_labels)}] to match the labels, got {table.shape}")
    rgba, scaled, groups = table_colors(table, column_labels, column_ranges, cmap, colorbar_label)
    width = 1.0 + 0.9 * table.shape[1] + 0.9 * (len(groups) - 1)
    fig, ax = plt.subplots(figsize=(width, 1.0 + 0.45 * table.shape[0]), dpi=100)
    ax.imshow(rgba, aspect="auto")
    ax.set_xticks(range(table.shape[1]), labels=list(column_labels))
    ax.set_yticks(range(table.shape[0]), labels=list(row_labels))
    for i in range(table.shape[0]):
        for j in range(table.shape[1]):
            if np.isfinite(table[i, j]):
                ax.text(j, i, value_format.format(table[i, j]), ha="center", va="center", fontsize=8,
                        color="white" if scaled[i, j] < 0.5 else "black")
    from mpl_toolkits.axes_grid1 import make_axes_locatable

    divider = make_axes_locatable(ax)
    for index, (norm, label) in enumerate(groups):  # left to right in column order, room for each label
        bar_axis = divider.append_axes("right", size=0.15, pad=0.15 if index == 0 else 0.75)
        fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=matplotlib.colormaps[cmap]), cax=bar_axis,
                     label=label)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def corruption_curves(values: dict, path, levels: Sequence[int] = (1, 2, 3, 4, 5), intervals: Optional[dict] = None,
                      clean: Optional[float] = None, clean_interval: Optional[Sequence[float]] = None,
                      counts: Optional[dict] = None, metric_label: str = "aIoU %", title: Optional[str] = None,
                      value_range: Sequence[float] = (0.0, 100.0)) -> Path:
    """One small panel per corruption type: the metric against the level, with optional error bars
    (confidence intervals) and the clean score as a dashed reference line (its interval as a band).

    Args:
        values: corruption type -> one value per level (None: not evaluated).
        path: destination PNG.
        levels: the levels on the x axis.
        intervals: corruption type -> one (low, high) per level (None entries allowed), or None.
        clean: the metric on the uncorrupted set, or None.
        clean_interval: (low, high) of the clean metric, or None.
        counts: corruption type -> samples per level (shown in the panel title as their minimum), or None.
        metric_label: y-axis label.
        title: figure title.
        value_range: y-axis limits.

    Returns:
        The path written.
    """
    plt = _pyplot()
    kinds = list(values)
    if not kinds:
        raise ValueError("values: expected at least one corruption type")
    levels = list(levels)
    for kind in kinds:
        if len(values[kind]) != len(levels):
            raise ValueError(f"values[{kind!r}] has {len(values[kind])} entries, expected one per level ({len(levels)})")
        if intervals is not None and len(intervals.get(kind, ())) != len(levels):
            raise ValueError(f"intervals[{kind!r}]: expected one (low, high) per level ({len(levels)})")
    columns = min(4, len(kinds) + (1 if clean is not None else 0))
    rows = int(np.ceil((len(kinds) + (1 if clean is not None and len(kinds) % columns == 0 else 0)) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(2.7 * columns, 2.3 * rows + 0.5), dpi=100, squeeze=False,
                             sharey=True)
    for index, ax in enumerate(axes.flat):
        if index >= len(kinds):
            ax.axis("off")
            continue
        kind = kinds[index]
        y = np.array([np.nan if v is None else float(v) for v in values[kind]])
        if clean_interval is not None:
            ax.axhspan(float(clean_interval[0]), float(clean_interval[1]), color="0.85", zorder=0,
                       label="clean interval")
        if clean is not None:
            ax.axhline(float(clean), color="0.3", ls="--", lw=1, label="clean", zorder=1)
        if intervals is not None:
            bounds = np.array([(np.nan, np.nan) if b is None else (float(b[0]), float(b[1]))
                               for b in intervals[kind]])
            error = np.stack([y - bounds[:, 0], bounds[:, 1] - y])
            ax.errorbar(levels, y, yerr=np.where(np.isfinite(error), np.abs(error), 0), fmt="o-", capsize=3,
                        color="C0", label="corrupted", zorder=2)
        else:
            ax.plot(levels, y, "o-", color="C0", label="corrupted", zorder=2)
        name = kind if counts is None or kind not in counts else f"{kind} (n ≥ {min(counts[kind])})"
        ax.set_title(name, fontsize=9)
        ax.set_xticks(levels)
        ax.set_ylim(*value_range)
        ax.grid(alpha=0.3)
        if index % columns == 0:
            ax.set_ylabel(metric_label)
        if index >= len(kinds) - columns:
            ax.set_xlabel("level")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if len(kinds) < axes.size:  # the first empty panel holds the legend
        axes.flat[len(kinds)].legend(handles, labels, loc="center", fontsize=9, frameon=False)
    else:
        fig.legend(handles, labels, loc="lower right", fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def corruption_gallery(points: np.ndarray, scores: Optional[np.ndarray], path, seed: int = 0,
                       title: Optional[str] = None, view: str = GALLERY_VIEW, image_size: int = 160) -> Path:
    """One object under the 7 corruptions (rows) x 5 levels (columns), plus the clean cloud.

    Every corrupted cloud is drawn in the unit-sphere frame of the clean one (not re-normalised), so
    scaled, jittered, rotated, dropped and added points show where they really are; added points
    (score 0) are drawn in blue so that they stand out from the grey object.

    Args:
        points: float array [N, 3] (normalised to the unit sphere here).
        scores: float array [N] in [0, 1] coloured as heat on grey, or None.
        path: destination PNG.
        seed: corruption seed.
        title: figure title.
        view: one of ``geal.render.VIEW_NAMES``.
        image_size: pixels per cell.

    Returns:
        The path written.
    """
    from geal import corrupt, render

    plt = _pyplot()
    if view not in render.VIEW_NAMES:
        raise ValueError(f"view must be one of {', '.join(render.VIEW_NAMES)}, got {view!r}")
    view_index = render.VIEW_NAMES.index(view)
    points = corrupt.normalize_unit_sphere(np.asarray(points, dtype=np.float64)).astype(np.float32)
    scores = np.zeros(len(points), np.float32) if scores is None else np.asarray(scores, np.float32).reshape(-1)
    if scores.shape[0] != points.shape[0]:
        raise ValueError(f"scores has {scores.shape[0]} values but the cloud has {points.shape[0]} points")

    def cell(pts, sc, added=0):
        # Same frame for every cell: unit sphere -> radius 0.5, as GEAL's normalisation would give the clean cloud.
        colors = score_colors(sc)
        if added:
            colors[-added:] = ADDED_COLOR  # appended points (label 0) stand out from the grey object
        return shaded_views(pts * 0.5, colors, image_size=image_size, views=[view_index],
                            normalize=False, max_sigma=GALLERY_MAX_SIGMA)[0]

    kinds, levels = corrupt.CORRUPTIONS, corrupt.LEVELS
    fig, axes = plt.subplots(len(kinds), len(levels) + 1, figsize=(1.6 * (len(levels) + 1), 1.7 * len(kinds) + 0.5),
                             dpi=100, squeeze=False)
    clean = cell(points, scores)
    for row, kind in enumerate(kinds):
        axes[row, 0].imshow(clean if row == 0 else np.ones_like(clean))
        for level in levels:
            pts, sc = corrupt.corrupt(points, scores, kind, level, seed=seed)
            ax = axes[row, level]
            ax.imshow(cell(pts, sc, added=max(0, len(pts) - len(points))))
            if row == 0:
                ax.set_title(f"level {level}", fontsize=9)
            param = corrupt.SEVERITY[kind][level - 1]
            ax.text(0.5, -0.02, _severity_text(kind, param), transform=ax.transAxes, ha="center", va="top", fontsize=7)
        axes[row, 0].text(-0.05, 0.5, kind, transform=axes[row, 0].transAxes, rotation=90, ha="right", va="center",
                          fontsize=9)
    axes[0, 0].set_title("clean", fontsize=9)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
        for spine in ax.spines.values():
            spine.set_visible(False)
    fig.suptitle(title or f"corruptions (seed {seed}, view: {view})", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def _severity_text(kind: str, param: float) -> str:
    import math

    if kind == "scale":
        return f"S={param:g}"
    if kind == "jitter":
        return f"σ={param:g}"
    if kind == "rotate":
        return f"θ=π/{math.pi / param:g}"
    if kind == "drop_global":
        return f"ρ={param:g}"
    return f"K={param:g}"
