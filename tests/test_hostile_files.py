"""Hostile parameter files through the loaders: ``clutch-sim``, ``clutch-rig``, ``plant_node
--ros-args --params-file`` and ``clutch-param load``. A file that is not UTF-8, nested too
deep, too large, a bomb of YAML aliases or an integer beyond 64 bits ends each tool with one
line on stderr naming the file (and the key where there is one) and exit code 2: never a
traceback, never a hang, never a node that starts anyway."""

from __future__ import annotations

import subprocess
import time

import pytest

from clutch_msgs_config.config import ConfigError, load_scenario, node_params, read_params_file

SECTION = "/**:\n  ros__parameters:\n"  # every node: the plant, the controller, clutch-param


def _alias_bomb_of_names(levels: int = 8) -> str:
    """~0.9 kB whose aliases expand to 10**(levels + 1) parameter names."""
    lines = [SECTION + "    b0: &b0 {" + ", ".join(f"k{i}: 1" for i in range(10)) + "}"]
    for n in range(1, levels + 1):
        lines.append(f"    b{n}: &b{n} {{" + ", ".join(f"k{i}: *b{n - 1}" for i in range(10))
                     + "}")
    return "\n".join(lines) + "\n"


def _alias_bomb_of_values(levels: int = 8) -> str:
    """A list value whose aliases expand to 10**levels numbers."""
    lines = ["anchors:", "  l0: &l0 [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]"]
    for n in range(1, levels + 1):
        lines.append(f"  l{n}: &l{n} [" + ", ".join([f"*l{n - 1}"] * 10) + "]")
    return "\n".join(lines) + f"\n{SECTION}    vehicle: {{gear_ratios: *l{levels}}}\n"


HOSTILE: dict[str, tuple[bytes, tuple[str, ...]]] = {
    # the words the one line must hold besides the file's name
    "non_utf8_comment": (
        ("# r\xe9glage du v\xe9hicule\n" + SECTION + "    vehicle: {mass: 1200.0}\n")
        .encode("latin-1"), ("not UTF-8", "line 1")),
    "list_nested_500_deep": (
        (SECTION + "    vehicle: {mass: " + "[" * 500 + "1.0" + "]" * 500 + "}\n").encode(),
        ("nested deeper than",)),
    "mapping_nested_500_deep": (
        (SECTION + "    vehicle: " + "{a: " * 500 + "1.0" + "}" * 500 + "\n").encode(),
        ("nested deeper than",)),
    "1e309_written_as_an_integer": (
        (SECTION + "    vehicle: {mass: 1" + "0" * 309 + "}\n").encode(),
        ("vehicle.mass", "beyond a 64-bit integer")),
    "1e309_as_an_integer_in_a_list": (
        (SECTION + "    vehicle: {gear_ratios: [3.5, 1" + "0" * 309 + "]}\n").encode(),
        ("vehicle.gear_ratios", "beyond a 64-bit integer")),
    "integer_of_5000_digits": (
        (SECTION + "    vehicle: {mass: " + "9" * 5000 + "}\n").encode(),
        ("beyond a 64-bit integer",)),
    "integer_key_of_20000_bits": (
        (SECTION + "    ? 0b" + "1" * 20000 + "\n    : 1.0\n").encode(),
        ("beyond a 64-bit integer",)),
    "section_of_3000_wildcards": (  # an explicit key: a plain one is limited to 1024 chars
        ("? /" + "**/" * 3000 + "clutch_plant\n: ros__parameters:\n    no_such: 1\n"
         ).encode(), ()),
    "alias_bomb_of_names": (_alias_bomb_of_names().encode(), ("alias",)),
    "alias_bomb_of_values": (_alias_bomb_of_values().encode(), ("alias",)),
    "larger_than_a_parameter_file": (
        (SECTION + "    vehicle: {mass: 1200.0}\n" + "# padding\n" * 250_000).encode(),
        ("larger than",)),
}

