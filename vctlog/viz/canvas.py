"""2D plots in Rerun's spatial 2D view: a data → screen transform and labelled axes.

Rerun plots scalars only against a timeline; curves over duty (static maps) or over the time
within a window or a step (fits, replays) are line strips in a 2D view instead. That view has
its y axis pointing down and one scale for both axes, so a :class:`Canvas` maps the data box
``x_range × y_range`` onto the :data:`WIDTH` × :data:`HEIGHT` screen box with y up: the series keep their
data coordinates (in the file and in the viewer's hover) under a canvas entity that carries
the transform, and the canvas draws its own axes, grid and tick labels in data coordinates.

The viewer draws labels at a fixed font size whatever the zoom, so in a small view text placed
close together overlaps: the canvas keeps its text apart. The tick labels sit beside and below
the box, a legend row (a dot of each colour with its name, spaced by the names' lengths) below
them, a caption line above the box; the axis titles, with their units, are in the view's name
(:func:`view_name`), where they cannot collide with a tick label. The box is wide (the views
are), with few y ticks. Curves are clipped to the box (:meth:`Canvas.clip`): nothing is drawn
over the tick labels, and a curve beyond the range runs along the border.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from vctlog.viz import paths

AXIS_COLOR = (170, 170, 170)
GRID_COLOR = (60, 60, 60)
WIDTH, HEIGHT = 1600.0, 400.0
"""Screen box every canvas is drawn in (2D view units; y down)."""


@dataclass(frozen=True)
class Canvas:
    """A plot box: data ranges, drawn in the :data:`WIDTH` × :data:`HEIGHT` box."""

    x_range: tuple[float, float]
    y_range: tuple[float, float]

    def __post_init__(self) -> None:
        (x0, x1), (y0, y1) = self.x_range, self.y_range
        if not (np.isfinite([x0, x1, y0, y1]).all() and x0 < x1 and y0 < y1):
            raise ValueError(f"Canvas needs finite increasing ranges, got x {self.x_range}, y {self.y_range}")

    def transform(self) -> rr.Transform3D:
        """Data → screen: ``x0 ↦ 0``, ``x1 ↦ WIDTH``, ``y1 ↦ 0`` (top), ``y0 ↦ HEIGHT``."""
        (x0, x1), (y0, y1) = self.x_range, self.y_range
        sx = WIDTH / (x1 - x0)
        sy = HEIGHT / (y1 - y0)
        return rr.Transform3D(translation=[-x0 * sx, y1 * sy, 0.0], scale=[sx, -sy, 1.0])

    @property
    def header(self) -> tuple[float, float]:
        """Data point of the caption line above the box, towards its right end."""
        (x0, x1), (_, y1) = self.x_range, self.y_range
        return x0 + 0.85 * (x1 - x0), y1 + 0.15 * (y1 - self.y_range[0])

    def axes(self) -> tuple[rr.LineStrips2D, rr.Points2D]:
        """Axis lines, grid and zero line (strips), tick labels (points), in data units."""
        (x0, x1), (y0, y1) = self.x_range, self.y_range
        # the box is four times wider than high: fewer ticks on y keep their labels apart
        xt, yt = nice_ticks(x0, x1), nice_ticks(y0, y1, target=4)
        dx, dy = 0.012 * (x1 - x0), 0.02 * (y1 - y0)
        strips = [[(x0, y0), (x1, y0)], [(x0, y0), (x0, y1)]]
        colors = [AXIS_COLOR, AXIS_COLOR]
        strips += [[(x, y0 - dy), (x, y0)] for x in xt] + [[(x0 - dx, y), (x0, y)] for y in yt]
        colors += [AXIS_COLOR] * (len(xt) + len(yt))
        strips += [[(x, y0), (x, y1)] for x in xt] + [[(x0, y), (x1, y)] for y in yt]
        colors += [GRID_COLOR] * (len(xt) + len(yt))
        if y0 < 0.0 < y1:
            strips.append([(x0, 0.0), (x1, 0.0)])
            colors.append(AXIS_COLOR)
        # as arrays: the SDK converts lists strip by strip, which took most of the time of a window's plots
        lines = rr.LineStrips2D(np.asarray(strips, dtype=np.float32), colors=np.asarray(colors, dtype=np.uint8),
                                radii=rr.Radius.ui_points(0.5), draw_order=0.0)
        points = [(x, y0 - 2.5 * dy) for x in xt] + [(x0 - 4 * dx, y) for y in yt]
        labels = [tick_label(x, xt) for x in xt] + [tick_label(y, yt) for y in yt]
        marks = rr.Points2D(np.asarray(points, dtype=np.float32), labels=labels, show_labels=True, colors=[AXIS_COLOR],
                            radii=rr.Radius.ui_points(0.1), draw_order=0.0)
        return lines, marks

    def clip(self, y: np.ndarray) -> np.ndarray:
        """``y`` limited to the box's y range (x ranges are the curves' own spans)."""
        return np.clip(y, *self.y_range)

    def legend(self, entries: Sequence[tuple[str, tuple[int, int, int]]]) -> rr.Points2D:
        """A dot of each colour with its name, in the row below the x tick labels: each entry
        gets a share of the width as its name's share of the names' length (the names are
        centred under their dots)."""
        (x0, x1), (y0, y1) = self.x_range, self.y_range
        widths = np.array([len(name) + 4.0 for name, _ in entries])
        centres = (np.cumsum(widths) - 0.5 * widths) / widths.sum()
        return rr.Points2D(np.column_stack((x0 + (x1 - x0) * centres, np.full(len(entries), y0 - 0.25 * (y1 - y0)))),
                           colors=np.asarray([c for _, c in entries], dtype=np.uint8), labels=[name for name, _ in entries],
                           show_labels=True, radii=rr.Radius.ui_points(4.0), draw_order=0.0)

    def parts(self, canvas_path: str, legend: Sequence[tuple[str, tuple[int, int, int]]] = ()
              ) -> list[tuple[str, list[rr.AsComponents]]]:
        """What this canvas logs at ``canvas_path`` and under it: the transform, the axes and
        the ``legend`` (name, colour), as (entity, archetypes)."""
        lines, marks = self.axes()
        parts = [(canvas_path, [self.transform()]), (paths.axes(canvas_path), [lines, marks])]
        if legend:
            parts.append((paths.legend(canvas_path), [self.legend(legend)]))
        return parts

    def log(self, stream: rr.RecordingStream, canvas_path: str,
            legend: Sequence[tuple[str, tuple[int, int, int]]] = ()) -> None:
        """Log :meth:`parts` (static)."""
        for path, archetypes in self.parts(canvas_path, legend):
            stream.log(path, *archetypes, static=True)


def view_name(what: str, axes: tuple[str, str]) -> str:
    """The name of a view of a canvas: ``what``, then its y and x titles ``axes`` = (x, y)."""
    return f"{what}: {axes[1]} vs {axes[0]}"


def view_bounds() -> rrb.VisualBounds2D:
    """What a 2D view of a canvas shows: the box and its labels, whatever the data does outside."""
    return rrb.VisualBounds2D(x_range=(-0.1 * WIDTH, 1.03 * WIDTH), y_range=(-0.22 * HEIGHT, 1.45 * HEIGHT))


def padded_range(values: np.ndarray, margin: float = 0.05) -> tuple[float, float]:
    """``[min, max]`` of the finite ``values`` widened by ``margin`` of the span on each side.

    A constant (or empty) series gets ±1 around its value (around 0), so the range is never empty.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return -1.0, 1.0
    lo, hi = float(v.min()), float(v.max())
    if hi - lo <= 1e-12 * max(1.0, abs(lo), abs(hi)):
        return lo - 1.0, hi + 1.0
    pad = margin * (hi - lo)
    return lo - pad, hi + pad


