"""rclpy adapter of the parameter schema and a common ``main()`` for the rig's nodes.

- ``declare_schema`` declares every ``ParamSpec`` with a descriptor (type, range, read-only,
  description), so ``ros2 param describe`` shows the contract and rclpy itself refuses wrong
  types, out-of-range values and writes to read-only parameters.
- ``ParameterGate`` adds what descriptors cannot express (choices, finite lists, cross rules
  such as min < max) in an on-set callback that returns ``successful=False`` with a reason, and
  hands accepted changes to the node after they are in force (post-set callback).
- ``run_node`` parses ``--params-file`` arguments with the project's own YAML checks first, so
  a broken file ends with one line naming the file and key and exit code 2, never a traceback.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from clutch_msgs_config.config import ConfigError, node_params
from clutch_msgs_config.params import ParamSpec, check_consistency, check_value

EXIT_CONFIG_ERROR = 2


def _descriptor(spec: ParamSpec):
    from rcl_interfaces.msg import (
        FloatingPointRange,
        IntegerRange,
        ParameterDescriptor,
        ParameterType,
    )

    types = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
             float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
             list: ParameterType.PARAMETER_DOUBLE_ARRAY}
    descriptor = ParameterDescriptor(
        name=spec.name, type=types[spec.kind], description=spec.describe(),
        read_only=spec.read_only)
    if spec.kind is float and spec.min is not None and spec.max is not None:
        descriptor.floating_point_range = [
            FloatingPointRange(from_value=float(spec.min), to_value=float(spec.max), step=0.0)]
    elif spec.kind is int and spec.min is not None and spec.max is not None:
        descriptor.integer_range = [
            IntegerRange(from_value=int(spec.min), to_value=int(spec.max), step=1)]
    if spec.choices:
        descriptor.additional_constraints = f"one of: {', '.join(spec.choices)}"
    elif spec.kind is list and spec.min is not None:
        descriptor.additional_constraints = f"each value in [{spec.min}, {spec.max}]"
    return descriptor


def declare_schema(node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` and return their values (overrides applied)."""
    values = {}
    for spec in specs:
        default = list(spec.default) if isinstance(spec.default, list) else spec.default
        param = node.declare_parameter(spec.name, default, _descriptor(spec))
        values[spec.name] = param.value
    return values


class ParameterGate:
    """Validates set requests against the schema and reports accepted changes."""

    def __init__(self, node, specs: Iterable[ParamSpec], values: dict[str, Any],
                 on_change: Callable[[dict[str, Any]], None]) -> None:
        self.node = node
        self.specs = {s.name: s for s in specs}
        self.values = dict(values)
        self.on_change = on_change
        self.refused = 0
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def _validate(self, parameters):
        from rcl_interfaces.msg import SetParametersResult

        proposed = dict(self.values)
        for param in parameters:
            spec = self.specs.get(param.name)
            if spec is None:
                continue  # use_sim_time and other rclpy-owned parameters
            value = param.value
            if spec.kind is list and value is not None:
                value = list(value)
            reason = check_value(spec, value)
            if reason:
                self.refused += 1
                return SetParametersResult(successful=False, reason=reason)
            proposed[param.name] = value
        reason = check_consistency(proposed)
        if reason:
            self.refused += 1
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply(self, parameters) -> None:
        changed = {}
        for param in parameters:
            if param.name in self.specs:
                value = list(param.value) if self.specs[param.name].kind is list else param.value
                self.values[param.name] = value
                changed[param.name] = value
        if changed:
            self.on_change(changed)


def parameter_gate(node, schema: str,
                   on_change: Callable[[dict[str, Any]], None]) -> ParameterGate:
    """Declare the node's schema (``params.SCHEMAS[schema]``), check the values it starts
    with (ConfigError when inconsistent) and guard every later change."""
    from clutch_msgs_config.params import SCHEMAS

    specs = SCHEMAS[schema]
    values = declare_schema(node, specs)
    reason = check_consistency(values)
    if reason:
        raise ConfigError(reason)
    return ParameterGate(node, specs, values, on_change)


def params_files_from_args(args: Sequence[str]) -> list[Path]:
    """The ``--params-file`` paths of a ROS command line."""
    files = []
    for i, arg in enumerate(args):
        if arg == "--params-file" and i + 1 < len(args):
            files.append(Path(args[i + 1]))
    return files


def run_node(node_factory: Callable[[], Any], node_name: str,
             args: Sequence[str] | None = None) -> int:
    """Check params files, init rclpy, spin ``node_factory()`` on an EventsExecutor until
    SIGINT/SIGTERM or until the node's ``done`` future completes; returns the exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    args = list(sys.argv if args is None else args)
    files = params_files_from_args(args)
    if files:
        try:
            node_params(node_name, files)
        except ConfigError as exc:
            print(f"{node_name}: configuration error: {exc}", file=sys.stderr)
            return EXIT_CONFIG_ERROR
    try:
        # the node handles SIGINT/SIGTERM itself: rclpy's handler does not always stop a busy
        # EventsExecutor, a flag checked between callbacks does
        rclpy.init(args=args, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    except Exception as exc:  # rcl refuses the command line: say it once, no traceback
        print(f"{node_name}: cannot start: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    from rclpy.exceptions import ParameterException
    from rclpy.experimental import EventsExecutor

    stop = {"signal": None}

    def _on_signal(signum, _frame) -> None:
        stop["signal"] = signum

    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    try:
        try:
            node = node_factory()
        except (ConfigError, ValueError, ParameterException) as exc:
            # e.g. `control_rate: 1000` in a parameter file: rclpy wants 1000.0 for a double
            where = f" (from {', '.join(map(str, files))})" if files else ""
            print(f"{node_name}: configuration error{where}: {exc}", file=sys.stderr)
            return EXIT_CONFIG_ERROR
        executor = EventsExecutor()
        executor.add_node(node)
        done = getattr(node, "done", None)
        while stop["signal"] is None and not (done is not None and done.done()):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def publish_diagnostics(node, publisher, status, values) -> None:
    """Fill ``status`` (diagnostic_msgs/DiagnosticStatus) with key/values and publish it."""
    from diagnostic_msgs.msg import DiagnosticArray, KeyValue

    status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = node.get_clock().now().to_msg()
    publisher.publish(msg)


def node_main(node_factory: Callable[[], Any], node_name: str,
              args: Sequence[str] | None = None) -> int:
    """Console entry point: exits the process with ``run_node``'s code when run as a script."""
    code = run_node(node_factory, node_name, args)
    if args is None:
        raise SystemExit(code)
    return code