TIMEOUT = 30.0  # s a tool may take to refuse a file (a start with numba and DDS takes ~2 s)


def _commands(procs, path) -> dict[str, list[str]]:
    runs = procs.log_dir / "runs"
    return {
        "clutch-sim": [*procs.command("clutch_sim", "clutch-sim"), "--params-file", str(path),
                       "--duration", "0.1"],
        "clutch-rig": [*procs.command("launch_scripts", "clutch-rig"), "--params-file",
                       str(path), "--runs-dir", str(runs), "--domain-id", str(procs.domain),
                       "--duration", "0.1"],
        "plant_node": [*procs.command("clutch_plant", "plant_node"), "--ros-args",
                       "--params-file", str(path), "-p", "time_mode:=lockstep"],
        "clutch-param load": [*procs.command("launch_scripts", "clutch-param"), "load",
                              "/clutch_controller", str(path)],
    }


@pytest.mark.parametrize("case", list(HOSTILE))
def test_a_hostile_parameter_file_ends_every_loader_with_one_line(procs, tmp_path, case):
    content, words = HOSTILE[case]
    path = tmp_path / f"{case}.yaml"
    path.write_bytes(content)
    started = time.monotonic()
    running = {tool: subprocess.Popen(args, env=procs.env, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True,
                                      start_new_session=True)
               for tool, args in _commands(procs, path).items()}
    outcomes = {}
    try:
        for tool, proc in running.items():
            left = max(0.1, TIMEOUT - (time.monotonic() - started))
            try:
                out, err = proc.communicate(timeout=left)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, err = proc.communicate()
                outcomes[tool] = f"still running after {TIMEOUT} s"
                continue
            lines = [line for line in err.splitlines() if line.strip()]
            if proc.returncode != 2 or len(lines) != 1 or "Traceback" in out + err:
                outcomes[tool] = f"exit {proc.returncode}, stderr {err[-600:]!r}"
            elif not all(w in lines[0] for w in (path.name, *words)):
                outcomes[tool] = f"the line lacks {words}: {lines[0]!r}"
    finally:
        for proc in running.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
    assert not outcomes, outcomes


@pytest.mark.parametrize("case", list(HOSTILE))
def test_the_loader_refuses_a_hostile_file_quickly_naming_it(tmp_path, case):
    content, words = HOSTILE[case]
    path = tmp_path / f"{case}.yaml"
    path.write_bytes(content)
    for node in ("clutch_plant",) if "wildcards" in case else ("clutch_plant",
                                                                "clutch_controller"):
        started = time.monotonic()
        with pytest.raises(ConfigError) as refused:
            node_params(node, [path])
        assert time.monotonic() - started < 2.0, "the loader's limits bound its work"
        assert all(w in str(refused.value) for w in (path.name, *words)), refused.value


def test_a_scenario_file_has_the_same_limits(tmp_path):
    cases = {
        "deep": ("name: deep\nplant: " + "{a: " * 500 + "1" + "}" * 500 + "\n").encode(),
        "latin1": "# pente \xe0 15 %\nname: latin1\n".encode("latin-1"),
        "torque": ("name: torque\nopen_loop: {engine_torque: 1" + "0" * 309 + "}\n").encode(),
        "bomb": (_alias_bomb_of_names().replace(SECTION, "name: bomb\nplant:\n")).encode(),
    }
    for name, content in cases.items():
        path = tmp_path / f"{name}.yaml"
        path.write_bytes(content)
        with pytest.raises(ConfigError, match=name):
            load_scenario(path)


def test_a_set_value_that_is_not_yaml_is_one_line(procs):
    # --set values are read with the same loader as the files
    result = procs.run([*procs.command("clutch_sim", "clutch-sim"), "--set",
                        "clutch_controller:slip_pid.p=[1,"])
    assert result.returncode == 2, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "slip_pid.p" in result.stderr, (
        result.stderr)


