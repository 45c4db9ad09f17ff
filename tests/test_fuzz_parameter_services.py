"""Fuzz of a node's parameter read services and of oversized set requests (hypothesis,
bounded): random ``get_parameters`` / ``describe_parameters`` / ``get_parameter_types`` /
``list_parameters`` requests (declared and unknown names, empty, NUL, non-ASCII and long
names, repeats up to beyond ``MAX_REQUEST_NAMES``, any uint64 depth) and set requests beyond
the bound, against one controller node in its own process.

Invariants: every request is answered within ``ANSWER_WITHIN``; an answer either holds one
entry per name, each what is in force (value, descriptor, type), or is empty (rclpy's answer
when a name is unknown, and the gate's to a request beyond its bounds); a list names only
declared parameters under the requested prefixes; an oversized set request is refused for
every parameter and changes nothing; the node is alive and answers afterwards."""

from __future__ import annotations

import time

import pytest
from conftest import ProbeNode, Processes, fresh_domain
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rcl_interfaces.msg import Parameter, ParameterValue
from rcl_interfaces.srv import (
    DescribeParameters,
    GetParameters,
    GetParameterTypes,
    ListParameters,
    SetParameters,
    SetParametersAtomically,
)

from clutch_msgs_config.ros_params import MAX_NAME_CHARS, MAX_REQUEST_NAMES

pytestmark = pytest.mark.ros

NODE = "clutch_controller"
ANSWER_WITHIN = 2.0   # s per request on a busy machine (a refused 10^5-name one takes < 0.1)
SERVICES = {"get_parameters": GetParameters, "describe_parameters": DescribeParameters,
            "get_parameter_types": GetParameterTypes, "list_parameters": ListParameters,
            "set_parameters": SetParameters,
            "set_parameters_atomically": SetParametersAtomically}


class Node:
    """The node's parameter services, one client each, and what was in force at the start."""

    def __init__(self, probe: ProbeNode) -> None:
        self.probe = probe
        self.clients = {kind: probe.node.create_client(srv, f"/{NODE}/{kind}")
                        for kind, srv in SERVICES.items()}
        listed = self.call("list_parameters", ListParameters.Request(depth=0))
        self.names = list(listed.result.names)
        self.values = self.call("get_parameters", GetParameters.Request(names=self.names)).values
        self.descriptors = self.call("describe_parameters", DescribeParameters.Request(
            names=self.names)).descriptors
        self.types = self.call("get_parameter_types", GetParameterTypes.Request(
            names=self.names)).types
        assert len(self.values) == len(self.descriptors) == len(self.names) > 50

    def call(self, kind: str, request):
        client = self.clients[kind]
        assert self.probe.spin_until(client.service_is_ready, 30.0), f"no {kind}"
        future = client.call_async(request)
        assert self.probe.spin_until(future.done, ANSWER_WITHIN), f"{kind} did not answer"
        return future.result()


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    procs = Processes(fresh_domain(), tmp_path_factory.mktemp("fuzz_services"))
    probe = ProbeNode(procs.domain, "fuzz_probe")
    try:
        procs.start("controller", "clutch_controller", "controller_node")
        yield procs, Node(probe)
    finally:
        probe.close()
        procs.stop_all()


_ODD = st.sampled_from(["", ".", "..", "slip_pid.", "slip_pid..p", "a\x00b", "slip_pid\x00.p",
                        "\u00e9", "\u2603.\u2603", "/slip_pid/p", "*", "**", " slip_pid.p"])


