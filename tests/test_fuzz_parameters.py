"""Fuzz of the parameter interfaces (hypothesis, bounded): random ``set_parameters`` requests
against running nodes, random and mutated parameter files through the loaders, and the
``clutch-param`` dump/load round trip.

Invariants: a node always answers and never dies; what is in force always passes the schema
(each value and the cross rules); a refused parameter, and every parameter of a refused
atomic request, keeps its value; an accepted one holds the requested value; nothing a request
does not name changes. A file is accepted with values the schema allows or refused with a
``ConfigError``, never another exception, within a bounded time."""

from __future__ import annotations

import contextlib
import itertools
import math
import struct
import time

import pytest
from conftest import ProbeNode, Processes, fresh_domain
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.parameter import parameter_value_to_python

from clutch_msgs_config.config import ConfigError, node_params
from clutch_msgs_config.params import SCHEMAS, check_consistency
from clutch_msgs_config.ros_params import RCLPY_PARAMETERS, check_setting
from clutch_msgs_config.schema import coerce
from launch_scripts.param import dump_text, parameters_from_file
from launch_scripts.rig import plan_rig

INT64_MIN, INT64_MAX = -2 ** 63, 2 ** 63 - 1
_files = itertools.count()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz_files")


def _new_file(folder, content: bytes):
    # a new name per example: the loaders cache a file by its name and modification time
    path = folder / f"example_{next(_files)}.yaml"
    path.write_bytes(content)
    return path


def _bits(value: float) -> bytes:
    return struct.pack("<d", value)


# --------------------------------------------------------------------------- dump and load
_DOUBLE_EDGES = [1e-05, 1e-4, 9.999999999999999e-05, 1e16, 9.999999999999998e15, -0.0, 0.0,
                 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
                 -1.7976931348623157e308, math.inf, -math.inf, math.nan, 0.1, 1e22, 123.0]
_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
    st.sampled_from(_DOUBLE_EDGES),
    st.integers(INT64_MIN, INT64_MAX), st.booleans(),
    st.text(st.characters(blacklist_categories=("Cs",)), max_size=12),
    st.sampled_from(["1e3", "1e-05", "true", "null", "~", "0x10", ".inf", "-0.0", "", "'",
                     "a: b", "[1, 2]", "*a", "&a x", "# no"]),
    st.lists(st.floats(allow_subnormal=True), min_size=1, max_size=4),
    st.lists(st.integers(INT64_MIN, INT64_MAX), min_size=1, max_size=4))


def _same(sent, got) -> bool:
    if isinstance(sent, float):
        both_nan = math.isnan(sent) and math.isnan(got) if isinstance(got, float) else False
        return isinstance(got, float) and (both_nan or _bits(sent) == _bits(got))
    if isinstance(sent, list):
        return len(sent) == len(got) and all(_same(a, b) for a, b in zip(sent, got,
                                                                          strict=True))
    return type(sent) is type(got) and sent == got


@settings(max_examples=300, deadline=None, derandomize=True)
@given(values=st.lists(_VALUES, min_size=1, max_size=6))
@example(values=_DOUBLE_EDGES)
def test_a_dump_loads_back_as_the_same_values(scratch, values):
    names = [f"group{i % 3}.value{i}" for i in range(len(values))]
    text = dump_text("/clutch_controller", zip(names, values, strict=True))
    messages = parameters_from_file(_new_file(scratch, text.encode()), "/clutch_controller")
    loaded = {m.name: parameter_value_to_python(m.value) for m in messages}
    assert set(loaded) == set(names), text
    for name, sent in zip(names, values, strict=True):
        got = loaded[name]
        got = list(got) if hasattr(got, "tolist") else got
        assert _same(sent, got), (name, sent, got, text)


# --------------------------------------------------------------------------- files
_NAMES = sorted({s.name for specs in SCHEMAS.values() for s in specs})
_SCALARS = st.one_of(
    st.floats(allow_subnormal=True), st.integers(-10, 10 ** 4),
    st.integers(INT64_MIN - 10, INT64_MAX + 10), st.integers(10 ** 300, 10 ** 320),
    st.booleans(), st.none(), st.text(max_size=8),
    st.sampled_from(["driveline", "lockstep", "realtime", "decoupling", "exponential"]))