def test_clutch_param_set_of_a_value_nested_600_deep_is_one_line(procs):
    # `ros2 param set` types the value with PyYAML, which recurses per level
    result = procs.run([*procs.command("launch_scripts", "clutch-param"), "set",
                        "/clutch_controller", "slip_pid.p", "[" * 600 + "1" + "]" * 600])
    assert result.returncode == 1, result
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot be read" in lines[0], result.stderr
    assert "Traceback" not in result.stdout + result.stderr


# scalars PyYAML resolves but cannot build: its constructor raised ValueError or
# OverflowError past every loader (a traceback in each tool)
UNBUILDABLE: dict[str, bytes] = {
    "timestamp_of_month_13": (SECTION + "    slip_pid: {p: 2001-13-14}\n").encode(),
    "timestamp_of_year_0": (SECTION + "    vehicle: {mass: 0000-01-01}\n").encode(),
    "timestamp_offset_of_99_h": (SECTION + "    slip_pid: {p: 2001-12-14 21:59:43 +99:00}\n"
                                 ).encode(),
    "base_60_float_beyond_a_double": (SECTION + "    slip_pid: {p: " + ":".join(["59"] * 400)
                                      + ".5}\n").encode(),
}


@pytest.mark.parametrize("case", list(UNBUILDABLE))
def test_a_scalar_that_cannot_be_built_is_refused_at_its_line(tmp_path, case):
    path = tmp_path / f"{case}.yaml"
    path.write_bytes(UNBUILDABLE[case])
    for load in (lambda: node_params("clutch_controller", [path]),
                 lambda: load_scenario(path), lambda: read_params_file(path)):
        with pytest.raises(ConfigError, match=r"line 3, column \d+\): .* cannot be read as a "
                           "value") as refused:
            load()
        assert path.name in str(refused.value) and "\n" not in str(refused.value)


def test_a_scalar_that_cannot_be_built_ends_the_console_scripts_with_one_line(procs,
                                                                           tmp_path):
    path = tmp_path / "month_13.yaml"
    path.write_bytes(UNBUILDABLE["timestamp_of_month_13"])
    for args in ([*procs.command("clutch_sim", "clutch-sim"), "--params-file", str(path),
                  "--duration", "0.1"],
                 [*procs.command("launch_scripts", "clutch-param"), "load",
                  "/clutch_controller", str(path)]):
        result = procs.run(args)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1, result.stderr[-600:]
        assert path.name in lines[0] and "cannot be read as a value" in lines[0], lines


# the CAN tools read a signal map and a ros2 params file with the same bounded reader
CAN_HOSTILE = {
    "non_utf8": ("# r\xe9glage\nengine_speed: EngineData.EngineSpeed\n".encode("latin-1"),
                 "not UTF-8"),
    "nested_500_deep": (("engine_speed: " + "[" * 500 + "]" * 500 + "\n").encode(),
                        "nested deeper than"),
    "alias_bomb": (_alias_bomb_of_names().encode(), "alias"),
    "month_13": (b"engine_speed: 2001-13-14\n", "cannot be read as a value"),
}


@pytest.mark.parametrize("case", list(CAN_HOSTILE))
def test_the_can_tools_refuse_a_hostile_map_or_params_file_quickly(tmp_path, case):
    from clutch_can.importer import ImportError_, params_file_parameters
    from clutch_can.signal_map import SignalMapError, load_map

    content, words = CAN_HOSTILE[case]
    path = tmp_path / f"{case}.yaml"
    path.write_bytes(content)
    for load, error in ((load_map, SignalMapError), (params_file_parameters, ImportError_)):
        started = time.monotonic()
        with pytest.raises(error) as refused:
            load(path)
        assert time.monotonic() - started < 2.0, "the reader's limits bound its work"
        text = str(refused.value)
        assert path.name in text and words in text and "\n" not in text, text
