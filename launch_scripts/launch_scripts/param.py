"""``clutch-param``: ``ros2 param`` for machines without the ROS CLI.

``clutch-param set /clutch_controller slip_pid.p 2.0`` calls the node's ``set_parameters``
service exactly as ``ros2 param set`` does (the value is typed by rclpy's
``get_parameter_value``, as there: ``2`` is an integer and ``2.0`` a double, the rig's nodes
take an integer for a double; what is not YAML, e.g. ``[1,``, is a string); ``get``, ``list``,
``describe`` and ``dump`` call the other parameter services; ``load NODE FILE`` sends the
file's parameters for that node (and ``/**``) in one ``set_parameters`` request, as
``ros2 param load`` does, and ``dump`` writes the same nested layout as ``ros2 param dump``.
``load`` reads the file as the nodes read their parameter files (``clutch_msgs_config.config``:
UTF-8, bounded size, depth and aliases, a plain ``1e-05`` is a double, an integer beyond
64 bits refused with its key) and ``dump`` writes what that reader gives back unchanged, so
a dump always loads back with the same values (rclpy's own loader re-reads each value from
its text and takes ``1e-05`` for a string).
Exit code 1 when the node refuses (with its reason), the parameter does not exist or the
value cannot be sent; 2 when the node is not there or the file cannot be used.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml

from clutch_msgs_config.config import ConfigError, dump_yaml, parameters_for_node
from clutch_msgs_config.console import quiet_on_closed_stdout
from clutch_msgs_config.schema import INT64

SERVICE_TIMEOUT = 5.0  # s


def parameter_value(value):
    """``value`` (bool, int, float, a list of floats or of ints, else its text) as an
    rcl_interfaces/ParameterValue of the matching type."""
    from rcl_interfaces.msg import ParameterType, ParameterValue

    msg = ParameterValue()
    if isinstance(value, bool):
        msg.type, msg.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        msg.type, msg.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        msg.type, msg.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, list) and value and all(isinstance(v, float) for v in value):
        msg.type, msg.double_array_value = ParameterType.PARAMETER_DOUBLE_ARRAY, value
    elif isinstance(value, list) and value and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value):
        msg.type, msg.integer_array_value = ParameterType.PARAMETER_INTEGER_ARRAY, value
    else:
        msg.type, msg.string_value = ParameterType.PARAMETER_STRING, str(value)
    return msg


def absolute_name(node_name: str) -> str:
    return node_name if node_name.startswith("/") else f"/{node_name}"


def parameters_from_file(path: str | Path, node_name: str, *, use_wildcard: bool = True
                         ) -> list:
    """The rcl_interfaces/Parameter messages ``load`` sends ``node_name`` from a parameter
    file (ConfigError when the file cannot be used)."""
    from rcl_interfaces.msg import Parameter

    values = parameters_for_node(path, absolute_name(node_name),
                                 any_node_sections=use_wildcard)
    return [Parameter(name=name, value=parameter_value(value))
            for name, value in values.items()]


def dump_text(node_name: str, values: Iterable[tuple[str, Any]]) -> str:
    """``(name, value)`` pairs of a node as the parameter file ``dump`` prints: nested by the
    dots of the names, as ``ros2 param dump`` writes it."""
    tree: dict = {}
    for name, value in values:
        *branches, leaf = name.split(".")
        node = tree
        for branch in branches:
            node = node.setdefault(branch, {})
        node[leaf] = list(value) if hasattr(value, "tolist") else value
    return dump_yaml({absolute_name(node_name): {"ros__parameters": tree}})


class ParamClient:
    """Calls one node's parameter services from a short-lived rclpy node."""

    def __init__(self, node_name: str) -> None:
        import rclpy

        self.rclpy = rclpy
        self.target = absolute_name(node_name)
        self.node = rclpy.create_node("clutch_param_client")

    def call(self, srv_type, name: str, request):
        client = self.node.create_client(srv_type, f"{self.target}/{name}")
        if not client.wait_for_service(timeout_sec=SERVICE_TIMEOUT):
            raise LookupError(f"node {self.target} not found (no {name} service)")
        future = client.call_async(request)
        self.rclpy.spin_until_future_complete(self.node, future, timeout_sec=SERVICE_TIMEOUT)
        if not future.done() or future.result() is None:
            raise LookupError(f"{self.target}/{name} did not answer")
        return future.result()

    def set(self, name: str, value) -> tuple[bool, str]:
        return self.set_value(name, parameter_value(value))

    def set_value(self, name: str, value) -> tuple[bool, str]:
        """Set one rcl_interfaces/ParameterValue."""
        from rcl_interfaces.msg import Parameter

        result = self.set_many([Parameter(name=name, value=value)])[0]
        return result.successful, result.reason

    def set_many(self, parameters: list) -> list:
        """One ``set_parameters`` request (rcl_interfaces/Parameter messages) -> results."""
        from rcl_interfaces.srv import SetParameters

        request = SetParameters.Request(parameters=parameters)
        return list(self.call(SetParameters, "set_parameters", request).results)

    def load(self, parameters: list) -> list[tuple[str, bool, str]]:
        """``parameters_from_file``'s messages in one request: (name, successful, reason)."""
        results = self.set_many(parameters)
        return [(p.name, r.successful, r.reason)
                for p, r in zip(parameters, results, strict=True)]

    def get(self, names: list[str]) -> list:
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        response = self.call(GetParameters, "get_parameters", GetParameters.Request(names=names))
        return [parameter_value_to_python(v) for v in response.values]

    def list(self) -> list[str]:
        from rcl_interfaces.srv import ListParameters

        return sorted(self.call(ListParameters, "list_parameters",
                                ListParameters.Request()).result.names)

    def describe(self, names: list[str]) -> list:
        from rcl_interfaces.srv import DescribeParameters

        return list(self.call(DescribeParameters, "describe_parameters",
                              DescribeParameters.Request(names=names)).descriptors)

    def close(self) -> None:
        self.node.destroy_node()


