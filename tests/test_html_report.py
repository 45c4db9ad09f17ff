"""HTML pages of runs, sweeps and the Monte Carlo: written by the real commands, opened in a
real headless Chromium (Debian's chromium + chromedriver through selenium), offline, at a
desktop size and at a phone's; axes that do not magnify round-off (pages and PNGs)."""

from __future__ import annotations

import io
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from clutch_analysis import html_report, report
from clutch_bag.bag import BagWriter, qos_dict, typestore
from clutch_msgs_config import interface as itf
from clutch_sim import robustness, sweep
from clutch_sim.closed_loop import simulate

PLOTLY_JS = 4.5e6  # bytes of plotly.js every page inlines (4.8 MB in plotly 7.1)


def _array(labels, row) -> bytes:
    """A labelled Float64MultiArray, serialized as on the wire (rosbags' CDR)."""
    store = typestore()
    types = store.types
    msg = types[itf.FLOAT64_MULTI_ARRAY](
        layout=types["std_msgs/msg/MultiArrayLayout"](
            dim=[types["std_msgs/msg/MultiArrayDimension"](
                label=",".join(labels), size=len(labels), stride=len(labels))],
            data_offset=0),
        data=np.asarray(row, dtype=float))
    return bytes(store.serialize_cdr(msg, itf.FLOAT64_MULTI_ARRAY))


def _parameter_event(node: str, name: str, value: float, declared: bool = False) -> bytes:
    """A /parameter_events message: ``name`` changed, or ``declared`` (a node starting)."""
    store = typestore()
    types = store.types
    empty = {"bool_value": False, "integer_value": 0, "string_value": "",
             "byte_array_value": np.zeros(0, np.uint8), "bool_array_value": np.zeros(0, bool),
             "integer_array_value": np.zeros(0, np.int64), "double_array_value": np.zeros(0),
             "string_array_value": []}
    param = types["rcl_interfaces/msg/Parameter"](
        name=name, value=types["rcl_interfaces/msg/ParameterValue"](
            type=3, double_value=value, **empty))  # 3: PARAMETER_DOUBLE
    event = types["rcl_interfaces/msg/ParameterEvent"](
        stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), node=node,
        new_parameters=[param] if declared else [], deleted_parameters=[],
        changed_parameters=[] if declared else [param])
    return bytes(store.serialize_cdr(event, "rcl_interfaces/msg/ParameterEvent"))


