"""Parameter requests of any size, as any local process can send them to a node's parameter
services (what ``ros2 param get/describe/list/set`` send): every one is answered, the work a
request costs the node is bounded (``MAX_REQUEST_NAMES`` names, ``MAX_NAME_CHARS`` per name,
reasons quoting at most ``MAX_QUOTE_CHARS`` of what was sent), and the node keeps running.
Over DDS to a controller node in its own process; the bounds against the schemas offline."""

from __future__ import annotations

import time

import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import (
    DescribeParameters,
    GetParameters,
    GetParameterTypes,
    ListParameters,
    SetParameters,
    SetParametersAtomically,
)
from ros_helpers import get_param

from clutch_msgs_config.params import SCHEMAS
from clutch_msgs_config.ros_params import (
    MAX_NAME_CHARS,
    MAX_REASON_CHARS,
    MAX_REQUEST_NAMES,
    RCLPY_PARAMETERS,
)

NODE = "clutch_controller"
QUICK = 1.0   # s a refused request of 10^5 names may take, round trip (it took 2-6 s)
MANY = 100_000


def test_every_schema_fits_one_request():
    # ros2 param load sends a whole file in one request, ros2 param dump gets every name
    for node, specs in SCHEMAS.items():
        assert len(specs) + len(RCLPY_PARAMETERS) <= MAX_REQUEST_NAMES // 2, node
        assert max(len(s.name) for s in specs) <= MAX_NAME_CHARS // 4, node


def _double(value: float) -> ParameterValue:
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)


def _timed(probe, srv_type, service: str, request):
    start = time.monotonic()
    response = probe.call(srv_type, f"/{NODE}/{service}", request, timeout=30.0)
    return response, time.monotonic() - start


@pytest.mark.ros
def test_requests_of_any_size_and_name_are_answered_and_bounded(procs, probe):
    proc = procs.start("controller", "clutch_controller", "controller_node")
    assert get_param(probe, NODE, "slip_pid.p") is not None   # its services answer
    listed, _ = _timed(probe, ListParameters, "list_parameters",
                       ListParameters.Request(depth=2 ** 64 - 1))   # deepest uint64
    declared = list(listed.result.names)
    assert len(declared) == len(SCHEMAS[NODE]) + len(RCLPY_PARAMETERS), declared

    # 10^5 names: refused before they are looked up (the empty answer rclpy gives a name it
    # does not know); each held the node's only thread for 2-6 s
    for srv_type, service, request in [
            (GetParameters, "get_parameters", GetParameters.Request(names=["slip_pid.p"] * MANY)),
            (DescribeParameters, "describe_parameters",
             DescribeParameters.Request(names=["slip_pid.p"] * MANY)),
            (GetParameterTypes, "get_parameter_types",
             GetParameterTypes.Request(names=["slip_pid.p"] * MANY)),
            (ListParameters, "list_parameters",
             ListParameters.Request(prefixes=["slip_pid"] * MANY, depth=10 ** 9))]:
        response, took = _timed(probe, srv_type, service, request)
        assert took < QUICK, (service, took)
        fields = response.get_fields_and_field_types()
        assert all(not getattr(response, f) for f in fields if f != "result"), service
        if service == "list_parameters":
            assert not response.result.names, response.result

    # at the bound every name is looked up: a whole dump's get fits in one request
    names = (declared * (MAX_REQUEST_NAMES // len(declared) + 1))[:MAX_REQUEST_NAMES]
    got, _ = _timed(probe, GetParameters, "get_parameters", GetParameters.Request(names=names))
    assert len(got.values) == MAX_REQUEST_NAMES
    described, _ = _timed(probe, DescribeParameters, "describe_parameters",
                          DescribeParameters.Request(names=declared))
    assert [d.name for d in described.descriptors] == declared

    # names no parameter has: empty, NUL, non-ASCII, too long
    for name in ["", "slip\x00pid.p", "slip_pid.p\u00e9\u2603", "x" * (MAX_NAME_CHARS + 1)]:
        got, _ = _timed(probe, GetParameters, "get_parameters", GetParameters.Request(
            names=["slip_pid.p", name]))
        assert not got.values, name
    odd, _ = _timed(probe, ListParameters, "list_parameters", ListParameters.Request(
        prefixes=["", "\u2603", "x" * 10_000], depth=0))
    assert not odd.result.names, odd.result

    # a set request beyond the bound: every parameter refused with the reason, none applied
    before = get_param(probe, NODE, "slip_pid.p")
    request = [Parameter(name=f"n{i}", value=_double(1.0)) for i in range(MAX_REQUEST_NAMES)]
    request.append(Parameter(name="slip_pid.p", value=_double(before + 0.5)))
    results, _ = _timed(probe, SetParameters, "set_parameters",
                        SetParameters.Request(parameters=request))
    assert len(results.results) == len(request)
    assert all(not r.successful and f"at most {MAX_REQUEST_NAMES}" in r.reason
               for r in results.results), results.results[-1]
    atomic, _ = _timed(probe, SetParametersAtomically, "set_parameters_atomically",
                       SetParametersAtomically.Request(parameters=request))
    assert not atomic.result.successful and "at most" in atomic.result.reason
    assert get_param(probe, NODE, "slip_pid.p") == before

    # a reason quotes a bounded part of what was sent (a 10^6-character value or name)
    huge = "x" * 1_000_000
    for parameter in [Parameter(name="law", value=ParameterValue(
                          type=ParameterType.PARAMETER_STRING, string_value=huge)),
                      Parameter(name="slip_pid.p", value=ParameterValue(
                          type=ParameterType.PARAMETER_STRING_ARRAY,
                          string_array_value=[huge] * 3)),
                      Parameter(name="slip_pid.p", value=ParameterValue(
                          type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                          double_array_value=[1.0] * 100_000)),
                      Parameter(name="y" * MAX_NAME_CHARS, value=_double(1.0))]:
        result, _ = _timed(probe, SetParameters, "set_parameters",
                           SetParameters.Request(parameters=[parameter]))
        reason = result.results[0].reason
        assert not result.results[0].successful and 0 < len(reason) <= MAX_REASON_CHARS + 40, (
            parameter.name[:20], len(reason))

    # an atomic request of no parameter: successful, and says that nothing changed
    empty, _ = _timed(probe, SetParametersAtomically, "set_parameters_atomically",
                      SetParametersAtomically.Request(parameters=[]))
    assert empty.result.successful and "nothing changed" in empty.result.reason, empty.result

    assert proc.poll() is None, procs.log("controller")
    assert get_param(probe, NODE, "slip_pid.p") == before   # still answering, unchanged
    log = procs.log("controller")
    assert "refused a get_parameters request: the request holds 100,000 names" in log, log
