"""The HTML view: self-contained pages of runs and sweeps, tables and interactive plotly plots.

- ``write_report(report, path)``: one run (``report.html``): launch metrics, the gains in force
  at start and every recorded change, and plots of speeds, slip against its reference and the
  torques (plate temperature when the run has it), lock-up marked.
- ``write_comparison(reports, path)``: several runs side by side, plots on the same axes.
- ``write_sweep(axis_names, points, metrics, path)``: a sweep's table and a plot per metric.

Each page inlines plotly.js once (plotly's own ``include_plotlyjs=True``), so it opens offline
with nothing beside it; that script is ~4.8 MB of every page. Long runs are reduced for display
to at most ``MAX_POINTS`` points per curve by keeping the minimum and maximum of every block of
samples (peaks survive); the page says when it did that. Tables use every sample.

Pages read on a phone: a viewport meta tag, tables that scroll sideways inside their own box,
plots as wide as the page. No axis magnifies round-off: values whose spread is at most
``FLAT_RTOL`` times their magnitude (``flat_range``) are drawn on their value ± 5 % (the
sweep's PNGs use the same rule). The building blocks (``page``, ``table``, ``cell``,
``Figures``, ``hold_flat_y``) make the other commands' pages (``clutch-robustness``).
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from clutch_analysis.metrics import METRIC_UNITS

if TYPE_CHECKING:
    from clutch_analysis.run_report import RunReport

MAX_POINTS = 4000          # per curve on a page
MAX_TABLE_ROWS = 5000      # rows of a sweep table on the page (sweep.csv has all)
DASHES = ("solid", "dash", "dot", "dashdot", "longdash", "longdashdot")
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")

# (file-local id, title, y-axis label, ((trace key, legend label), ...))
RUN_PANELS: tuple[tuple[str, str, str, tuple[tuple[str, str], ...]], ...] = (
    ("speeds", "Engine, clutch and wheel speed", "speed [rad/s]",
     (("engine_speed", "engine ω_e"), ("clutch_speed", "clutch ω_c"),
      ("wheel_speed", "wheel ω_w"))),
    ("slip", "Slip speed and its reference", "slip speed [rad/s]",
     (("slip_speed", "slip ω_sl"), ("slip_speed_ref", "reference ω_sl,ref"))),
    ("torques", "Torque commands and transmitted clutch torque", "torque [N·m]",
     (("engine_torque_cmd", "engine T_e command"), ("clutch_torque_cmd", "clutch T_cap command"),
      ("clutch_torque", "clutch T_cl transmitted"))),
    ("temperature", "Clutch plate temperature", "temperature [°C]",
     (("plate_temperature", "plate T"),)),
)

STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px;
       color: #222; padding: 0 1em; overflow-wrap: anywhere; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right;
         overflow-wrap: normal; }
th { background: #f3f3f3; } td.name, th.name { text-align: left; }
.note { background: #fff8e1; border-left: 4px solid #f0b400; padding: 0.4em 0.8em; }
.warn { background: #fdecea; border-left: 4px solid #d62728; padding: 0.4em 0.8em; }
.differs { background: #e8f0fe; }
.plot { margin: 1em 0; width: 100%; }
.wide { overflow-x: auto; max-width: 100%; }
.tables { display: flex; flex-wrap: wrap; gap: 2em; align-items: flex-start; }
.tables > div { min-width: 0; max-width: 100%; }
details > summary { cursor: pointer; margin: 0.5em 0; }
@media (max-width: 600px) {
  body { margin: 0.5em auto; padding: 0 0.5em; }
  h1 { font-size: 1.25em; }
  table { font-size: 0.82em; }
  th, td { padding: 0.2em 0.35em; }
  .tables { gap: 0.5em; }
}
"""


def run_name(report: RunReport) -> str:
    """What a page calls a run: its bag folder, or the run folder of a ``clutch-rig`` bag."""
    bag = report.bag
    return bag.parent.name if bag.name == "bag" and bag.parent.name else bag.name


