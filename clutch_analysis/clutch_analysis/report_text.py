"""The text view of a report: what ``clutch-report`` prints for one run, and several runs'
metrics side by side."""

from __future__ import annotations

from collections.abc import Sequence

from clutch_analysis.metrics import format_metrics
from clutch_analysis.run_report import RunReport


def format_report(report: RunReport) -> str:
    lines = [f"bag {report.bag}" + ("  [TRUNCATED: read up to its last whole chunk]"
                                    if report.truncated else "")]
    lines += [f"  WARNING: {w}" for w in report.warnings]
    lines += [f"  note: {p}" for p in report.problems]
    for name, gaps in report.lost.items():
        if gaps.samples:
            lines.append(f"  LOST {gaps.samples:,} {name} samples in {gaps.gaps:,} gap"
                         f"{'s' if gaps.gaps != 1 else ''} of seq")
    if report.recorder.get("stopped"):
        lines.append(f"  WARNING: the recorder says: {report.recorder['stopped']}")
    for key, value in report.recorder.items():
        if key.startswith("samples_lost:") and isinstance(value, int) and value:
            lines.append(f"  LOST {value:,} {key.partition(':')[2]} samples before the "
                         "recorder (gaps in DDS publication sequence numbers)")
    lines.append(format_metrics(report.metrics, "  launch metrics" + (
        f" (times from the plant's seq 0 at t = {report.time_origin:.3f} s)"
        if report.edges is not None and report.edges.start is not None else "")))
    grouped: dict[str, list[str]] = {}
    for name, why in report.partial.items():
        grouped.setdefault(why, []).append(name)
    for why, names in grouped.items():
        verdict, _, reason = why.partition(": ")
        lines.append(f"  {verdict.upper()}: {', '.join(names)} ({reason})")
    if report.gains:
        lines.append("  gains in force at start")
        for prefix in ("engine_pid", "slip_pid"):
            g = {k.split(".", 1)[1]: v for k, v in report.gains.items()
                 if k.startswith(prefix + ".")}
            if g:
                lines.append(f"    {prefix:<11} p {g.get('p')}  i {g.get('i')}  d {g.get('d')}"
                             f"  anti-windup {g.get('antiwindup_strategy')}")
        lines.append(f"    gamma       {report.gains.get('slip_reference.gamma')} 1/s")
    for c in report.changes:
        lines.append(f"  changed at {c['log_time']:.3f} s: {c['name']} = {c['value']}")
    return "\n".join(lines)


def format_comparison(reports: Sequence[RunReport]) -> str:
    """Metrics of several runs side by side."""
    names = [r.bag.name for r in reports]
    width = max(12, *(len(n) for n in names))
    lines = ["metric".ljust(22) + "".join(n.rjust(width + 2) for n in names)]
    for key in reports[0].metrics.as_dict():
        cells = []
        for r in reports:
            value = r.metrics.as_dict()[key]
            cells.append(("n/a" if value is None else f"{value:.4g}" if isinstance(value, float)
                          else str(value)).rjust(width + 2))
        lines.append(key.ljust(22) + "".join(cells))
    return "\n".join(lines)