_TREES = st.recursive(_SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4),
    st.dictionaries(st.one_of(st.sampled_from(["p", "i", "vehicle", "slip_pid", "mass"]),
                              st.text(max_size=6)), inner, max_size=4)), max_leaves=12)
_SECTIONS = st.sampled_from(["/**", "clutch_plant", "/clutch_controller", "/**/clutch_plant",
                             "/*", "/rig1/clutch_plant", "other_node", "/**/*"])
_HOSTILE_FRAGMENTS = st.sampled_from([
    "&a ", "*a", "*b", "<<: *a\n", "[" * 40, "{k: " * 40, "\xff".encode("latin-1"), "\x00",
    "1" + "0" * 320, "9" * 5000, "!!python/object/apply:os.system ['true']", "!!binary AAAA",
    "? ", "---\n", "...\n", "%YAML 1.1\n", "\t", "\r", "\ufeff", "\u2028", ": ", "- ", "#",
    "'", '"', "\\", "&a [*a]", "&a {x: *a}", "0b" + "1" * 200, "1e309", ".nan", "-.inf"])


@st.composite
def parameter_files(draw) -> bytes:
    """A parameter file: sections of real and random names with random values, written
    as YAML, then perhaps mutated (fragments inserted, bytes cut or changed)."""
    import yaml

    body = {}
    for section in draw(st.lists(_SECTIONS, min_size=1, max_size=3, unique=True)):
        params = draw(st.dictionaries(st.one_of(st.sampled_from(_NAMES), st.text(max_size=8)),
                                      _TREES, max_size=6))
        body[section] = {"ros__parameters": params}
    text = yaml.safe_dump(body, allow_unicode=True).encode()
    for _ in range(draw(st.integers(0, 3))):
        at = draw(st.integers(0, len(text)))
        action = draw(st.sampled_from(["insert", "cut", "byte"]))
        if action == "insert":
            fragment = draw(_HOSTILE_FRAGMENTS)
            fragment = fragment if isinstance(fragment, bytes) else fragment.encode()
            text = text[:at] + fragment + text[at:]
        elif action == "cut":
            text = text[:at] + text[at + draw(st.integers(1, 20)):]
        else:
            text = text[:at] + bytes([draw(st.integers(0, 255))]) + text[at + 1:]
    return text


def _accepted_values_pass_the_schema(node: str, values: dict) -> None:
    specs = {s.name: s for s in SCHEMAS[node]}
    for name, value in values.items():
        assert check_setting(specs[name], coerce(specs[name], value)) is None, (name, value)
    assert check_consistency(values) is None


