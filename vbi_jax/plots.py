"""Figures in one journal-like style: units on every axis, legends, consistent colours."""

from __future__ import annotations

from contextlib import contextmanager

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLOURS = {"passive": "#4d4d4d", "pid": "#1f77b4", "smc": "#d62728", "skyhook": "#2ca02c"}
LABELS = {"passive": "Passive (PSS)", "pid": "ASS with PID", "smc": "ASS with SMC", "skyhook": "Skyhook"}
STYLE = {
    "figure.dpi": 110, "font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10, "legend.fontsize": 9,
    "xtick.labelsize": 9, "ytick.labelsize": 9, "axes.grid": True, "grid.alpha": 0.3, "lines.linewidth": 1.3,
    "axes.spines.top": False, "axes.spines.right": False, "legend.frameon": False,
}


@contextmanager
def style():
    with plt.rc_context(STYLE):
        yield


def colour(name: str) -> str:
    return COLOURS.get(name, "#9467bd")


def label(name: str) -> str:
    return LABELS.get(name, name)


def response_figure(trajectories: dict, title: str | None = None):
    """Body displacement [mm], body acceleration [m/s²] and midspan deflection [mm] against time."""
    with style():
        fig, axes = plt.subplots(3, 1, figsize=(7.0, 7.2), sharex=True)
        for name, tr in trajectories.items():
            t = np.asarray(tr.t)
            kw = dict(color=colour(name), label=label(name))
            axes[0].plot(t, 1e3 * np.asarray(tr.body_disp), **kw)
            axes[1].plot(t, np.asarray(tr.body_acc), **kw)
            axes[2].plot(t, 1e3 * np.asarray(tr.midspan), **kw)
        axes[0].set_ylabel("body displacement r₁ [mm]")
        axes[1].set_ylabel("body acceleration r̈₁ [m/s²]")
        axes[2].set_ylabel("midspan deflection [mm]")
        axes[2].set_xlabel("time t [s]")
        axes[0].legend(loc="best")
        if title:
            axes[0].set_title(title)
        fig.align_ylabels(axes)
        fig.tight_layout()
    return fig
