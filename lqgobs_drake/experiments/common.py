"""Shared helpers of the experiments: atomic output files and headless figures."""

from __future__ import annotations

import io
import os
from pathlib import Path

from ..files import write_bytes_atomically, write_json_atomically, write_text_atomically

__all__ = [
    "new_figure",
    "save_figure_atomically",
    "write_bytes_atomically",
    "write_json_atomically",
    "write_text_atomically",
]


def new_figure(*args, **kwargs):
    """A matplotlib ``Figure`` on the Agg canvas: no pyplot, no global backend switch."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(*args, **kwargs)
    FigureCanvasAgg(fig)
    return fig


def save_figure_atomically(fig, path: str | os.PathLike, *, dpi: int = 110) -> Path:
    """Render ``fig`` to PNG in memory and write it atomically."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return write_bytes_atomically(path, buffer.getvalue())
