"""rclpy adapter of the parameter schema and a common ``main()`` for the rig's nodes.

- ``declare_schema`` declares every ``ParamSpec`` with a descriptor (type, range, read-only,
  description), so ``ros2 param describe`` shows the contract.
- ``ParameterGate`` answers the node's ``set_parameters`` services: types, ranges, choices,
  read-only and cross rules (min < max) are checked with reasons in words; an integer for a
  double is taken as that double; the accepted parameters of one request are applied as one
  change (``ros2 param load`` sends a whole file in one request). Whatever a request holds
  (a type code that is no ParameterType, a name twice), it gets an answer and the node keeps
  running: rclpy's own service would raise in the spin loop and end the node.
- ``GateParameterService`` bounds the work of any parameter request: more than
  ``MAX_REQUEST_NAMES`` names (or prefixes), or a name longer than ``MAX_NAME_CHARS``, is
  refused without looking the names up (looking up 10^5 names holds the node's only thread
  for seconds), and a reason quotes at most ``MAX_QUOTE_CHARS`` of what the request said.
- ``run_node`` checks the start values first with the project's own rules (``--params-file``
  YAML, ``-p`` names), so a bad start ends with one line naming the file or argument and key,
  exit code 2, never a traceback.
"""

from __future__ import annotations

import array
import signal
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from rclpy.parameter import Parameter
from rclpy.parameter_service import ParameterService

from clutch_msgs_config.config import ConfigError, node_params
from clutch_msgs_config.lifetime import exit_now  # the nodes' end (re-exported)
from clutch_msgs_config.params import check_consistency
from clutch_msgs_config.schema import ParamSpec, check_value, coerce, kind_fits
from clutch_msgs_config.throttled_log import ThrottledLog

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


_TYPE_CODES = tuple(t.value for t in Parameter.Type)  # what a ParameterValue.type may say

MAX_REQUEST_NAMES = 256
"""Names (or list prefixes) one parameter request may hold: ~2.5 times the largest schema
(the controller's 91 + rclpy's 2), so ``ros2 param load`` of a whole dump fits."""
MAX_NAME_CHARS = 256
"""Characters of one requested name or prefix (the schema's longest has ~40)."""
MAX_QUOTE_CHARS = 120
"""Characters of a requested name or value a reason quotes (the rest is counted)."""
MAX_REASON_CHARS = 600
"""Characters of one reason a set request gets (the rest is counted)."""

RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")
"""Parameters every rclpy node declares itself (not in the project schema)."""

_KIND_WORDS = {bool: "true or false", int: "an integer", float: "a number",
               str: "a string", list: "a list of numbers"}


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple | array.array) else value


def quoted(text: str, limit: int = MAX_QUOTE_CHARS) -> str:
    """``text`` as a reason quotes it: its first ``limit`` characters, the rest counted."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text):,} characters)"


def _value_words(value: Any) -> str:
    if value is None:
        return "no value (a delete request)"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, int):
        return f"the integer {value}"
    if isinstance(value, float):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the string {quoted(repr(value))}"
    if isinstance(value, list):
        if len(value) <= 8:
            return f"the list {quoted(repr(value))}"
        return f"the list {quoted(repr(value[:8])[:-1] + ', ...]')} ({len(value):,} values)"
    return f"a {type(value).__name__}"


def type_reason(spec: ParamSpec, value: Any) -> str | None:
    """Why ``value`` (already coerced) has the wrong type for ``spec``, in ROS words."""
    if kind_fits(spec, value):
        return None
    unit = f" [{spec.unit}]" if spec.unit else ""
    return f"{spec.name} takes {_KIND_WORDS[spec.kind]}{unit}, not {_value_words(value)}"


def check_setting(spec: ParamSpec, value: Any) -> str | None:
    """Type (in words), then range, choices and finiteness of one value; None if fine."""
    return type_reason(spec, value) or check_value(spec, value)


def declare_schema(node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` and return their values (overrides applied).

    A start value (parameter file or ``-p``) is checked with the schema's words first, and an
    integer given for a double is declared as that double, as a later set would take it.
    """
    # rclpy keeps the start values given for this node (files, -p) here; there is no public
    # accessor in rclpy 9, and declare_parameter would refuse an integer for a double
    overrides = getattr(node, "_parameter_overrides", {})
    values = {}
    for spec in specs:
        default = list(spec.default) if isinstance(spec.default, list) else spec.default
        override = overrides.get(spec.name)
        if override is not None:
            value = coerce(spec, _plain(override.value))
            reason = check_setting(spec, value)
            if reason:
                raise ConfigError(reason)
            param = node.declare_parameter(spec.name, value, _descriptor(spec),
                                           ignore_override=True)
        else:
            param = node.declare_parameter(spec.name, default, _descriptor(spec))
        values[spec.name] = _plain(param.value)
    return values