def envelope(x: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS
             ) -> tuple[np.ndarray, np.ndarray]:
    """At most ~``max_points`` points of (x, y) that keep every block's minimum and maximum.

    NaN samples stay out of the extremes; a block of NaN only shows as a gap.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = len(y)
    if n <= max_points:
        return x, y
    block = int(math.ceil(2 * n / max_points))
    whole = n // block * block
    blocks = y[:whole].reshape(-1, block)
    nan = np.isnan(blocks)
    low = np.where(nan, np.inf, blocks).argmin(axis=1)
    high = np.where(nan, -np.inf, blocks).argmax(axis=1)
    start = np.arange(blocks.shape[0]) * block
    keep = np.unique(np.concatenate([start + low, start + high, np.arange(whole, n)]))
    return x[keep], y[keep]


def cell(value: Any, unit: str = "") -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.4g} {unit}".rstrip()
    if isinstance(value, (list, tuple)):
        return ", ".join(cell(v) for v in value)
    return f"{value} {unit}".rstrip()


def table(head: Sequence[str], rows: Sequence[Sequence[str]],
          differs: Sequence[bool] | None = None) -> str:
    """An HTML table in a box that scrolls sideways when the table is wider than the page;
    cells are already text (escaped here), the first column is a name."""
    out = ['<div class="wide"><table><tr>' + "".join(
        f'<th{" class=name" if i == 0 else ""}>{html.escape(h)}</th>'
        for i, h in enumerate(head)) + "</tr>"]
    for r, row in enumerate(rows):
        cls = ' class="differs"' if differs is not None and differs[r] else ""
        out.append(f"<tr{cls}>" + "".join(
            f'<td{" class=name" if i == 0 else ""}>{html.escape(str(c))}</td>'
            for i, c in enumerate(row)) + "</tr>")
    out.append("</table></div>")
    return "\n".join(out)


def page(title: str, body: Sequence[str]) -> str:
    """A whole self-contained page: ``body`` (HTML) under an ``h1`` of ``title``."""
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{html.escape(title)}</title><style>{STYLE}</style></head>\n<body>\n"
            f"<h1>{html.escape(title)}</h1>\n" + "\n".join(body) + "\n</body></html>\n")


FLAT_RTOL = 1e-9   # a spread up to this share of the values' magnitude is round-off
FLAT_PAD = 0.05    # half-height of the range around a flat value, share of max(|value|, 1)


def flat_range(values: Any) -> tuple[float, float] | None:
    """The axis range to draw ``values`` on when their spread is round-off, else None
    (autorange). Flat means |max - min| <= ``FLAT_RTOL`` * max(max |value|, 1 unit); the
    range is then the middle value ± ``FLAT_PAD`` * max(|middle|, 1 unit). NaN and inf are
    left out; None when nothing finite is left."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    low, high = float(v.min()), float(v.max())
    if high - low > FLAT_RTOL * max(float(np.abs(v).max()), 1.0):
        return None
    middle = 0.5 * (low + high)
    pad = FLAT_PAD * max(abs(middle), 1.0)
    return middle - pad, middle + pad


def hold_flat_y(fig, values: Any, *, log: bool = False) -> None:
    """Give the plotly figure's y axis ``flat_range(values)`` when the values are flat; on a
    log axis (positive values only) one decade around their value, in plotly's decades."""
    span = flat_range(np.asarray(values, dtype=float)[np.asarray(values, float) > 0]
                      if log else values)
    if span is None:
        return
    if log:
        middle = math.log10(0.5 * (span[0] + span[1]))
        fig.update_yaxes(range=[middle - 0.5, middle + 0.5], autorange=False)
    else:
        fig.update_yaxes(range=list(span), autorange=False)


class Figures:
    """Plotly figures of one page: plotly.js inlined with the first, once per page."""

    def __init__(self) -> None:
        self.count = 0

    def html(self, fig, plot_id: str) -> str:
        div = fig.to_html(full_html=False, include_plotlyjs=self.count == 0, div_id=plot_id,
                          config={"displaylogo": False, "responsive": True})
        self.count += 1
        return f'<div class="plot" data-plot="{html.escape(plot_id)}">{div}</div>'