@settings(max_examples=250, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(content=parameter_files())
def test_a_random_parameter_file_is_accepted_within_the_schema_or_refused(scratch, content):
    path = _new_file(scratch, content)
    for node in SCHEMAS:
        started = time.monotonic()
        with contextlib.suppress(ConfigError):
            _accepted_values_pass_the_schema(node, node_params(node, [path]))
        assert time.monotonic() - started < 3.0, "the loader's work is bounded"
    with contextlib.suppress(ConfigError):  # clutch-rig's plan: both nodes, the scenario
        plan_rig(params_files=[path])
    with contextlib.suppress(ConfigError):  # clutch-param load
        parameters_from_file(path, "/clutch_controller")


# --------------------------------------------------------------------------- requests
class Services:
    """One node's set and get services, each with one client (a client per call would make
    DDS discover a new pair of endpoints each time)."""

    def __init__(self, probe: ProbeNode, node: str) -> None:
        self.probe = probe
        self.clients = {kind: probe.node.create_client(srv, f"/{node}/{kind}") for kind, srv in (
            ("set_parameters", SetParameters),
            ("set_parameters_atomically", SetParametersAtomically),
            ("get_parameters", GetParameters))}

    def call(self, kind: str, request, timeout: float = 10.0):
        client = self.clients[kind]
        assert self.probe.spin_until(client.service_is_ready, 30.0), f"no {kind}"
        future = client.call_async(request)
        assert self.probe.spin_until(future.done, timeout), f"{kind} did not answer"
        return future.result()

    def values(self, names: list[str]) -> dict:
        response = self.call("get_parameters", GetParameters.Request(names=names))
        assert len(response.values) == len(names), "a name of the schema is not declared"
        out = {}
        for name, value in zip(names, response.values, strict=True):
            python = parameter_value_to_python(value)
            out[name] = list(python) if hasattr(python, "tolist") else python
        return out


NODES = {"clutch_controller": ("clutch_controller", "controller_node", ()),
         "clutch_plant": ("clutch_plant", "plant_node",
                          ("--ros-args", "-p", "time_mode:=lockstep"))}


@pytest.fixture(scope="module")
def running_nodes(tmp_path_factory):
    """Each node alone on a domain of its own (together they would run a rig, and a fuzzed
    ``stop_time`` would end the plant as it should)."""
    started: list[tuple[Processes, ProbeNode]] = []
    services = {}
    try:
        for node, (package, executable, args) in NODES.items():
            procs = Processes(fresh_domain(), tmp_path_factory.mktemp(f"fuzz_{node}"))
            started.append((procs, ProbeNode(procs.domain, "fuzz_probe")))
            procs.start(node, package, executable, *args)
            services[node] = (procs, Services(started[-1][1], node))
        yield services
    finally:
        for procs, probe in started:
            probe.close()
            procs.stop_all()


_DECLARED_TYPE = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
                  float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
                  list: ParameterType.PARAMETER_DOUBLE_ARRAY}
_TEXT = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"),
                max_size=10)


def _plausible_value(spec, draw) -> ParameterValue:
    """The type ``spec`` declares (an integer for a double now and then) and a value in its
    range or choices: what a careless user sends."""
    if spec.kind is float or spec.kind is list:
        low = spec.min if spec.min is not None else -1e6
        high = spec.max if spec.max is not None else 1e6
        doubles = st.floats(low, high)
        if spec.kind is list:
            return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                                  double_array_value=draw(st.lists(doubles, min_size=1,
                                                                   max_size=6)))
        if draw(st.integers(0, 4)) == 0:
            return ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                  integer_value=draw(st.integers(math.ceil(low),
                                                                 math.floor(high))))
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=draw(doubles))
    if spec.kind is int:
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=draw(
            st.integers(int(spec.min if spec.min is not None else -100),
                        int(spec.max if spec.max is not None else 100))))
    if spec.kind is str:
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=draw(
            st.sampled_from(spec.choices) if spec.choices else _TEXT))
    return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=draw(st.booleans()))


def _hostile_value(spec, draw) -> ParameterValue:
    """A ParameterValue of any type code (valid or not), every field filled, with values
    near and far from what ``spec`` (None: an rclpy parameter or an unknown name) allows."""
    code = draw(st.one_of(st.integers(0, 9), st.integers(0, 255)))
    if spec is not None and draw(st.booleans()):
        code = _DECLARED_TYPE[spec.kind]
    low = spec.min if spec is not None and spec.min is not None else -1e3
    high = spec.max if spec is not None and spec.max is not None else 1e3
    doubles = st.one_of(st.floats(low, high), st.floats(allow_subnormal=True),
                        st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 5e-324]))
    integers = st.one_of(st.integers(int(max(low, INT64_MIN)), int(min(high, INT64_MAX))),
                         st.integers(INT64_MIN, INT64_MAX))
    texts = st.one_of(st.sampled_from(list(spec.choices) if spec and spec.choices else ["x"]),
                      _TEXT)
    return ParameterValue(
        type=code, bool_value=draw(st.booleans()), integer_value=draw(integers),
        double_value=draw(doubles), string_value=draw(texts),
        byte_array_value=[bytes([b]) for b in draw(st.binary(max_size=3))],
        bool_array_value=draw(st.lists(st.booleans(), max_size=3)),
        integer_array_value=draw(st.lists(integers, max_size=3)),
        double_array_value=draw(st.lists(doubles, max_size=6)),
        string_array_value=draw(st.lists(texts, max_size=2)))