class ParameterGate:
    """Validates set requests against the schema and applies each request as one change.

    - an integer for a double is taken as that double (pre-set callback, any path);
    - a wrong type, an unknown name, a value out of range or a write to a read-only parameter
      is refused with a reason in words; a read-only parameter set to its current value is
      accepted unchanged, so a ``ros2 param dump`` loads back with ``ros2 param load``;
    - the accepted parameters of one ``set_parameters`` request (``ros2 param load`` sends a
      whole file in one) are applied together: cross rules such as min < max are checked on
      the values after the whole request, one parameter event, one "parameters in force"
      log line, one ``on_change`` call with the values that changed;
    - a value whose type code is no ParameterType, and every occurrence of a name that one
      request gives more than once, is refused with a reason (``answer``).
    """

    def __init__(self, node, specs: Iterable[ParamSpec], values: dict[str, Any],
                 on_change: Callable[[dict[str, Any]], None]) -> None:
        self.node = node
        self.specs = {s.name: s for s in specs}
        self.values = dict(values)
        self.on_change = on_change
        self.refused = 0
        self._unchanged = 0  # of the request being applied, for its log line
        node.add_pre_set_parameters_callback(self._coerce_all)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)
        if any(s.srv_name.endswith("/set_parameters") for s in node.services):
            raise RuntimeError(f"{node.get_name()}: create the node with "
                               "start_parameter_services=False; the gate serves them")
        self.service = GateParameterService(node, self)

    # ------------------------------------------------------------------ rclpy callbacks
    def _coerce_all(self, parameters: list[Parameter]) -> list[Parameter]:
        out = []
        for param in parameters:
            spec = self.specs.get(param.name)
            if spec is not None and param.type_ in (Parameter.Type.INTEGER,
                                                    Parameter.Type.INTEGER_ARRAY):
                value = coerce(spec, _plain(param.value))
                if isinstance(value, float):
                    param = Parameter(param.name, Parameter.Type.DOUBLE, value)
                elif isinstance(value, list) and value and isinstance(value[0], float):
                    param = Parameter(param.name, Parameter.Type.DOUBLE_ARRAY, value)
            out.append(param)
        return out

    def _validate(self, parameters):
        from rcl_interfaces.msg import SetParametersResult

        proposed = dict(self.values)
        for param in parameters:
            spec = self.specs.get(param.name)
            if spec is None:
                continue  # use_sim_time and other rclpy-owned parameters
            value = _plain(param.value)
            reason = check_setting(spec, value)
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
        changed, others = {}, {}
        unchanged, self._unchanged = self._unchanged, 0
        for param in parameters:
            value = _plain(param.value)
            if param.name in self.specs:
                if self.values.get(param.name) == value:
                    unchanged += 1
                    continue
                self.values[param.name] = value
                changed[param.name] = value
            else:
                others[param.name] = value
        shown = {**changed, **others}
        text = ", ".join(f"{k}={v!r}" for k, v in shown.items()) or "unchanged"
        if unchanged:
            text += f" ({unchanged} {'more ' if shown else ''}set to their current values)"
        self.node.get_logger().info(f"parameters in force: {text}")
        if changed:
            self.on_change(changed)

    # ------------------------------------------------------------------ requests
    def _check(self, param: Parameter) -> tuple[str, str]:
        """("apply" | "unchanged" | "refuse", reason) for one requested parameter."""
        name = param.name
        value = _plain(param.value)
        spec = self.specs.get(name)
        if spec is None and not self.node.has_parameter(name):
            return "refuse", (f"unknown parameter {quoted(repr(name))}: "
                              f"{self.node.get_name()} has no "
                              f"such parameter (ros2 param list "
                              f"{self.node.get_fully_qualified_name()})")
        if param.type_ == Parameter.Type.NOT_SET:
            return "refuse", f"{name} cannot be deleted: the node declares it"
        if spec is None:  # rclpy's own (use_sim_time, start_type_description_service)
            current = _plain(self.node.get_parameter(name).value)
            descriptor = self.node.describe_parameter(name)
            if value == current and type(value) is type(current):
                return "unchanged", (f"{name} is read-only; unchanged" if descriptor.read_only
                                     else "")
            if descriptor.read_only:
                return "refuse", f"{name} is read-only: it can only be set at start"
            if not descriptor.dynamic_typing and param.type_.value != descriptor.type:
                want = Parameter.Type(descriptor.type).name.lower().replace("_", " ")
                return "refuse", f"{name} takes a {want}, not {_value_words(value)}"
            return "apply", ""
        reason = type_reason(spec, value)
        if reason:
            return "refuse", reason
        if spec.read_only:
            if value == self.values[name]:
                return "unchanged", f"{name} is read-only; unchanged"
            return "refuse", (f"{name} is read-only: it can only be set at start (parameter "
                              f"file or -p); it stays {self.values[name]!r}")
        reason = check_value(spec, value)
        if reason:
            return "refuse", reason
        return "apply", ""

    def answer(self, messages: Sequence[Any], *, atomic: bool = False) -> list:
        """Results (``SetParametersResult``, one per parameter) of one request of
        rcl_interfaces/Parameter messages, as a hostile process may send them: a value whose
        type is no ParameterType, or a name given more than once (which one would count?),
        is refused with a reason, the other parameters are checked as usual."""
        counts = Counter(m.name for m in messages)
        parameters: list[Parameter | None] = []
        refusals: dict[int, str] = {}
        for index, message in enumerate(messages):
            try:
                parameters.append(Parameter.from_parameter_msg(message))
            except ValueError:  # rclpy: "99 is not a valid Parameter.Type"
                parameters.append(None)
                refusals[index] = (f"{quoted(message.name)}: type {message.value.type} is not a "
                                   f"parameter type (rcl_interfaces/ParameterType "
                                   f"{min(_TYPE_CODES)}-{max(_TYPE_CODES)})")
                continue
            if counts[message.name] > 1:
                refusals[index] = (f"{quoted(message.name)} is named twice in one request "
                                   f"({counts[message.name]} times): which value would "
                                   "count? None of them is applied")
        return self.set_request(parameters, atomic=atomic, refusals=refusals)

    def set_request(self, parameters: Sequence[Parameter | None], *, atomic: bool = False,
                    refusals: dict[int, str] | None = None) -> list:
        """Results (``SetParametersResult``, one per parameter) of one set request;
        ``refusals`` ({index: reason}) are refused before any check (their parameter may be
        None)."""
        from rcl_interfaces.msg import SetParametersResult

        refusals = refusals or {}
        parameters = [p if i in refusals else self._coerce_all([p])[0]
                      for i, p in enumerate(parameters)]
        results: list = [None] * len(parameters)
        accepted = []
        for index, param in enumerate(parameters):
            verdict, reason = (("refuse", refusals[index]) if index in refusals
                               else self._check(param))
            reason = quoted(reason, MAX_REASON_CHARS)  # a schema reason may quote a value
            if verdict == "refuse":
                self.refused += 1
                results[index] = SetParametersResult(successful=False, reason=reason)
            elif verdict == "unchanged":
                results[index] = SetParametersResult(successful=True, reason=reason)
            else:
                accepted.append(index)
        refusal = next((r for r in results if r is not None and not r.successful), None)
        if atomic and refusal is not None:
            return [SetParametersResult(successful=False, reason=refusal.reason)] * len(results)
        unchanged = sum(1 for r in results if r is not None and r.successful)
        if accepted:
            self._unchanged = unchanged
            outcome = self.node.set_parameters_atomically([parameters[i] for i in accepted])
            self._unchanged = 0
            if not outcome.successful and atomic:
                return [outcome] * len(results)
            for index in accepted:
                results[index] = SetParametersResult(successful=outcome.successful,
                                                     reason=outcome.reason)
        elif unchanged:
            self._unchanged = unchanged
            self._apply([])  # only current values: one line says so
        return results


