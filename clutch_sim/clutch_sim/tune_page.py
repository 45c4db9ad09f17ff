"""What ``clutch-tune`` reports: the text summary, the parameter file's header and
``tune.html`` (the study's trials and the best settings; plotly inlined, works offline)."""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clutch_analysis import html_report

# (key of clutch_sim.tune.judge, title, format)
FIGURES = (
    ("launches", "launches", "{}"),
    ("failures", "break a constraint", "{}"),
    ("not_locked", "not locked ≤ t_lock_bound", "{}"),
    ("below_engine_bound", "engine < 90 rad/s", "{}"),
    ("stalls", "stalls", "{}"),
    ("engine_min", "engine min [rad/s]", "{:.2f}"),
    ("t_lock_max", "t_lock max [s]", "{:.3f}"),
    ("worst_lurch", "worst lurch [rad/s²]", "{:.3f}"),
    ("lurch_over_bound", "lurch > bound", "{}"),
    ("worst_energy", "worst energy [J]", "{:.0f}"),
    ("objective", "objective", "{:.4f}"),
)


def _cells(result: Mapping[str, Any]) -> list[str]:
    return ["n/a" if result.get(key) is None else fmt.format(result[key])
            for key, _, fmt in FIGURES]


@dataclass
class Report:
    """One call's study and its judgement (``tune.main`` fills it)."""

    axes: Sequence[Any]           # tune.SearchAxis
    box: Any                      # tune.Box the trials ran on
    held: Any                     # tune.Box of the held-out judgement
    trials: Sequence[Any]         # optuna FrozenTrials of the whole study
    best: Any                     # the best FrozenTrial (tune.best_trial)
    first: Any | None             # the start point's trial
    held_results: Mapping[str, Mapping[str, Any]]  # "best"/"start" -> tune.judge on held
    elapsed: float                # s of this call's trials
    launches: int                 # launches of this call's trials
    where: str                    # where the trials ran
    command: str
    objective: str                # the statement of objective and constraints

    def rows(self) -> list[tuple[str, Mapping[str, Any]]]:
        """(label, judged figures): start and best on the tuning and the held-out draws."""
        rows = []
        if self.first is not None:
            rows.append((f"start (trial {self.first.number}), tuning {self.box.label()}",
                         self.first.user_attrs["result"]))
        rows.append((f"best (trial {self.best.number}), tuning {self.box.label()}",
                     self.best.user_attrs["result"]))
        if "start" in self.held_results:
            rows.append((f"start, held out {self.held.label()}", self.held_results["start"]))
        rows.append((f"best, held out {self.held.label()}", self.held_results["best"]))
        return rows

    def header(self) -> list[str]:
        """The comment lines of tuned_params.yaml."""
        best, held = self.best.user_attrs["result"], self.held_results["best"]
        return [
            "Controller settings calibrated by clutch-tune; load them over the shipped files:",
            "  clutch-rig --params-file <this file>   (clutch-sim, clutch-robustness likewise)",
            "  ros2 run clutch_controller clutch-controller --ros-args --params-file <this file>",
            f"command: {self.command}",
            f"trial {self.best.number} of {len(self.trials)}; tuning box {self.box.label()}: "
            f"{best['failures']} of {best['launches']} break a constraint, objective "
            f"{best['objective']:.4f}",
            f"held-out box {self.held.label()}: {held['failures']} of {held['launches']} break "
            f"a constraint, objective {held['objective']:.4f}",
        ]

    def text(self) -> str:
        """The summary clutch-tune prints."""
        rate = self.launches / self.elapsed if self.elapsed > 0 else float("nan")
        lines = [f"{len(self.trials)} trials in the study; this call {self.launches} launches "
                 f"in {self.elapsed:.1f} s ({rate:.1f} launches/s, {self.where})", ""]
        width = max(len(label) for label, _ in self.rows())
        lines.append(" " * width + " | " + " | ".join(t for _, t, _ in FIGURES))
        for label, result in self.rows():
            lines.append(f"{label:<{width}} | " + " | ".join(_cells(result)))
        lines.append("")
        start = self.first.user_attrs["settings"] if self.first is not None else {}
        for axis in self.axes:
            tuned = self.best.user_attrs["settings"][axis.name]
            was = f"{start[axis.name]:g} -> " if axis.name in start else ""
            lines.append(f"  {axis.name} = {was}{tuned:g} {axis.unit} (searched "
                         f"{axis.low:g}..{axis.high:g}{', log' if axis.log else ''})")
        return "\n".join(lines)


