"""What both pictures share: the figure, its size for a map's extent, the atomic PNG write."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from alpha_n_daemon.mission_report import _umask

#: the PNG's resolution: a 13 m floor comes out about 1,700 px wide
DPI = 130
#: the drawing area's largest size, inches (the margins and the legend come on top)
MAX_AXES_W_IN, MAX_AXES_H_IN = 10.5, 8.0
MIN_AXES_IN = 4.0
#: margins round the drawing area, inches: y ticks and label on the left; the grid's row
#: axis on the right, then the legend; the x label below
LEFT_IN, RIGHT_IN, LEGEND_W_IN, BOTTOM_IN = 0.9, 0.75, 3.5, 0.65
#: a colour bar's strip below the x label
COLORBAR_IN = 0.85


class PlotOutputError(ValueError):
    """The picture cannot be written where asked (the message names the path and why)."""


@dataclass(frozen=True)
class Canvas:
    """A figure laid out by hand (constrained layout moves an equal-aspect axes' labels
    off the page once a legend sits outside it)."""

    fig: Figure
    ax: Axes
    cax: Axes | None  # the colour bar's, below the drawing
    legend_at: tuple[float, float]  # the legend's upper left corner, figure fraction
    #: the column right of the drawing (the legend's): x, bottom, width, height in inches
    column_in: tuple[float, float, float, float]

    def side_axes(self, size_in: float) -> Axes:
        """A square axes at the foot of the legend's column (a close-up)."""
        x, bottom, width, height = self.column_in
        size = min(size_in, width - 0.5, height)
        fig_w, fig_h = self.fig.get_size_inches()
        return self.fig.add_axes(((x + 0.45) / fig_w, bottom / fig_h, size / fig_w,
                                  size / fig_h))


def new_figure(span_x_m: float, span_y_m: float, top_in: float = 0.9,
               colorbar: bool = False) -> Canvas:
    """A figure whose axes hold `span_x_m` x `span_y_m` at one scale (north up, equal
    aspect), as large as fits MAX_AXES_*: labels in points stay readable on any floor.
    `top_in`: room for the titles."""
    span_x, span_y = max(span_x_m, 1e-3), max(span_y_m, 1e-3)
    scale = min(MAX_AXES_W_IN / span_x, MAX_AXES_H_IN / span_y)  # inches per metre
    width = max(MIN_AXES_IN, span_x * scale)
    height = max(MIN_AXES_IN, span_y * scale)
    bottom = BOTTOM_IN + (COLORBAR_IN if colorbar else 0.0)
    fig_w = LEFT_IN + width + RIGHT_IN + LEGEND_W_IN
    fig_h = bottom + height + top_in
    fig = Figure(figsize=(fig_w, fig_h), dpi=DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((LEFT_IN / fig_w, bottom / fig_h, width / fig_w, height / fig_h))
    cax = None
    if colorbar:
        bar_w = 0.5 * width
        cax = fig.add_axes(((LEFT_IN + 0.25 * width) / fig_w, 0.5 / fig_h, bar_w / fig_w,
                            0.12 / fig_h))
    legend_at = ((LEFT_IN + width + RIGHT_IN) / fig_w, (bottom + height) / fig_h)
    return Canvas(fig, ax, cax, legend_at,
                  (LEFT_IN + width + RIGHT_IN, bottom, LEGEND_W_IN, height))


def save_png(fig: Figure, path: str | Path) -> Path:
    """Write the PNG atomically: a temporary file beside it, then a rename (a reader never
    sees half a picture; a failed write leaves the old one). Raises PlotOutputError."""
    target = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=target.parent or ".", prefix=f".{target.name}.",
                                   suffix=".tmp.png")
    except OSError as exc:
        raise PlotOutputError(f"-o {str(target)!r}: cannot write in "
                              f"{str(target.parent)!r}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as out:
            fig.savefig(out, format="png", dpi=DPI)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 -> as open() would
        os.replace(tmp, target)
    except OSError as exc:
        _unlink(tmp)
        raise PlotOutputError(f"-o {str(target)!r}: {exc.strerror or exc}") from None
    except BaseException:
        _unlink(tmp)
        raise
    return target


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