class GateParameterService(ParameterService):
    """rclpy's parameter services, with ``set_parameters`` and ``set_parameters_atomically``
    answered by the gate one whole request at a time (rclpy's own sets them one by one), and
    every request bounded: one beyond ``MAX_REQUEST_NAMES`` names or with a name beyond
    ``MAX_NAME_CHARS`` is answered as refused (a set: every parameter with the reason; a
    get, describe, type or list request: the empty answer rclpy gives a name it does not
    know) without its names being looked up, counted (``counts["oversized"]``) and logged at
    most once per ``LOG_EVERY`` s."""

    def __init__(self, node, gate: ParameterGate) -> None:
        self._gate = gate
        self.counts = {"oversized": 0}  # requests refused for their size
        self._log = ThrottledLog(node.get_logger(), self.counts, lambda: None)
        super().__init__(node)

    def _too_big(self, service: str, names: Sequence[str]) -> str | None:
        """Why a request of ``names`` is not looked up (None: it is)."""
        if len(names) > MAX_REQUEST_NAMES:
            reason = (f"the request holds {len(names):,} names; at most "
                      f"{MAX_REQUEST_NAMES} per request (ros2 param list shows the node's)")
        else:
            longest = max(map(len, names), default=0)
            if longest <= MAX_NAME_CHARS:
                return None
            reason = (f"the request has a name of {longest:,} characters; no parameter's "
                      f"name is longer than {MAX_NAME_CHARS}")
        self.counts["oversized"] += 1
        self._log("oversized", f"refused a {service} request: {reason}")
        return reason

    def _describe_parameters_callback(self, request, response):
        if self._too_big("describe_parameters", request.names):
            return response
        return super()._describe_parameters_callback(request, response)

    def _get_parameters_callback(self, request, response):
        if self._too_big("get_parameters", request.names):
            return response
        return super()._get_parameters_callback(request, response)

    def _get_parameter_types_callback(self, request, response):
        if self._too_big("get_parameter_types", request.names):
            return response
        return super()._get_parameter_types_callback(request, response)

    def _list_parameters_callback(self, request, response):
        if self._too_big("list_parameters", request.prefixes):
            return response
        return super()._list_parameters_callback(request, response)

    def _set_parameters_callback(self, request, response):
        response.results = self._answer("set_parameters", request.parameters, atomic=False)
        return response

    def _set_parameters_atomically_callback(self, request, response):
        from rcl_interfaces.msg import SetParametersResult

        results = self._answer("set_parameters_atomically", request.parameters, atomic=True)
        failed = next((r for r in results if not r.successful), None)
        response.result = failed or (results[0] if results else SetParametersResult(
            successful=True, reason="the request names no parameter: nothing changed"))
        return response

    def _answer(self, service: str, messages, *, atomic: bool) -> list:
        """The gate's results; an exception there must not leave the spin loop (it would end
        the node): it is logged and every parameter of the request is answered with it."""
        from rcl_interfaces.msg import SetParametersResult

        too_big = self._too_big(service, [m.name for m in messages])
        if too_big:
            self._gate.refused += 1
            return [SetParametersResult(successful=False, reason=too_big)] * len(messages)
        try:
            return self._gate.answer(messages, atomic=atomic)
        except Exception as exc:
            self._gate.node.get_logger().error(
                f"a set_parameters request failed in the node: {exc!r}")
            reason = (f"the node failed on this request ({type(exc).__name__}: {exc}); "
                      "get_parameters shows the values in force")
            return [SetParametersResult(successful=False, reason=reason)] * len(messages)


