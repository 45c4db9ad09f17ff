"""Declare a parameter once; generate its typed values and the compiled kernels' layouts.

In the spirit of ROS 2's generate_parameter_library, a block of parameters is one ordered
table of ``ParamSpec`` (name, default, description, unit, range, choices, read-only). From
such a table come

- the ROS descriptors and the checks of every set request (``ros_params``),
- a frozen dataclass of the block's values (``values_dataclass``): one field per spec, the
  spec's default and Python type, built from ROS parameter names by ``from_values``,
- docs/parameters.md (``params.markdown_reference``).

A compiled kernel reads its vectors through index constants: ``kernel_layout`` numbers an
ordered tuple of names (with embedded blocks, such as a PID loop's gains, taking several
slots) as a namedtuple of plain ints. numba freezes a global namedtuple as a constant, so
``p[P.mass]`` compiles to the same machine code as ``p[9]``.

No ROS or numba imports.
"""

from __future__ import annotations

import array
import dataclasses
import inspect
import math
from collections import namedtuple
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeVar

ParamValue = bool | int | float | str | list[float]


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its type is the type of ``default``; ``field`` names it in its block's
    values dataclass when the ROS name does not give the field name (``values_dataclass``)."""

    name: str
    default: ParamValue
    description: str
    unit: str = ""
    min: float | None = None
    max: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()
    field: str = ""

    @property
    def kind(self) -> type:
        return type(self.default)

    def describe(self) -> str:
        text = self.description
        if self.unit:
            text += f" [{self.unit}]"
        if self.choices:
            text += f" (one of: {', '.join(self.choices)})"
        return text


def spec(name: str, default: ParamValue, description: str, unit: str = "",
         **options: Any) -> ParamSpec:
    """A ``ParamSpec`` written positionally: name, default, description, unit, options."""
    return ParamSpec(name=name, default=default, description=description, unit=unit,
                     **options)


class ParameterError(ValueError):
    """A parameter value or name that is not accepted; the message says which and why."""


# --------------------------------------------------------------------------- value rules
INT64 = range(-2 ** 63, 2 ** 63)  # what a ROS integer parameter holds


def _beyond_int64(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value not in INT64


def int64_reason(name: str, value: Any) -> str | None:
    """Why ``value`` (a number or a list) cannot be a ROS parameter value because an integer in
    it is beyond 64 bits (rcl would read it as a double, a set request cannot carry it), or
    None."""
    for item in value if isinstance(value, list) else (value,):
        if _beyond_int64(item):
            bits = item.bit_length()
            words = (str(item) if bits <= 128 else  # Python writes up to 4300 digits
                     f"an integer of {len(str(abs(item)))} digits" if bits < 14000 else
                     f"an integer of {bits} bits")
            return f"{name}: {words} is beyond a 64-bit integer"
    return None


def coerce(spec: ParamSpec, value: Any) -> Any:
    """An integer where a double (or a double array) is declared, as that double (people
    type ``ros2 param set /node gain 2`` or ``--set slip_pid.p=2``); a tuple or an
    ``array.array`` as a list; any other value unchanged."""
    if spec.kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value) if value in INT64 else value  # beyond: refused by check_value
    if spec.kind is list and isinstance(value, list | tuple | array.array):
        if all(_is_number(v) and not _beyond_int64(v) for v in value):
            return [float(v) for v in value]
        return list(value)
    return value


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def kind_fits(spec: ParamSpec, value: Any) -> bool:
    """Whether a (coerced) value has the type the spec declares: a bool is no number, an
    integer no double; a list holds doubles only."""
    kind = spec.kind
    if kind is list:
        return isinstance(value, list) and all(isinstance(v, float) for v in value)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, kind)


def check_value(spec: ParamSpec, value: Any) -> str | None:
    """Return why ``value`` is not acceptable for ``spec`` (type, choices, finiteness,
    range), or None when it is; an integer for a double is taken as that double, one beyond
    64 bits is refused (no ROS parameter holds it)."""
    reason = int64_reason(spec.name, value)
    if reason:
        return reason
    value = coerce(spec, value)
    if not kind_fits(spec, value):
        return _kind_reason(spec, value)
    if spec.kind is str:
        return choice_reason(spec.name, spec.choices, value)
    if spec.kind is list:
        if not value:
            return f"{spec.name} must be a non-empty list of numbers"
        return next(filter(None, (_range_reason(spec, v) for v in value)), None)
    if spec.kind is float or spec.kind is int:
        return _range_reason(spec, value)
    return None


def _kind_reason(spec: ParamSpec, value: Any) -> str:
    kind = spec.kind
    if kind is bool:
        return f"{spec.name} must be a bool, got {type(value).__name__}"
    if kind is str:
        return f"{spec.name} must be a string, got {type(value).__name__}"
    if kind is list:
        if not isinstance(value, list) or not value:
            return f"{spec.name} must be a non-empty list of numbers"
        value = next(v for v in value if not _is_number(v))
    if not _is_number(value):
        return f"{spec.name} must be a number, got {type(value).__name__}"
    return f"{spec.name} must be an integer, got {value!r}"


def _range_reason(spec: ParamSpec, value: float) -> str | None:
    if not math.isfinite(value):
        return f"{spec.name} must be finite, got {value!r}"
    if spec.min is not None and value < spec.min:
        return f"{spec.name} = {value} is below its minimum {spec.min} {spec.unit}".rstrip()
    if spec.max is not None and value > spec.max:
        return f"{spec.name} = {value} is above its maximum {spec.max} {spec.unit}".rstrip()
    return None


def choice_reason(name: str, choices: Sequence[str], value: Any) -> str | None:
    """Why ``value`` is not one of ``choices`` (any value when there are none), or None."""
    if choices and value not in choices:
        return f"{name} must be one of {', '.join(choices)}, got {value!r}"
    return None


def order_reason(low_name: str, low: Any, high_name: str, high: Any,
                 below: Callable[[Any, Any], bool] | None = None) -> str | None:
    """Why ``low`` is not below ``high`` (a NaN is never below), or None. ``below`` decides
    for values that are not plain numbers (arrays of a batch)."""
    fine = below(low, high) if below is not None else low < high
    if not fine:
        return f"{low_name} ({low}) must be below {high_name} ({high})"
    return None


# --------------------------------------------------------------------------- values dataclass
_PYTHON_TYPES: dict[type, Any] = {bool: bool, int: int, float: float, str: str,
                                  list: tuple[float, ...]}

T = TypeVar("T")


def field_name(spec: ParamSpec, prefix: str | tuple[str, ...] = "") -> str:
    """A spec's field in its block's dataclass: ``spec.field``, else its ROS name without
    the first of ``prefix`` it starts with, dots turned into underscores
    (``faults.noise.engine_speed`` with prefix ``faults.``: ``noise_engine_speed``)."""
    if spec.field:
        return spec.field
    name = spec.name
    for start in (prefix,) if isinstance(prefix, str) else prefix:
        if start and name.startswith(start):
            name = name[len(start):]
            break
    return name.replace(".", "_")


def values_dataclass(specs: Iterable[ParamSpec], *, prefix: str | tuple[str, ...] = ""
                     ) -> Callable[[type[T]], type[T]]:
    """Class decorator: make the class a frozen dataclass with one field per spec (in the
    specs' order, named by ``field_name``), typed by the spec and defaulting to its default
    (a list as a tuple), followed by the fields the class body annotates itself.

    It adds ``SPECS`` ({field: ParamSpec}), ``PARAMS`` ({ROS name: field}) and the
    classmethod ``from_values(values)``, which takes ROS parameter names (missing names keep
    their defaults, names of other blocks are ignored)."""
    specs = tuple(specs)

    def decorate(cls: type[T]) -> type[T]:
        own = inspect.get_annotations(cls)
        annotations: dict[str, Any] = {}
        by_field: dict[str, ParamSpec] = {}
        for s in specs:
            name = field_name(s, prefix)
            if name in by_field or name in own:
                raise ValueError(f"{cls.__name__}: field {name!r} declared twice")
            by_field[name] = s
            annotations[name] = _PYTHON_TYPES[s.kind]
            default = tuple(s.default) if isinstance(s.default, list) else s.default
            setattr(cls, name, default)
        cls.__annotations__ = {**annotations, **own}
        cls.SPECS = by_field  # type: ignore[attr-defined]
        cls.PARAMS = {s.name: f for f, s in by_field.items()}  # type: ignore[attr-defined]
        cls.from_values = classmethod(_from_values)  # type: ignore[attr-defined]
        cls._KINDS = tuple((s.name, f, s.kind) for f, s in by_field.items())  # type: ignore
        return dataclasses.dataclass(frozen=True)(cls)

    return decorate


def _from_values(cls, values: Mapping[str, Any]):
    """Build from ROS parameter values such as ``{'vehicle.mass': 1200.0}`` (missing keys
    keep their defaults): lists as tuples of floats, numbers of a float spec as floats,
    anything else (a batch's array) unchanged."""
    fields: dict[str, Any] = {}
    for key, name, kind in cls._KINDS:
        if key in values:
            value = values[key]
            if kind is float and isinstance(value, int | float) and not isinstance(value, bool):
                value = float(value)
            elif kind is list and isinstance(value, list | tuple):
                value = tuple(float(v) for v in value)
            fields[name] = value
    return cls(**fields)


# --------------------------------------------------------------------------- kernel layouts
class Block(NamedTuple):
    """A run of ``size`` slots under one name in a kernel layout (a PID loop's gains); the
    layout's constant is the block's first slot."""

    name: str
    size: int


LayoutEntry = str | Block


def kernel_layout(typename: str, entries: Sequence[LayoutEntry], *, start: int = 0) -> Any:
    """Index constants of a kernel vector: a namedtuple instance whose field ``n`` is the
    slot of entry ``n`` (names in order from ``start``; a ``Block`` takes ``size`` slots).

    Use it as a module-level global in @njit code: ``p[P.mass]``, ``range(X.first, X.last)``
    and ``len(P)`` are compile-time constants. ``layout_size`` gives the slots it spans,
    ``layout_end`` the slot after it, ``layout_names`` the names of single slots."""
    names = [e.name if isinstance(e, Block) else e for e in entries]
    doubled = sorted({n for n in names if names.count(n) > 1})
    if doubled:
        raise ValueError(f"{typename}: {', '.join(doubled)} declared twice")
    slots, index = [], start
    for entry in entries:
        slots.append(index)
        index += entry.size if isinstance(entry, Block) else 1
    cls = namedtuple(typename, names)
    cls._start = start
    cls._size = index - start
    cls._blocks = {e.name: e.size for e in entries if isinstance(e, Block)}
    return cls(*slots)


def layout_size(layout: Any) -> int:
    """Slots a layout spans (its blocks' included)."""
    return type(layout)._size


def layout_end(layout: Any) -> int:
    """The first slot after a layout: where a layout appended to it starts."""
    return type(layout)._start + type(layout)._size


def layout_names(layout: Any) -> tuple[str, ...]:
    """The names of a layout's single slots, in slot order (its blocks left out)."""
    return tuple(n for n in layout._fields if n not in type(layout)._blocks)
