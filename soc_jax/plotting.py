"""Learning-curve figures: a mean line and a min-max band over seeds, axes fitted to training,
and atomic PNG writes. Shared by `soc_jax.plot` (one's own runs) and experiments/compare.py."""

from __future__ import annotations

import io
import math
import pathlib
from typing import Any

import numpy as np

from soc_jax import files


def figure(panels: int, cols: int = 3, size: tuple[float, float] = (4.8, 3.6)):
    """(fig, axes) for `panels` panels, at most `cols` a row; the unused axes are hidden."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(panels, cols)
    rows = math.ceil(panels / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(size[0] * cols, size[1] * rows), squeeze=False)
    for ax in axes.flat[panels:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:panels])


def steps_label(value: float, _position: Any = None) -> str:
    """An env-step count as a tick label: 0, 500, 1.5k, 200k, 1.5M."""
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(value) >= scale:
            return f"{value / scale:.4g}{suffix}"
    return f"{value:.4g}"


def label_steps(ax: Any) -> None:
    """Ticks of env steps in k and M, few enough that 7-digit counts do not overlap."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    ax.xaxis.set_major_formatter(FuncFormatter(steps_label))


def draw_band(ax: Any, steps: Any, values: Any, color: Any, label: str) -> tuple[Any, Any]:
    """The mean over seeds as a line and the min-max range as a band. values [seeds, T], None
    or NaN where a seed has no value. Returns the band's (values after step 0, values at step
    0), for `scale_to_training`."""
    steps = np.asarray(steps)
    values = np.array(values, dtype=np.float64)
    ax.plot(steps, np.nanmean(values, axis=0), color=color, label=label, marker="o", markersize=2.5)
    low, high = np.nanmin(values, axis=0), np.nanmax(values, axis=0)
    ax.fill_between(steps, low, high, color=color, alpha=0.2, linewidth=0)
    trained = np.concatenate([low[steps > 0], high[steps > 0]])
    return trained, np.concatenate([low[steps == 0], high[steps == 0]])


def scale_to_training(ax: Any, trained: Any, untrained: Any) -> str:
    """Fit the y-axis to the curves after step 0. An untrained policy can score far outside
    what training reaches (Brax SAC on reacher: -916 at step 0, above -100 from 20k on), and
    would squash every learning curve into a sliver. Returns a note naming the points left off
    the axis, or ""."""
    trained = trained[np.isfinite(trained)]
    if trained.size == 0:
        return ""
    lo, hi = float(trained.min()), float(trained.max())
    pad = 0.05 * max(hi - lo, 1e-6)
    lo, hi = lo - pad, hi + pad
    untrained = untrained[np.isfinite(untrained)]
    below, above = untrained[untrained < lo], untrained[untrained > hi]
    if below.size or above.size:
        ax.set_ylim(lo, hi)
        off = ([f"min {below.min():.0f}"] if below.size else []) + (
            [f"max {above.max():.0f}"] if above.size else []
        )
        return f"step 0 off scale ({', '.join(off)})"
    return ""


def save(fig: Any, path: pathlib.Path, title: str, dpi: int = 110) -> None:
    """Title, tight layout, and an atomic write: a reader sees the old PNG or the new one."""
    import matplotlib.pyplot as plt

    fig.suptitle(title, fontsize="medium")
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=dpi)
    plt.close(fig)
    files.write_atomic(path, png.getvalue())