def parameter_gate(node, schema: str,
                   on_change: Callable[[dict[str, Any]], None]) -> ParameterGate:
    """Declare the node's schema (``params.SCHEMAS[schema]``), check the values it starts
    with (ConfigError when inconsistent) and guard every later change. The node must be
    created with ``start_parameter_services=False``: the gate serves them."""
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


def param_rules_from_args(args: Sequence[str]) -> list[str]:
    """The ``-p name:=value`` / ``--param name:=value`` rules of the ``--ros-args`` parts."""
    rules, in_ros = [], False
    for i, arg in enumerate(args):
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg in ("-p", "--param") and i + 1 < len(args):
            rules.append(args[i + 1])
    return rules


def check_start_arguments(node_name: str, args: Sequence[str]) -> None:
    """ConfigError for a start the node would refuse: a broken parameter file (file and key
    named) or a ``-p`` rule for a parameter the node does not have."""
    from clutch_msgs_config.params import SCHEMAS

    if node_name not in SCHEMAS:
        return  # a node without a project schema (the recorder): rclpy's own rules
    files = params_files_from_args(args)
    if files:
        node_params(node_name, files)
    names = {s.name for s in SCHEMAS[node_name]} | set(RCLPY_PARAMETERS)
    for rule in param_rules_from_args(args):
        name = rule.partition(":=")[0]
        if name not in names:
            raise ConfigError(f"-p {rule}: unknown parameter {name!r} for {node_name} "
                              "(docs/parameters.md lists them)")