def _run_figure(reports: Sequence[RunReport], panel) -> tuple[Any, int, int] | None:
    """One panel with every run on the same axes; None when no run has its signals.
    Returns the figure and the samples shown / held of its longest curve."""
    import plotly.graph_objects as go

    _, title, ylabel, series = panel
    fig = go.Figure()
    shown = held = 0
    drawn: list[np.ndarray] = []  # every y value on the axes (for flat_range)
    many = len(reports) > 1
    for k, report in enumerate(reports):
        trace = report.trace
        for s, (key, label) in enumerate(series):
            values = trace.get(key)
            if values is None or not np.any(np.isfinite(values)):
                continue
            x, y = envelope(trace["time"], values)
            shown, held = max(shown, len(y)), max(held, len(values))
            drawn.append(y)
            name = f"{label} ({run_name(report)})" if many else label
            fig.add_trace(go.Scatter(  # float32: half the page's data, ample for display
                x=x.astype(np.float32), y=y.astype(np.float32), mode="lines", name=name,
                line={"color": COLORS[s % len(COLORS)], "dash": DASHES[k % len(DASHES)],
                      "width": 1.5}))
    if not fig.data:
        return None
    for report in reports:  # samples lost in transit (seq gaps), shaded like the PNGs
        for gaps in getattr(report, "lost", {}).values():
            for start, end in getattr(gaps, "spans", []):
                fig.add_vrect(x0=start, x1=end, fillcolor="#d62728", opacity=0.15,
                              line_width=0)
    for k, report in enumerate(reports):
        t_lock = report.metrics.t_lock
        if t_lock is not None:
            text = f"lock-up {t_lock:.3f} s" + (f" ({run_name(report)})" if many else "")
            fig.add_vline(x=t_lock, line={"color": "grey", "dash": DASHES[k % len(DASHES)],
                                          "width": 1}, annotation_text=text,
                          annotation_position="top right" if k % 2 == 0 else "bottom right")
    fig.update_layout(title=title, xaxis_title="time [s]", yaxis_title=ylabel, height=420,
                      margin={"l": 60, "r": 20, "t": 50, "b": 45},
                      legend={"orientation": "h", "y": -0.18}, template="plotly_white")
    hold_flat_y(fig, np.concatenate(drawn))
    return fig, shown, held


def _plots(reports: Sequence[RunReport], figures: Figures) -> list[str]:
    body, reduced = [], []
    for panel in RUN_PANELS:
        made = _run_figure(reports, panel)
        if made is None:
            continue
        fig, shown, held = made
        if shown < held:
            reduced.append((panel[1], shown, held))
        body.append(figures.html(fig, f"plot-{panel[0]}"))
    if reduced:
        body.insert(0, '<p class="note">Plots reduced for display: ' + "; ".join(
            f"{html.escape(t)}: {s} of {h} samples" for t, s, h in reduced)
            + f" (each curve keeps the minimum and maximum of every block of samples, so "
            f"peaks stay; at most {MAX_POINTS} points per curve). Tables and metrics use "
            "every sample.</p>")
    return body


def _notes(report: RunReport) -> list[str]:
    out = []
    if report.truncated:
        out.append(f'<p class="warn">{html.escape(run_name(report))}: TRUNCATED bag, read up '
                   "to its last whole chunk.</p>")
    out += [f'<p class="warn">{html.escape(w)}</p>' for w in getattr(report, "warnings", [])]
    out += [f'<p class="note">{html.escape(p)}</p>' for p in report.problems]
    for name, gaps in getattr(report, "lost", {}).items():
        if getattr(gaps, "samples", 0):
            out.append(f'<p class="warn">{html.escape(run_name(report))}: {gaps.samples} '
                       f"{html.escape(name)} samples lost in {gaps.gaps} gaps (shaded red on "
                       "the plots).</p>")
    return out


def _metric_rows(reports: Sequence[RunReport]) -> tuple[list[list[str]], list[bool]]:
    dicts = [r.metrics.as_dict() for r in reports]
    rows, differs = [], []
    for key in dicts[0]:
        cells = [cell(d.get(key), METRIC_UNITS.get(key, "")) for d in dicts]
        rows.append([key, *cells])
        differs.append(len(set(cells)) > 1)
    return rows, differs


def _gain_rows(reports: Sequence[RunReport]) -> tuple[list[list[str]], list[bool]]:
    names = sorted({k for r in reports for k in r.gains})
    rows = [[n, *(cell(r.gains.get(n)) for r in reports)] for n in names]
    return rows, [len(set(row[1:])) > 1 for row in rows]


def _change_rows(reports: Sequence[RunReport]) -> list[list[str]]:
    many = len(reports) > 1
    rows = []
    for r in reports:
        for c in r.changes:
            row = [f"{c['log_time']:.3f}", c["node"], c["name"], cell(c["value"])]
            rows.append([run_name(r), *row] if many else row)
    return rows