def write_run_bag(path: Path, run, changes=()) -> Path:
    """A bag as the recorder writes one, from an offline run: state, command and controller
    status per sample, both nodes' parameters, and ``changes`` (time, name, value[,
    declared]) on /parameter_events."""
    trace = run.trace
    status = {"seq": None, "time": None, "slip_speed_ref": "slip_speed_ref",
              "engine_speed_ref": "engine_speed_ref", "locked": "locked"}
    with BagWriter(path) as writer:
        for topic in (itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC):
            writer.add_topic(topic, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
        writer.add_topic(itf.PARAMETER_EVENTS_TOPIC, "rcl_interfaces/msg/ParameterEvent")
        writer.add_parameters(f"/{itf.PLANT_NODE}", run.plant_values)
        writer.add_parameters(f"/{itf.CONTROLLER_NODE}", run.controller_values)
        pending = sorted(changes)
        for k, t in enumerate(trace["time"]):
            stamp = int(round(t * 1e9))
            while pending and pending[0][0] <= t:
                _, name, value, *declared = pending.pop(0)
                writer.write(itf.PARAMETER_EVENTS_TOPIC, stamp,
                             _parameter_event(f"/{itf.CONTROLLER_NODE}", name, value,
                                              *declared))
            values = {"seq": k, **{n: trace[n][k] for n in itf.STATE_LABELS
                                   if n in trace and n != "seq"}}
            state = [values.get(n, 0.0) for n in itf.STATE_LABELS]
            writer.write(itf.STATE_TOPIC, stamp, _array(itf.STATE_LABELS, state))
            command = [k, trace["engine_torque_cmd"][k], trace["clutch_torque_cmd"][k]]
            writer.write(itf.COMMAND_TOPIC, stamp, _array(itf.COMMAND_LABELS, command))
            row = [k if f == "seq" else t if f == "time" else
                   float(trace[status[f]][k]) if status.get(f) in trace else 0.0
                   for f in itf.CONTROLLER_STATUS_LABELS]
            writer.write(itf.CONTROLLER_STATUS_TOPIC, stamp,
                         _array(itf.CONTROLLER_STATUS_LABELS, row))
    return path


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    """report.html of one run, comparison.html of two, sweep.html, robustness.html: from
    the commands."""
    base = tmp_path_factory.mktemp("pages")
    paper = write_run_bag(base / "paper_gains", simulate("standard_launch"),
                          changes=[(1.0, "slip_pid.p", 1.6)])
    stiffer = write_run_bag(base / "slip_p_3", simulate(
        "standard_launch", controller_overrides={"slip_pid.p": 3.0}))
    assert report.main([str(paper), "-o", str(base / "one"), "--no-plots"]) == 0
    assert report.main([str(paper), str(stiffer), "-o", str(base / "two"), "--no-plots"]) == 0
    assert sweep.main(["--scenario", "gamma_5", "--param", "vehicle.gear=1,2", "--param",
                       "slip_reference.gamma=2,5", "--duration", "6",
                       "--out", str(base / "sweep")]) == 0
    assert robustness.main(["--runs", "3", "--out", str(base / "mc")]) == 0
    return {"report": base / "one" / "report.html",
            "comparison": base / "two" / "comparison.html",
            "sweep": base / "sweep" / "sweep.html",
            "robustness": base / "mc" / "robustness.html"}


def run_plots() -> set[str]:
    """The plots of a run's page: plate temperature too once the plant has it."""
    trace = simulate("standard_launch", duration=0.01).trace
    return {"plot-speeds", "plot-slip", "plot-torques"} | (
        {"plot-temperature"} if "plate_temperature" in trace else set())


# ---------------------------------------------------------------- page content, no browser
def test_envelope_keeps_every_blocks_extremes_and_the_spike():
    t = np.arange(200_000) * 1e-3
    y = np.sin(2 * np.pi * 0.3 * t)
    y[123_457] = 5.0                      # a one-sample spike (a lurch) must survive
    y[5_000:5_100] = np.nan               # a gap stays a gap
    x_shown, y_shown = html_report.envelope(t, y, max_points=4000)
    assert len(y_shown) <= 4000 + 100
    assert np.nanmax(y_shown) == 5.0 and x_shown[np.nanargmax(y_shown)] == t[123_457]
    assert np.nanmin(y_shown) == np.nanmin(y)
    assert np.all(np.diff(x_shown) > 0)
    # independent check: every block's min and max (computed here) is among the points shown
    block = int(np.ceil(2 * len(y) / 4000))
    shown = set(x_shown.tolist())
    for start in range(0, len(y) // block * block, block):
        chunk = y[start:start + block]
        if np.all(np.isnan(chunk)):
            continue
        assert t[start + np.nanargmax(chunk)] in shown
        assert t[start + np.nanargmin(chunk)] in shown


def test_report_page_holds_metrics_gains_changes_and_lockup(pages):
    text = pages["report"].read_text(encoding="utf-8")
    run = simulate("standard_launch")
    assert f"{run.metrics.t_lock:.4g} s" in text          # metrics table, with its unit
    assert "slip_pid.p" in text and "1.52" in text         # gains in force at start
    assert re.search(r"<td[^>]*>1\.000</td><td>/clutch_controller</td><td>slip_pid\.p</td>"
                     r"<td>1\.6</td>", text)                # the recorded change
    assert f"lock-up {run.metrics.t_lock:.3f} s" in text
    assert set(re.findall(r'<div class="plot" data-plot="([^"]+)"', text)) == run_plots()


def test_pages_inline_plotly_once_and_load_nothing(pages):
    for page in pages.values():
        text = page.read_text(encoding="utf-8")
        assert re.search(r'<meta name="viewport" content="width=device-width', text), page
        assert text.count("plotly.js v") == 1              # the library, inlined once
        assert not re.search(r"<script[^>]+src=", text)   # nothing fetched
        assert not re.search(r"<link[^>]+href=\"?https?:", text)
        assert PLOTLY_JS < len(text.encode()) < PLOTLY_JS + 2e6


def test_long_run_is_reduced_for_display_and_says_so(tmp_path):
    run = simulate("standard_launch", duration=12.0)          # 12,001 samples per signal
    bag = write_run_bag(tmp_path / "long", run)
    assert report.main([str(bag), "-o", str(tmp_path), "--no-plots"]) == 0
    text = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert "reduced for display" in text and "of 12001 samples" in text
    assert len(text.encode()) < PLOTLY_JS + 2e6


# ---------------------------------------------------------------- in a real browser
def _browser_binaries() -> tuple[str | None, str | None]:
    binary = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                   if shutil.which(n)), None)
    return binary, shutil.which("chromedriver")


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    binary, driver_path = _browser_binaries()
    if not (binary and driver_path):
        pytest.skip("no chromium + chromedriver here: `make test` installs Debian's chromium "
                    "and chromium-driver with apt-get, which this machine could not do")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for arg in ("--headless", "--no-sandbox", "--disable-gpu",
                "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--no-first-run", "--window-size=1280,2000",
                f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}"):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
    # offline: a page that needed the network would fail to draw and log an error
    driver.execute_cdp_cmd("Network.enable", {})
    driver.execute_cdp_cmd("Network.emulateNetworkConditions", {
        "offline": True, "latency": 0, "downloadThroughput": -1, "uploadThroughput": -1})
    yield driver
    driver.quit()