def nice_ticks(lo: float, hi: float, target: int = 6) -> np.ndarray:
    """Round tick values (1, 2 or 5 × 10ⁿ apart) inside ``[lo, hi]``: the widest such spacing
    up to 1.5× ``(hi − lo)/target``, so between about ``target``/1.5 and 1.5·``target`` ticks."""
    raw = (hi - lo) / max(target, 1)
    mag = 10.0 ** np.floor(np.log10(raw))
    step = mag * max(m for m in (1.0, 2.0, 5.0, 10.0) if m * mag <= 1.5 * raw)
    first = np.ceil(lo / step) * step
    ticks = first + step * np.arange(int(np.floor((hi - first) / step + 1e-9)) + 1)
    # exact zeros print as "0", not "-0" or "1e-17"
    return np.where(np.abs(ticks) < 1e-9 * step, 0.0, ticks)


def tick_label(value: float, ticks: np.ndarray) -> str:
    """``value`` with as many decimals as the tick spacing needs."""
    step = float(np.min(np.diff(ticks))) if len(ticks) > 1 else 1.0
    decimals = max(0, int(-np.floor(np.log10(step) + 1e-9)))
    return f"{value:.{decimals}f}"


def thinned(x: np.ndarray, y: np.ndarray, points: int | None) -> tuple[np.ndarray, np.ndarray]:
    """At most ``points`` (≥ 4) samples of the curve ``(x, y)`` that draw as the whole curve
    does at a plot's width: the first and the last, and of each of at most ``(points - 2) // 2``
    runs of consecutive samples between them (of equal length, the last one shorter) its lowest
    and its highest, in their order, so that no peak or trough is lost. In a curve with NaN (a
    gap in it) each run also keeps its first NaN, so that the gap stays, and the runs are a
    third fewer (with ``points`` ≥ 5). ``points`` None, or a curve that short: as is. Samples kept are unchanged data
    points, in the curve's order."""
    n = len(y)
    if points is None or n <= points:
        return x, y
    if points < 4:
        raise ValueError(f"points must be ≥ 4 (or None: every sample), got {points}")
    gaps = points >= 5 and bool(np.isnan(y).any())
    inner = n - 2
    size = -(-inner // ((points - 2) // (3 if gaps else 2)))
    runs = -(-inner // size)
    # padded to whole runs with NaN, passed over like the data's own: a run of only NaN keeps
    # its first sample, and the last run starts with data
    values = np.full(runs * size, np.nan)
    values[:inner] = y[1:-1]
    values = values.reshape(runs, size)
    missing = np.isnan(values)
    lowest = np.where(missing, np.inf, values).argmin(axis=1)
    highest = np.where(missing, -np.inf, values).argmax(axis=1)
    starts = 1 + size * np.arange(runs)
    kept = [[0, n - 1], starts + lowest, starts + highest]
    if gaps:
        first_missing = starts + missing.argmax(axis=1)
        kept.append(first_missing[missing.any(axis=1) & (first_missing < n - 1)])
    keep = np.unique(np.concatenate(kept))
    return x[keep], y[keep]