@quiet_on_closed_stdout
def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="clutch-param", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="verb", required=True)
    p_set = sub.add_parser("set")
    p_set.add_argument("node")
    p_set.add_argument("name")
    p_set.add_argument("value")
    for verb in ("get", "describe"):
        p = sub.add_parser(verb)
        p.add_argument("node")
        p.add_argument("name")
    for verb in ("list", "dump"):
        sub.add_parser(verb).add_argument("node")
    p_load = sub.add_parser("load")
    p_load.add_argument("node")
    p_load.add_argument("file")
    p_load.add_argument("--no-use-wildcard", action="store_true",
                        help="do not load the parameters of the '/**' section")
    options = parser.parse_args(args)

    parameters = []
    if options.verb == "load":  # the file first: a bad one needs no node
        try:
            parameters = parameters_from_file(options.file, options.node,
                                              use_wildcard=not options.no_use_wildcard)
        except ConfigError as exc:
            print(f"clutch-param: cannot load {exc}", file=sys.stderr)
            return 2
    value = None
    if options.verb == "set":
        from rclpy.parameter import get_parameter_value

        try:
            value = get_parameter_value(options.value)
        except (yaml.YAMLError, RecursionError, ValueError) as exc:
            print(f"Setting parameter failed: the value cannot be read "
                  f"({type(exc).__name__})", file=sys.stderr)
            return 1
        if any(v not in INT64 for v in (value.integer_value, *value.integer_array_value)):
            print(f"Setting parameter failed: {options.value} is beyond a 64-bit integer",
                  file=sys.stderr)
            return 1

    import rclpy

    rclpy.init()
    client = ParamClient(options.node)
    try:
        if options.verb == "set":
            ok, reason = client.set_value(options.name, value)
            print("Set parameter successful" if ok else f"Setting parameter failed: {reason}")
            return 0 if ok else 1
        if options.verb == "load":
            outcome = client.load(parameters)
            for name, ok, reason in outcome:
                text = f"Set parameter {name} {'successful' if ok else 'failed'}"
                print(text + (f": {reason}" if reason else ""),
                      file=sys.stdout if ok else sys.stderr)
            return 0 if all(ok for _, ok, _ in outcome) else 1
        if options.verb in ("get", "describe") and options.name not in client.list():
            print(f"Parameter not set: {client.target} has no parameter {options.name}",
                  file=sys.stderr)
            return 1
        if options.verb == "get":
            print(client.get([options.name])[0])
        elif options.verb == "list":
            print("\n".join(f"  {n}" for n in client.list()))
        elif options.verb == "describe":
            d = client.describe([options.name])[0]
            ranges = [f"[{r.from_value}, {r.to_value}]" for r in
                      (*d.floating_point_range, *d.integer_range)]
            print(f"Parameter name: {d.name}\n  Description: {d.description}\n"
                  f"  Read only: {d.read_only}\n  Range: {' '.join(ranges) or 'none'}\n"
                  f"  Constraints: {d.additional_constraints or 'none'}")
        else:
            names = client.list()
            print(dump_text(client.target, zip(names, client.get(names), strict=True)))
        return 0
    except LookupError as exc:
        print(f"clutch-param: {exc}", file=sys.stderr)
        return 2
    finally:
        client.close()
        rclpy.try_shutdown()


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