def _run_body(reports: Sequence[RunReport]) -> list[str]:
    many = len(reports) > 1
    names = [run_name(r) for r in reports]
    body = [n for r in reports for n in _notes(r)]
    if many:
        body.append("<p>Runs: " + ", ".join(
            f"<b>{html.escape(run_name(r))}</b> ({html.escape(str(r.bag))}, line style "
            f"{DASHES[k % len(DASHES)]})" for k, r in enumerate(reports)) + "</p>")
    else:
        body.append(f"<p>Bag: {html.escape(str(reports[0].bag))}</p>")
    rows, differs = _metric_rows(reports)
    body += ['<div class="tables"><div>', "<h2>Launch metrics</h2>",
             table(["metric", *(names if many else ["value"])], rows,
                    differs if many else None), "</div><div>"]
    rows, differs = _gain_rows(reports)
    body.append("<h2>Gains in force at start</h2>")
    body.append(table(["parameter", *(names if many else ["value"])], rows,
                       differs if many else None) if rows else
                "<p>No controller parameters recorded in the bag.</p>")
    body.append("</div></div>")
    changes = _change_rows(reports)
    body.append("<h2>Parameter changes during the run</h2>")
    body.append(table((["run"] if many else []) + ["time [s]", "node", "parameter", "value"],
                       changes) if changes else "<p>None recorded.</p>")
    body.append("<h2>Plots</h2>")
    body += _plots(reports, Figures())
    return body


def write_report(report: RunReport, path: str | Path) -> Path:
    """One run as a self-contained HTML page."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page(f"Clutch rig run {run_name(report)}", _run_body([report])),
                    encoding="utf-8")
    return path


def write_comparison(reports: Sequence[RunReport], path: str | Path) -> Path:
    """Several runs side by side (differing rows highlighted), plots on the same axes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    title = "Clutch rig runs " + " vs ".join(run_name(r) for r in reports)
    path.write_text(page(title, _run_body(reports)), encoding="utf-8")
    return path


def write_sweep(axis_names: Sequence[str], points: Sequence[Mapping[str, Any]],
                metrics: Sequence[Mapping[str, Any]], path: str | Path, *,
                plotted: Sequence[str], title: str = "Clutch rig sweep") -> Path:
    """A sweep: the table of every run and one plot per metric in ``plotted`` against the
    first axis, one curve per combination of the other axes."""
    import plotly.graph_objects as go

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(metrics[0]) if metrics else []
    body = [f"<p>{len(points)} runs over {', '.join(html.escape(a) for a in axis_names)}; "
            "the same table is in sweep.csv beside this page.</p>"]
    figures = Figures()
    x_name, others = axis_names[0], list(axis_names[1:])
    body.append("<h2>Plots</h2>")
    for key in plotted:
        fig = go.Figure()
        groups: dict[tuple, list[tuple[Any, Any]]] = {}
        for point, m in zip(points, metrics, strict=True):
            tag = tuple(point[a] for a in others)
            value = m.get(key)
            groups.setdefault(tag, []).append(
                (point[x_name], np.nan if value is None else float(value)))
        for g, (tag, pairs) in enumerate(groups.items()):
            label = ", ".join(f"{a}={cell(v)}" for a, v in zip(others, tag, strict=True))
            fig.add_trace(go.Scatter(x=[p[0] for p in pairs], y=[p[1] for p in pairs],
                                     mode="lines+markers", name=label or key,
                                     line={"color": COLORS[g % len(COLORS)],
                                           "dash": DASHES[(g // len(COLORS)) % len(DASHES)]}))
        unit = METRIC_UNITS.get(key, "")
        xs = sorted({p[x_name] for p in points}, key=str)
        if len(xs) <= 20 and all(isinstance(v, int) and not isinstance(v, bool) for v in xs):
            fig.update_xaxes(tickmode="array", tickvals=xs)  # gears are 1, 2, 3, not 1.5
        fig.update_layout(title=f"{key} vs {x_name}", xaxis_title=x_name,
                          yaxis_title=f"{key} [{unit}]" if unit else key, height=380,
                          showlegend=bool(others), template="plotly_white",
                          margin={"l": 60, "r": 20, "t": 50, "b": 45})
        hold_flat_y(fig, [y for pairs in groups.values() for _, y in pairs])
        body.append(figures.html(fig, f"plot-{key}"))
    rows = [[*(cell(p[a]) for a in axis_names), *(cell(m.get(k), METRIC_UNITS.get(k, ""))
                                                  for k in keys)]
            for p, m in zip(points[:MAX_TABLE_ROWS], metrics[:MAX_TABLE_ROWS], strict=True)]
    body.append("<h2>Runs</h2>")
    if len(points) > MAX_TABLE_ROWS:
        body.append(f'<p class="note">The first {MAX_TABLE_ROWS} of {len(points)} runs; '
                    "sweep.csv has all.</p>")
    body.append(table([*axis_names, *keys], rows))
    path.write_text(page(title, body), encoding="utf-8")
    return path