def drop_time_source_reader(node, keep: Iterable[Any] = ()) -> None:
    """Destroy the /clock subscriptions of ``node`` but those in ``keep``: with
    ``use_sim_time`` rclpy's time source subscribes to /clock, a node that sets its ROS time
    from what it already takes does without (one DDS message fewer per period)."""
    from clutch_msgs_config.interface import CLOCK_TOPIC

    kept = {id(s) for s in keep}
    for subscription in list(node.subscriptions):
        if subscription.topic_name == CLOCK_TOPIC and id(subscription) not in kept:
            node.destroy_subscription(subscription)


def run_node(node_factory: Callable[[], Any], node_name: str,
             args: Sequence[str] | None = None, *, restore_signals: bool = False) -> int:
    """Check the start arguments, init rclpy, spin ``node_factory()`` on an EventsExecutor
    until SIGINT/SIGTERM or until the node's ``done`` future completes; returns the exit code.

    The signal handlers stay installed after the node is gone unless ``restore_signals``:
    Ctrl-C on ``ros2 launch`` reaches a node twice (the terminal's SIGINT to the process
    group, then the launch's own), and a second one must not interrupt the clean-up."""
    return run_nodes([(node_factory, node_name)], node_name, args,
                     restore_signals=restore_signals)


def run_nodes(factories: Sequence[tuple[Callable[[], Any], str]], process_name: str,
              args: Sequence[str] | None = None, *, restore_signals: bool = False,
              connect: Callable[[list], Any] | None = None) -> int:
    """``run_node`` for several nodes in one process on ONE EventsExecutor (the rig's
    one-process mode): each ``(factory, node_name)`` is checked and created in order, and the
    process ends when any node's ``done`` completes. The real-time settings (``process.*``)
    of the first node that declares them apply to the whole process, once, after every node
    exists (so every thread it started is covered). ``connect(nodes)`` may link the nodes in
    the process; what it returns has ``run_pending() -> int``, which the loop calls between
    DDS events (in-process deliveries)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    args = list(sys.argv if args is None else args)
    files = params_files_from_args(args)
    try:
        for _, node_name in factories:
            check_start_arguments(node_name, args)
    except ConfigError as exc:
        print(f"{node_name}: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        # the node handles SIGINT/SIGTERM itself: rclpy's handler does not always stop a busy
        # EventsExecutor, a flag checked between callbacks does
        rclpy.init(args=args, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    except Exception as exc:  # rcl refuses the command line: say it once, no traceback
        print(f"{process_name}: cannot start: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    from rclpy.exceptions import ParameterException
    from rclpy.experimental import EventsExecutor

    stop = {"signal": None}

    def _on_signal(signum, _frame) -> None:
        stop["signal"] = signum

    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    nodes: list = []
    executor = None
    try:
        for factory, node_name in factories:
            try:
                nodes.append(factory())
            except (ConfigError, ValueError, ParameterException) as exc:
                where = f" (from {', '.join(map(str, files))})" if files else ""
                print(f"{node_name}: configuration error{where}: {exc}", file=sys.stderr)
                return EXIT_CONFIG_ERROR
        link = connect(nodes) if connect is not None else None
        _apply_real_time(nodes)
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        futures = [d for d in (getattr(n, "done", None) for n in nodes) if d is not None]
        periodic = [n for n in nodes if hasattr(n, "next_deadline")]
        while stop["signal"] is None and not any(d.done() for d in futures):
            if link is not None and link.run_pending():
                _spin_to_deadline(executor, periodic, idle=False)  # DDS events keep turns
                continue
            _spin_to_deadline(executor, periodic)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
            executor = None  # destroyed now, while no signal can raise inside it
        for node in reversed(nodes):
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
        if restore_signals:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return 0


IDLE_SPIN = 0.05  # s the loop waits for work at most (signals are seen between waits)


def _spin_to_deadline(executor, periodic: Sequence[Any], *, idle: bool = True) -> None:
    """One turn of a node process: handle the next event, or wait for one until the earliest
    ``next_deadline()`` (steady clock) of the periodic nodes, then call ``on_deadline()`` of
    each node that is due. A periodic loop that sleeps to its next deadline, as the ROS 2
    real-time demos do, inside the executor's own wait."""
    deadlines = [(n, n.next_deadline()) for n in periodic]
    due = [d for _, d in deadlines if d is not None]
    timeout = IDLE_SPIN if not due else min(IDLE_SPIN, max(0.0, min(due) - time.monotonic()))
    if not idle:  # in-process work is waiting: take a DDS event only if one is there
        timeout = 0.0
    executor.spin_once(timeout_sec=timeout)
    now = time.monotonic()
    for node, deadline in deadlines:
        if deadline is not None and now >= deadline:
            node.on_deadline()


def _apply_real_time(nodes: Sequence[Any]) -> None:
    """The ``process.*`` settings of the first node with a gate, for the whole process; the
    result goes to every node's ``process_status`` (its /diagnostics) and the log."""
    from clutch_msgs_config.realtime import apply_process_settings

    gated = [n for n in nodes if hasattr(n, "gate")]
    if not gated:
        return
    first = gated[0]
    status = apply_process_settings(first.gate.values, first.get_logger().warning)
    first.get_logger().info("real time: " + ", ".join(f"{k} {v}" for k, v in status.items()))
    for node in gated:
        node.process_status = status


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
        exit_now(code)
    return code