@st.composite
def names(draw, declared: list[str]) -> list[str]:
    """A list of names: declared, odd, random or long, repeated up to beyond the bound."""
    one = st.one_of(st.sampled_from(declared), _ODD,
                    st.text(st.characters(blacklist_categories=("Cs",)), max_size=12),
                    st.integers(MAX_NAME_CHARS - 2, MAX_NAME_CHARS + 2).map(lambda n: "x" * n))
    base = draw(st.lists(one, max_size=6))
    repeat = draw(st.sampled_from([1, 1, 1, 2, MAX_REQUEST_NAMES // 2, MAX_REQUEST_NAMES,
                                   MAX_REQUEST_NAMES + 1, 5000]))
    return (base * repeat)[:draw(st.sampled_from([10 ** 9, MAX_REQUEST_NAMES,
                                                  MAX_REQUEST_NAMES + 1]))]


def _sent(requested: list[str]) -> list[str]:
    """The names as they reach the node: rclpy's client ends a string at its first NUL."""
    return [n.split("\x00", 1)[0] for n in requested]


def _fits(requested: list[str]) -> bool:
    return (len(requested) <= MAX_REQUEST_NAMES
            and all(len(n) <= MAX_NAME_CHARS for n in requested))


def _check_lookup(node: Node, kind: str, requested: list[str], answer: list) -> None:
    requested = _sent(requested)
    known = [n for n in requested if n in node.names]
    if not answer:   # empty: an unknown name or a request beyond the bounds
        assert len(known) < len(requested) or not _fits(requested) or not requested, (
            kind, requested[:5])
        return
    assert _fits(requested) and len(answer) == len(requested), (kind, len(answer))
    for name, got in zip(requested, answer, strict=True):
        index = node.names.index(name)
        want = {"get_parameters": node.values, "describe_parameters": node.descriptors,
                "get_parameter_types": node.types}[kind][index]
        assert got == want, (kind, name, got, want)


def _check_list(node: Node, request, result) -> None:
    prefixes = _sent(list(request.prefixes))
    if not _fits(prefixes):
        assert not result.names and not result.prefixes
        return
    for name in result.names:
        assert name in node.names, name
        assert not prefixes or any(name == p or name.startswith(p + ".")
                                   for p in prefixes), (name, prefixes[:5])


@settings(max_examples=120, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_random_parameter_requests_are_answered_with_what_is_in_force(node, data):
    procs, services = node
    kind = data.draw(st.sampled_from(list(SERVICES)), label="service")
    requested = data.draw(names(services.names), label="names")
    start = time.monotonic()
    if kind == "list_parameters":
        depth = data.draw(st.one_of(st.sampled_from([0, 1, 2, 3, 2 ** 64 - 1]),
                                    st.integers(0, 2 ** 64 - 1)), label="depth")
        request = ListParameters.Request(prefixes=requested, depth=depth)
        _check_list(services, request, services.call(kind, request).result)
    elif kind.startswith("set_parameters"):   # beyond the bound: refused, nothing changes
        requested = (requested[:4] or ["slip_pid.p"]) * (MAX_REQUEST_NAMES + 1)
        value = ParameterValue(type=data.draw(st.integers(0, 255)), double_value=0.5,
                               bool_value=True, integer_value=1)
        parameters = [Parameter(name=n, value=value) for n in requested]
        request = SERVICES[kind].Request(parameters=parameters)
        answer = services.call(kind, request)
        results = answer.results if kind == "set_parameters" else [answer.result]
        assert all(not r.successful and "at most" in r.reason for r in results), results[0]
    else:
        field = {"get_parameters": "values", "describe_parameters": "descriptors",
                 "get_parameter_types": "types"}[kind]
        answer = services.call(kind, SERVICES[kind].Request(names=requested))
        _check_lookup(services, kind, requested, list(getattr(answer, field)))
    assert time.monotonic() - start < ANSWER_WITHIN
    assert procs.started["controller"].poll() is None, procs.log("controller")


def test_after_the_fuzz_the_node_answers_with_its_values_unchanged(node):
    # runs after the property test in file order; alone it checks a fresh node
    procs, services = node
    now = services.call("get_parameters", GetParameters.Request(names=services.names))
    assert list(now.values) == list(services.values)
    assert procs.started["controller"].poll() is None