@st.composite
def set_requests(draw, node: str) -> tuple[bool, list]:
    """(atomic, parameters): two in three plausible (live names of the schema, the declared
    type, values in range), the others hostile (any name, any type code, any value); either
    may name a parameter twice."""
    specs = {s.name: s for s in SCHEMAS[node]}
    live = sorted(name for name, spec in specs.items() if not spec.read_only)
    if draw(st.integers(0, 2)) > 0:
        chosen = draw(st.lists(st.sampled_from(live), min_size=1, max_size=3, unique=True))
        make = _plausible_value
    else:
        names = st.one_of(st.sampled_from(sorted(specs)), st.sampled_from(RCLPY_PARAMETERS),
                          st.sampled_from(["", "no_such", "slip_pid", "vehicle.mass.x", "/x"]),
                          _TEXT)
        chosen = draw(st.lists(names, max_size=6))
        make = _hostile_value
    if chosen and draw(st.integers(0, 4)) == 0:
        chosen.append(draw(st.sampled_from(chosen)))  # a name twice
    parameters = [Parameter(name=n, value=make(specs.get(n), draw)) for n in chosen]
    return draw(st.booleans()), parameters


def _schema_holds(node: str, values: dict) -> None:
    specs = {s.name: s for s in SCHEMAS[node]}
    for name, spec in specs.items():
        assert check_setting(spec, values[name]) is None, (name, values[name])
    assert check_consistency(values) is None


def _requested(spec, message) -> object:
    value = parameter_value_to_python(message.value)
    value = list(value) if hasattr(value, "tolist") else value
    return coerce(spec, value) if spec is not None else value


def _fuzz_node(running_nodes, node: str, request) -> None:
    procs, svc = running_nodes[node]
    atomic, parameters = request
    names = [s.name for s in SCHEMAS[node]] + list(RCLPY_PARAMETERS)
    before = svc.values(names)
    if atomic:
        result = svc.call("set_parameters_atomically",
                          SetParametersAtomically.Request(parameters=parameters)).result
        results = [result] * len(parameters)
    else:
        results = list(svc.call("set_parameters",
                                SetParameters.Request(parameters=parameters)).results)
        assert len(results) == len(parameters)
    assert procs.started[node].poll() is None, procs.log(node)[-2000:]
    assert not any("failed on this request" in r.reason for r in results), results
    after = svc.values(names)
    _schema_holds(node, after)
    changed = sum(not _same(before[n], after[n]) for n in names)
    event(f"{'atomic' if atomic else 'one by one'}: {min(changed, 2)} value(s) changed")
    specs = {s.name: s for s in SCHEMAS[node]}
    counts = {p.name: sum(q.name == p.name for q in parameters) for p in parameters}
    named = {p.name for p in parameters}
    for name in names:
        if name not in named:
            assert _same(before[name], after[name]), (name, before[name], after[name])
    for param, result in zip(parameters, results, strict=True):
        if param.name not in before:
            assert not result.successful, (param.name, result)  # unknown names are refused
            continue
        if not result.successful or (atomic and not all(r.successful for r in results)):
            assert _same(before[param.name], after[param.name]), (param.name, result.reason)
        elif counts[param.name] == 1:
            requested = _requested(specs.get(param.name), param)
            if result.reason.endswith("read-only; unchanged"):  # -0.0 for a read-only 0.0
                assert requested == after[param.name], (param.name, requested, after[param.name])
            else:
                assert _same(requested, after[param.name]), (
                    param.name, result.reason, after[param.name])
        else:
            raise AssertionError(f"{param.name} named twice was accepted: {result}")


@pytest.mark.ros
@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(request=set_requests("clutch_controller"))
def test_random_set_requests_leave_the_controller_answering_within_its_schema(
        running_nodes, request):
    _fuzz_node(running_nodes, "clutch_controller", request)


@pytest.mark.ros
@settings(max_examples=120, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(request=set_requests("clutch_plant"))
def test_random_set_requests_leave_the_plant_answering_within_its_schema(
        running_nodes, request):
    _fuzz_node(running_nodes, "clutch_plant", request)