PLOTS_JS = """
return Array.from(document.querySelectorAll('div.plot')).map(d => {
  const gd = d.querySelector('.js-plotly-plot');
  const lines = gd ? Array.from(gd.querySelectorAll('.scatterlayer .trace path.js-line')) : [];
  const box = gd ? gd.getBoundingClientRect() : {width: 0, height: 0};
  return {id: d.dataset.plot, traces: gd && gd.data ? gd.data.length : 0,
          drawn: lines.filter(p => (p.getAttribute('d') || '').length > 20).length,
          width: box.width, height: box.height};
});
"""


def _not_blank(png: bytes) -> bool:
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    ink = np.any(np.abs(image - 255) > 30, axis=2).mean()   # share of non-white pixels
    colours = len(np.unique(image.reshape(-1, 3)[::7], axis=0))
    return ink > 0.02 and colours > 50


@pytest.mark.parametrize("page", ["report", "comparison", "sweep"])
def test_page_renders_every_plot_without_console_errors(browser, pages, page, tmp_path):
    from selenium.webdriver.support.ui import WebDriverWait

    plots = {f"plot-{k}" for k in sweep.PLOTTED} if page == "sweep" else run_plots()

    browser.get(pages[page].as_uri())
    WebDriverWait(browser, 30).until(
        lambda d: d.execute_script("return document.readyState") == "complete")
    WebDriverWait(browser, 30).until(
        lambda d: all(p["drawn"] > 0 for p in d.execute_script(PLOTS_JS)))
    rendered = browser.execute_script(PLOTS_JS)
    assert {p["id"] for p in rendered} == plots
    for p in rendered:
        assert p["drawn"] == p["traces"] > 0, p           # every curve drawn
        assert p["width"] > 300 and p["height"] > 200, p
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, errors
    png = browser.get_screenshot_as_png()
    (tmp_path / f"{page}.png").write_bytes(png)
    assert _not_blank(png)


