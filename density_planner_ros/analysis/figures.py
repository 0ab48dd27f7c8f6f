"""Writing the PNGs of the applications (evaluation, bag evaluation, heatmaps, demos)."""
from __future__ import annotations

from pathlib import Path
from typing import Any


def save_figure(fig: Any, path: str | Path, dpi: int = 110) -> Path:
    """Write a matplotlib figure laid out as set (``tight_layout`` is the caller's, with
    its own margins) to ``path``, creating its folder, and close it: a long run that
    draws many figures keeps no memory of them."""
    # local: matplotlib
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