def _trial_figures(report: Report, figures: html_report.Figures) -> list[str]:
    """Objective and failing launches per trial, and each setting's value per trial."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    done = [t for t in report.trials if t.value is not None and "result" in t.user_attrs]
    feasible = [t for t in done if t.user_attrs["result"]["failures"] == 0]
    infeasible = [t for t in done if t.user_attrs["result"]["failures"] > 0]
    fig = go.Figure()
    for group, name, color, symbol in ((feasible, "every launch meets the constraints",
                                        html_report.COLORS[0], "circle"),
                                       (infeasible, "some launch breaks a constraint",
                                        html_report.COLORS[3], "x")):
        fig.add_trace(go.Scatter(
            x=[t.number for t in group], y=[t.value for t in group], mode="markers",
            name=name, marker={"color": color, "symbol": symbol, "size": 8},
            text=[f"{t.user_attrs['result']['failures']} failing" for t in group],
            hovertemplate="trial %{x}: objective %{y:.4g}, %{text}<extra></extra>"))
    best_x, best_y, leader = [], [], None
    for t in done:
        if leader is None or (t.user_attrs["result"]["failures"], t.value) < (
                leader.user_attrs["result"]["failures"], leader.value):
            leader = t
        best_x.append(t.number)
        best_y.append(leader.value)
    fig.add_trace(go.Scatter(x=best_x, y=best_y, mode="lines", name="best so far",
                             line={"color": html_report.COLORS[2], "shape": "hv"}))
    fig.update_layout(title="Objective per trial", xaxis_title="trial",
                      yaxis_title="worst lurch / C + worst energy / E", height=420,
                      template="plotly_white", legend={"orientation": "h", "y": -0.2})
    failing = go.Figure(go.Bar(x=[t.number for t in done],
                               y=[t.user_attrs["result"]["failures"] for t in done],
                               marker={"color": html_report.COLORS[3]}))
    failing.update_layout(title="Launches that break a constraint, per trial",
                          xaxis_title="trial", yaxis_title="launches", height=320,
                          template="plotly_white")
    axes = report.axes
    values = make_subplots(rows=len(axes), cols=1, shared_xaxes=True,
                           subplot_titles=[f"{a.name} [{a.unit}]" if a.unit else a.name
                                           for a in axes])
    for k, axis in enumerate(axes, start=1):
        values.add_trace(go.Scatter(
            x=[t.number for t in done], y=[t.user_attrs["settings"][axis.name] for t in done],
            mode="markers", name=axis.name, showlegend=False,
            marker={"color": [html_report.COLORS[0] if t.user_attrs["result"]["failures"] == 0 else
                              html_report.COLORS[3] for t in done], "size": 6}), row=k, col=1)
        if axis.log:
            values.update_yaxes(type="log", row=k, col=1)
    values.update_layout(title="Settings tried (blue: meets the constraints)",
                         height=160 * len(axes) + 80, template="plotly_white")
    return [figures.html(fig, "plot-objective"), figures.html(failing, "plot-failures"),
            figures.html(values, "plot-settings")]


def write(path: Path, report: Report) -> Path:
    """tune.html: the judgement table, the best settings, the trial plots, every trial."""
    figures = html_report.Figures()
    start = report.first.user_attrs["settings"] if report.first is not None else {}
    best = report.best.user_attrs["settings"]
    body = [f"<p><code>{html.escape(report.command)}</code>: {len(report.trials)} trials in "
            f"the study, this call {report.launches} launches in {report.elapsed:.1f} s "
            f"({html.escape(report.where)}).</p>",
            "<h2>Judgement: tuning and held-out draws</h2>",
            html_report.table(["", *(t for _, t, _ in FIGURES)],
                              [[label, *_cells(r)] for label, r in report.rows()]),
            "<h2>Best settings</h2>",
            html_report.table(["setting", "start", "tuned", "searched", "unit"], [
                [a.name, f"{start[a.name]:g}" if a.name in start else "n/a",
                 f"{best[a.name]:g}", f"{a.low:g}..{a.high:g}" + (" (log)" if a.log else ""),
                 a.unit] for a in report.axes]),
            "<h2>Trials</h2>", *_trial_figures(report, figures),
            f"<details><summary>Objective and constraints</summary><pre>"
            f"{html.escape(report.objective)}</pre></details>"]
    rows = []
    for t in report.trials:
        attrs = t.user_attrs
        rows.append([str(t.number), t.state.name,
                     *(f"{attrs['settings'][a.name]:g}" if "settings" in attrs else "n/a"
                       for a in report.axes),
                     str(attrs.get("result", {}).get("failures", "n/a")),
                     "n/a" if t.value is None else f"{t.value:.4f}"])
    body += ["<details><summary>Every trial</summary>",
             html_report.table(["trial", "state", *(a.name for a in report.axes),
                                "break a constraint", "objective"], rows),
             "</details>"]
    path.write_text(html_report.page("clutch-tune: controller calibration", body),
                    encoding="utf-8")
    return path
