"""The PNG view of reports: speeds, slip against its reference and the torque commands, like
the paper's figures (matplotlib, imported when a figure is drawn)."""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from clutch_analysis.html_report import flat_range
from clutch_analysis.run_report import RunReport


def _decimated(time: np.ndarray, values: np.ndarray, points: int = 4000
               ) -> tuple[np.ndarray, np.ndarray]:
    """At most ~2 * ``points`` points for a plot: each bucket's min and max (peaks stay)."""
    n = len(time)
    if n <= 2 * points:
        return time, values
    size = n // points
    usable = size * points
    t = time[:usable].reshape(points, size)
    v = values[:usable].reshape(points, size)
    lo, hi = np.nanargmin(np.where(np.isnan(v), np.inf, v), axis=1), \
        np.nanargmax(np.where(np.isnan(v), -np.inf, v), axis=1)
    rows = np.arange(points)
    first = np.minimum(lo, hi)
    second = np.maximum(lo, hi)
    tt = np.column_stack([t[rows, first], t[rows, second]]).ravel()
    vv = np.column_stack([v[rows, first], v[rows, second]]).ravel()
    return np.r_[tt, time[usable:]], np.r_[vv, values[usable:]]


def plot(reports: Sequence[RunReport], out_dir: Path) -> list[Path]:
    """PNG figures (speeds, slip, torques) with every run on the same axes; lost samples
    shaded red. Each file is written whole or not at all (OSError when it cannot be)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    figures = []
    panels = (
        ("speeds", "speed [rad/s]", (("engine_speed", "engine ω_e"),
                                     ("clutch_speed", "clutch ω_c"),
                                     ("wheel_speed", "wheel ω_w"))),
        ("slip", "slip speed [rad/s]", (("slip_speed", "slip ω_sl"),
                                        ("slip_speed_ref", "reference"))),
        ("torques", "torque [N·m]", (("engine_torque_cmd", "engine T_e command"),
                                     ("clutch_torque_cmd", "clutch T_cl command"),
                                     ("clutch_torque", "clutch transmitted"))),
    )
    styles = ("-", "--", ":", "-.")
    for name, ylabel, series in panels:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        shaded = False
        drawn = []  # every y value on the axes (for flat_range)
        for k, report in enumerate(reports):
            tr = report.trace
            for (key, label), color in zip(series, ("C0", "C1", "C2"), strict=False):
                if key in tr and np.any(np.isfinite(tr[key])):
                    tag = f"{label} ({report.bag.name})" if len(reports) > 1 else label
                    t, v = _decimated(tr["time"], tr[key])
                    ax.plot(t, v, styles[k % 4], color=color, label=tag, lw=1.2)
                    drawn.append(v)
            if report.metrics.t_lock is not None:
                ax.axvline(report.metrics.t_lock + report.time_origin, color="grey",
                           ls=styles[k % 4], lw=0.8)
            for gaps in report.lost.values():
                for t0, t1 in gaps.spans:
                    ax.axvspan(t0, t1, color="red", alpha=0.25, lw=0,
                               label=None if shaded else "lost samples")
                    shaded = True
        span = flat_range(np.concatenate(drawn)) if drawn else None
        if span is not None:  # a round-off spread: its value on a readable range
            ax.set_ylim(*span)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        title = {"speeds": "Engine, clutch and wheel speed", "slip": "Slip speed and reference",
                 "torques": "Torque commands"}[name]
        ax.set_title(title + ("  (grey: lock-up)" if reports[0].metrics.t_lock else ""))
        fig.tight_layout()
        path = out_dir / f"{name}.png"
        tmp = out_dir / f".{name}.png.tmp"
        try:
            fig.savefig(tmp, dpi=110, format="png")
            tmp.replace(path)
        except OSError:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
        finally:
            plt.close(fig)
        figures.append(path)
    return figures

