"""Figures of the studies and benches (``--plot DIR``): matplotlib without a display, each saved as PNG and SVG."""
from __future__ import annotations

from pathlib import Path


class PlotError(RuntimeError):
    """The plot directory cannot be made or written."""


def new_figure(width_in: float = 6.4, height_in: float = 4.0, **subplots):
    """A figure and its axes on the Agg backend (no display needed); ``subplots`` as ``plt.subplots``."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(width_in, height_in), **subplots)


def save_figure(fig, directory: str | Path, name: str) -> list[Path]:
    """Write ``fig`` as ``DIR/name.png`` (150 dpi) and ``DIR/name.svg``, close it, return both paths."""
    import matplotlib.pyplot as plt

    out = Path(directory)
    try:
        out.mkdir(parents=True, exist_ok=True)
        paths = [out / f"{name}.png", out / f"{name}.svg"]
        fig.tight_layout()
        fig.savefig(paths[0], dpi=150)
        fig.savefig(paths[1])
    except OSError as exc:
        raise PlotError(f"--plot {directory}: cannot write {name}: {exc}") from None
    finally:
        plt.close(fig)
    return paths


def draw_or_report(draw, command: str) -> list[str] | None:
    """``--plot`` for a command: the paths ``draw()`` wrote, or None after saying on stderr why it could not
    (the command then exits 1)."""
    import sys

    try:
        return [str(p) for p in draw()]
    except PlotError as exc:
        print(f"{command}: {exc}", file=sys.stderr)
        return None