def _report_process(bag: Path, out: Path) -> subprocess.Popen:
    """clutch-rig's report worker, started before its bag is closed."""
    return subprocess.Popen([sys.executable, "-m", "clutch_analysis.report_worker", str(bag), "-o",
                             str(out)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_report_worker_reports_after_go(tmp_path):
    bag = write_run_bag(tmp_path / "run", simulate("standard_launch", duration=1.0))
    process = _report_process(bag, tmp_path / "out")
    out, err = process.communicate("go\n", timeout=120)
    assert process.returncode == 0, err
    assert "report:" in out and (tmp_path / "out" / "report.html").exists()
    assert (tmp_path / "out" / "speeds.png").exists()


def test_a_report_worker_left_without_go_writes_nothing(tmp_path):
    bag = write_run_bag(tmp_path / "run", simulate("standard_launch", duration=1.0))
    process = _report_process(bag, tmp_path / "out")
    out, err = process.communicate("", timeout=120)   # the rig failed: input just ends
    assert (process.returncode, out, err) == (0, "", "")
    assert not (tmp_path / "out").exists()


def test_declarations_are_changes_only_when_they_change_a_value(tmp_path):
    run = simulate("standard_launch", duration=1.0)
    p = float(run.controller_values["slip_pid.p"])
    i = float(run.controller_values["slip_pid.i"])
    bag = write_run_bag(tmp_path / "run", run, changes=[
        (0.0, "slip_pid.p", p, True),         # the controller declaring what is in force
        (0.2, "slip_pid.i", i + 1.0, True),   # ... started again with another gain
        (0.4, "slip_pid.p", p + 0.5)])        # ros2 param set
    changes = [(round(c["log_time"], 3), c["name"], c["value"])
               for c in report.analyse(bag).changes]
    assert changes == [(0.2, "slip_pid.i", i + 1.0), (0.4, "slip_pid.p", p + 0.5)]


# ---------------------------------------------------------------- on a phone
PHONE = {"width": 390, "height": 844, "deviceScaleFactor": 3, "mobile": True}
LAYOUT_JS = """
const plots = Array.from(document.querySelectorAll('div.plot .js-plotly-plot'));
const tables = Array.from(document.querySelectorAll('table')).filter(t => t.offsetParent);
return {inner: window.innerWidth, scroll: document.documentElement.scrollWidth,
        plots: plots.map(p => ({id: p.id, width: p.getBoundingClientRect().width,
                                 drawn: !!p._fullLayout})),
        tables: tables.map(t => {
          const box = t.parentElement, wide = t.getBoundingClientRect().width;
          return {wide: wide, room: box.clientWidth,
                  scrolls: ['auto', 'scroll'].includes(getComputedStyle(box).overflowX)};
        })};
"""


@pytest.mark.parametrize("page", ["report", "comparison", "sweep", "robustness"])
def test_a_page_reads_on_a_phone(browser, pages, page):
    # a phone of 390 css px (3x): the page lays out at that width, nothing scrolls the page
    # sideways, plots take the width, a table wider than the screen scrolls in its own box
    from selenium.webdriver.support.ui import WebDriverWait

    browser.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", PHONE)
    try:
        browser.get(pages[page].as_uri())
        WebDriverWait(browser, 30).until(lambda d: d.execute_script(
            "return document.readyState") == "complete" and all(
            p["drawn"] for p in d.execute_script(LAYOUT_JS)["plots"]))
        layout = browser.execute_script(LAYOUT_JS)
    finally:
        browser.execute_cdp_cmd("Emulation.clearDeviceMetricsOverride", {})
    assert layout["inner"] == PHONE["width"], layout["inner"]   # the viewport is honoured
    assert layout["scroll"] <= PHONE["width"], layout["scroll"]
    assert layout["plots"]
    for plot in layout["plots"]:
        assert 0.85 * PHONE["width"] <= plot["width"] <= PHONE["width"], plot
    for table in layout["tables"]:
        assert table["wide"] <= table["room"] + 1 or table["scrolls"], table


# ---------------------------------------------------------------- axes and round-off
def _figure(text: str, plot_id: str) -> tuple[list, dict]:
    """The data and layout plotly is given for ``plot_id`` in a page."""
    start = re.search(r'Plotly\.newPlot\(\s*"' + re.escape(plot_id) + r'",\s*', text).end()
    decoder = json.JSONDecoder()
    data, end = decoder.raw_decode(text, start)
    layout, _ = decoder.raw_decode(text, re.compile(r",\s*").match(text, end).end())
    return data, layout


def _flat_sweep(path: Path) -> Path:
    """A sweep page whose lock-up time spreads by 1e-14 s over three gears (round-off) and
    whose energy really differs."""
    points = [{"vehicle.gear": g} for g in (1, 2, 3)]
    metrics = [{"t_lock": 1.782 + d, "dissipated_energy": e}
               for d, e in ((0.0, 3000.0), (1e-14, 3300.0), (-1e-14, 3600.0))]
    return html_report.write_sweep(["vehicle.gear"], points, metrics, path,
                                   plotted=["t_lock", "dissipated_energy"])


def test_a_round_off_spread_gets_a_range_around_its_value(tmp_path):
    text = _flat_sweep(tmp_path / "sweep.html").read_text(encoding="utf-8")
    _, layout = _figure(text, "plot-t_lock")
    low, high = layout["yaxis"]["range"]
    assert low < 1.782 < high and high - low >= 0.05 * 1.782   # not a 1e-14 s drop
    _, layout = _figure(text, "plot-dissipated_energy")
    assert "range" not in layout.get("yaxis", {})              # a real spread: autorange


def test_a_round_off_spread_draws_readable_ticks(browser, tmp_path):
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get(_flat_sweep(tmp_path / "sweep.html").as_uri())
    ticks_js = ("return Array.from(document.querySelectorAll("
                "'#plot-t_lock .ytick text')).map(t => t.textContent);")
    WebDriverWait(browser, 30).until(lambda d: d.execute_script(ticks_js))
    ticks = browser.execute_script(ticks_js)
    assert len(ticks) >= 3, ticks
    for tick in ticks:
        assert len(tick) <= 5, ticks                           # 1.75, 1.8, not 1.78200000001
    assert all(1.6 < float(t) < 1.9 for t in ticks), ticks


def test_sweep_pngs_draw_a_round_off_spread_on_a_readable_range(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    axes_seen = {}
    save = Figure.savefig

    def recording(fig, path, *args, **kwargs):
        fig.canvas.draw()
        ax = fig.axes[0]
        axes_seen[Path(path).stem] = (ax.get_ylim(), ax.yaxis.get_offset_text().get_text(),
                                      [t.get_text() for t in ax.get_yticklabels()])
        return save(fig, path, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", recording)
    gear = sweep.parse_axis("vehicle.gear=1,2,3")
    metrics = [{k: 10.0 * g for k in sweep.PLOTTED} | {"t_lock": 1.782 + d}
               for g, d in ((1, 0.0), (2, 1e-14), (3, -1e-14))]
    sweep.write_outputs([gear], [{gear: g} for g in (1, 2, 3)], metrics, tmp_path)
    (low, high), offset, labels = axes_seen["t_lock"]
    assert low < 1.782 < high and high - low >= 0.05 * 1.782, (low, high)
    assert offset == "" and all(len(t) <= 5 for t in labels), (offset, labels)
    (low, high), _, _ = axes_seen["lurch"]                    # 10, 20, 30: autoscaled
    assert low <= 10.0 and 30.0 <= high < 40.0


def test_flat_means_a_spread_within_a_billionth_of_the_magnitude():
    assert html_report.flat_range([1.782, 1.782 + 1e-14, np.nan]) == pytest.approx(
        (1.782 - 0.0891, 1.782 + 0.0891))
    assert html_report.flat_range([0.0, 5e-10]) == pytest.approx((-0.05, 0.05), abs=1e-9)
    assert html_report.flat_range([1e6, 1e6 + 1e-4]) is not None
    assert html_report.flat_range([1e6, 1e6 + 1e-2]) is None
    assert html_report.flat_range([1.0, 1.001]) is None
    assert html_report.flat_range([np.nan]) is None
