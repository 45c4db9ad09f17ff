"""``clutch-report``: the offline report of recorded runs, as text, JSON, PNG figures and an
HTML page.

``clutch-report BAG [BAG ...] [-o DIR] [--json FILE]`` prints a readable summary of each bag
(launch metrics, the gains in force at start and every recorded change, samples lost in
gaps of ``seq``, damaged chunks, a clock that never advanced), writes the same as JSON and
draws PNG figures like the paper's: speeds, slip against its reference, and the two torque
commands, with lost samples shaded. Two or more bags are drawn on the same axes and
tabulated side by side (before/after a gain change).

This module is the command on top of the report's model (``run_report.analyse``) and its
views (``report_text``, ``report_plots``, ``html_report``); it also gives the names other
code uses from the report (``analyse``, ``RunReport``, ``LabelledTable``, ``no_kill_note``,
``plot``). Outputs go to ``-o DIR`` (default: the first bag's folder; when that cannot be
written, e.g. a read-only bag, to ``./<bag>_report``). A bad bag gets one line on stderr and
exit code 2; outputs that cannot be written (a full disk, a missing plotting library) get one
line and exit code 1.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from clutch_analysis import html_report
from clutch_analysis.forked import InChild
from clutch_analysis.report_plots import plot
from clutch_analysis.report_text import format_comparison, format_report
from clutch_analysis.run_report import RunReport, analyse, no_kill_note
from clutch_analysis.run_trace import LabelledTable, ReportError
from clutch_bag.bag import BagError, write_error_reason
from clutch_msgs_config.console import quiet_on_closed_stdout

__all__ = ["LabelledTable", "RunReport", "analyse", "build_parser", "main", "no_kill_note",
           "plot", "preload", "preload_plotting", "write_json"]

EXIT_BAD_BAG = 2
EXIT_OUTPUT_FAILED = 1


def write_json(path: Path, reports: Sequence[RunReport]) -> None:
    """report.json, written whole or not at all (OSError when it cannot be)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps([r.as_dict() for r in reports], indent=2))
        tmp.replace(path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _write_page(reports: Sequence[RunReport], out_dir: Path) -> Path:
    """report.html (comparison.html for several runs), written whole or not at all."""
    page = out_dir / ("report.html" if len(reports) == 1 else "comparison.html")
    tmp = out_dir / f".{page.name}.tmp"
    try:
        if len(reports) == 1:
            html_report.write_report(reports[0], tmp)
        else:
            html_report.write_comparison(reports, tmp)
        tmp.replace(page)
    except Exception:  # OSError, or an ImportError of the plotting library half-way
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return page


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch-report",
                                     description="Launch metrics and plots of recorded runs.")
    parser.add_argument("bags", nargs="+", help="bag folders (or .mcap files)")
    parser.add_argument("-o", "--output", help="folder for the PNG figures and report.json "
                        "(default: the first bag's folder, or ./<bag>_report when that "
                        "cannot be written)")
    parser.add_argument("--json", help="write the JSON report here instead")
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--no-html", action="store_true", help="no report.html / "
                        "comparison.html (self-contained pages with interactive plots)")
    return parser


def preload() -> None:
    """Load ahead of time what a report takes longest to load (``report_worker``): the
    compiled metrics from numba's cache, then the plotting libraries (``preload_plotting``)."""
    from clutch_analysis.batch_metrics import warm_up

    warm_up()
    preload_plotting()


def preload_plotting() -> None:
    """Import and warm up what ``plot`` and the HTML page use ahead of time (``report_worker``:
    the imports, and the lazy imports and font loading of a first figure, are most of a small
    report's time); a missing package is left for the stage that needs it to report."""
    import io

    with contextlib.suppress(ImportError):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(2, 1))
        ax.plot([0.0, 1.0], [0.0, 1.0], label="warm-up")
        ax.axvspan(0.2, 0.3, alpha=0.2)
        ax.legend()
        fig.savefig(io.BytesIO(), format="png")
        plt.close(fig)
    with contextlib.suppress(ImportError):
        import plotly.graph_objects as go

        fig = go.Figure(go.Scatter(x=[0.0, 1.0], y=[0.0, 1.0], mode="lines"))
        fig.add_vrect(x0=0.2, x1=0.3, opacity=0.15, line_width=0)
        fig.add_vline(x=0.5, annotation_text="warm-up")
        fig.update_layout(title="warm-up", template="plotly_white")
        fig.to_html(full_html=False, include_plotlyjs=False)


def _writable(folder: Path) -> bool:
    return folder.is_dir() and os.access(folder, os.W_OK) and not _read_only(folder)


def _read_only(folder: Path) -> bool:
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except OSError:
        return True


@quiet_on_closed_stdout
def main(args: list[str] | None = None) -> int:
    options = build_parser().parse_args(args)
    reports = []
    for path in options.bags:
        try:
            reports.append(analyse(path))
        except (BagError, ReportError, ValueError) as exc:
            print(f"clutch-report: {exc}", file=sys.stderr)
            return EXIT_BAD_BAG
    for report in reports:
        print(format_report(report))
        for warning in report.warnings:
            print(f"clutch-report: WARNING: {report.bag}: {warning}", file=sys.stderr)
    if len(reports) > 1:
        print("\n" + format_comparison(reports))
    first = reports[0].bag
    if options.output:
        out_dir = Path(options.output)
    else:
        out_dir = first if first.is_dir() else first.parent
        if not _writable(out_dir):
            fallback = Path.cwd() / f"{first.stem if first.is_file() else first.name}_report"
            print(f"clutch-report: {out_dir} is not writable; outputs go to {fallback}",
                  file=sys.stderr)
            out_dir = fallback
    json_path = Path(options.json) if options.json else out_dir / "report.json"
    written = [json_path]
    page = None
    stage = "report.json"
    try:
        write_json(json_path, reports)
        # drawn in a forked child while this process writes the page (forked.py)
        figures = None if options.no_plots else InChild(plot, reports, out_dir)
        page_error: Exception | None = None
        if not options.no_html:  # while the figures are drawn
            try:
                page = _write_page(reports, out_dir)
            except (OSError, ImportError) as exc:
                page_error = exc
        if figures is not None:
            stage = "figures"
            written += figures.result()
        if page_error is not None:
            stage = "report.html"
            raise page_error
    except OSError as exc:
        where = exc.filename or out_dir
        print(f"clutch-report: outputs not written: {where}: {write_error_reason(exc)} "
              f"({exc.strerror or exc}); the report above is complete", file=sys.stderr)
        return EXIT_OUTPUT_FAILED
    except ImportError as exc:  # an install without the package's Python dependencies
        module = (exc.name or str(exc)).split(".")[0]
        print(f"clutch-report: {stage} not written: Python module {module!r} is missing "
              f"(install the dependencies: README, 'On a ROS 2 install'); written: "
              f"{', '.join(str(p) for p in written)}; the report above is complete",
              file=sys.stderr)
        return EXIT_OUTPUT_FAILED
    print(f"\nreport: {json_path}")
    for figure in written[1:]:
        print(f"figure: {figure}")
    if page is not None:
        print(f"page: {page}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
