"""The parameter schema and the layouts generated from it cannot drift apart.

Every parameter block has exactly one dataclass field per spec (same default, same type);
every kernel vector holds each of its names once, at its layout slot; the shipped parameter
files are the schema's; the plant's kernel layouts, its samples and the state message are
laid out from the interface's columns; every cross-parameter rule reads real parameters.
"""

from __future__ import annotations

import dataclasses
import math
import random
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from clutch_controller.pid import GAINS, Gains
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import config_dir
from clutch_msgs_config.params import (
    ACTUATOR_FAULTS,
    CLUTCH_ENGINE,
    CONTROLLER,
    CROSS_RULES,
    PARAMETER_FILES,
    PLANT,
    SCHEMAS,
    SENSOR_FAULTS,
    TWO_PLATE,
    VEHICLE,
    markdown_reference,
    parameter_file,
)
from clutch_msgs_config.schema import (
    Block,
    check_value,
    kernel_layout,
    layout_end,
    layout_names,
    layout_size,
    spec,
    values_dataclass,
)
from clutch_msgs_config.vehicle import (
    KERNEL_FIELDS,
    KERNEL_LAYOUT,
    PlantParams,
    VehicleParams,
    kernel_parameters,
)
from clutch_plant.driveline import OUT, SAMPLE_FIELDS, STATUS, Driveline, Sample, X
from clutch_plant.faults import SETTINGS, FaultSettings
from clutch_plant.plant_node import state_row
from clutch_plant.two_plate import TwoPlateParams

BLOCKS = [(VehicleParams, VEHICLE, ()), (PlantParams, CLUTCH_ENGINE + ACTUATOR_FAULTS, ()),
          (FaultSettings, SENSOR_FAULTS, ()),
          (TwoPlateParams, TWO_PLATE, ("input_torque", "slip_band"))]
PYTHON_TYPE = {bool: bool, int: int, float: float, str: str, list: tuple}


@pytest.mark.parametrize("cls, specs, own", BLOCKS, ids=lambda b: getattr(b, "__name__", ""))
def test_every_spec_has_exactly_one_field_with_its_default_and_type(cls, specs, own):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    by_spec = cls.PARAMS
    assert list(by_spec) == [s.name for s in specs]  # each spec once, in its order
    assert sorted(by_spec.values()) == sorted(set(fields) - set(own))  # nothing else
    defaults = cls()
    for s in specs:
        value = getattr(defaults, by_spec[s.name])
        expected = tuple(s.default) if isinstance(s.default, list) else s.default
        assert value == expected and type(value) is PYTHON_TYPE[s.kind], s.name
        assert fields[by_spec[s.name]].type in (PYTHON_TYPE[s.kind], tuple[float, ...]), s.name


@pytest.mark.parametrize("cls, specs, own", BLOCKS, ids=lambda b: getattr(b, "__name__", ""))
def test_from_values_takes_every_parameter_by_its_ros_name(cls, specs, own):
    rng = random.Random(3)
    values = {}
    for s in specs:
        if s.kind is float:
            values[s.name] = rng.uniform(s.min, s.max)
        elif s.kind is int:
            values[s.name] = rng.randint(int(s.min), int(s.max))
        elif s.kind is bool:
            values[s.name] = not s.default
        elif s.kind is list:
            values[s.name] = [rng.uniform(s.min, s.max) for _ in range(3)]
    built = cls.from_values({**values, "some.other_block": 1.0})
    for name, value in values.items():
        got = getattr(built, cls.PARAMS[name])
        assert got == (tuple(value) if isinstance(value, list) else value), name


def test_pid_gains_are_the_fields_of_each_loops_parameters():
    # Gains holds a generic loop's neutral defaults; the parameters' names and types follow it
    fields = {f.name: f for f in dataclasses.fields(Gains)}
    for loop in ("engine_pid", "slip_pid"):
        specs = {s.name.removeprefix(f"{loop}."): s for s in CONTROLLER
                 if s.name.startswith(f"{loop}.")}
        assert list(specs) == list(fields) == list(GAINS._fields)
        for name, s in specs.items():
            assert fields[name].type == s.kind.__name__, name
        assert Gains.from_values({f"{loop}.{n}": s.default for n, s in specs.items()},
                                 loop).validate() is None


def _distinct(obj, base: float):
    """``obj`` with every float field set to its own value from ``base`` on (a field read
    twice, or in another's slot, shows)."""
    names = [f.name for f in dataclasses.fields(obj) if isinstance(getattr(obj, f.name), float)]
    return dataclasses.replace(obj, **{n: base + k / 64 for k, n in enumerate(names)})


def test_the_plant_kernel_vector_holds_each_field_once_at_its_slot():
    vehicle, plant = _distinct(VehicleParams(), 1.0), _distinct(PlantParams(), 3.0)
    vector = kernel_parameters(vehicle, plant)
    assert len(vector) == layout_size(KERNEL_LAYOUT) == len(KERNEL_FIELDS)
    assert sorted(KERNEL_LAYOUT) == list(range(len(KERNEL_FIELDS)))
    floats = {n for n, s in VehicleParams.SPECS.items() if s.kind is float}
    assert set(KERNEL_FIELDS) == floats | {"ratio"} | set(PlantParams.SPECS)
    for name in KERNEL_FIELDS:
        source = plant if name in PlantParams.SPECS else vehicle
        assert vector[getattr(KERNEL_LAYOUT, name)] == getattr(source, name), name
    assert len(set(vector.tolist())) == len(vector)


def test_the_sensor_settings_row_holds_each_setting_at_its_slot():
    settings = FaultSettings(noise_engine_speed=0.1, noise_clutch_speed=0.2,
                             noise_wheel_speed=0.3, sensor_delay=0.004, drop_rate=0.5,
                             frozen=True, seed=(7 << 32) + 9)
    row = settings.row(1e-3)
    assert len(row) == layout_size(SETTINGS)
    assert [row[getattr(SETTINGS, n)] for n in SETTINGS._fields] == [
        0.1, 0.2, 0.3, 4.0, 0.5, 1.0, 9.0, 7.0]


def test_the_gains_row_holds_each_gain_at_its_column():
    gains = Gains(p=1.0, i=2.0, d=3.0, i_clamp_min=-4.0, i_clamp_max=5.0, u_clamp_min=-6.0,
                  u_clamp_max=7.0, antiwindup_strategy="none", tracking_time_constant=8.0,
                  d_filter_time_constant=9.0)
    row = gains.as_array(1)[0]
    for name in GAINS._fields:
        expected = 0.0 if name == "antiwindup_strategy" else getattr(gains, name)
        assert row[getattr(GAINS, name)] == expected, name


def test_parameter_reference_is_current():
    doc = Path(__file__).resolve().parents[1] / "docs" / "parameters.md"
    assert doc.read_text().strip() == markdown_reference().strip(), (
        "docs/parameters.md is stale: python -m clutch_msgs_config.params > docs/parameters.md")


@pytest.mark.parametrize("name", list(PARAMETER_FILES))
def test_the_shipped_parameter_files_are_generated_from_the_schema(name):
    assert (config_dir() / name).read_text(encoding="utf-8") == parameter_file(name), (
        f"regenerate: python -m clutch_msgs_config.params yaml {config_dir()}")


def test_the_plant_layouts_are_the_interfaces_state_columns():
    for source, layout in (("state", X), ("output", OUT), ("status", STATUS)):
        published = itf.state_labels_from(source)
        assert layout._fields[:len(published)] == published, source
        assert sorted(layout) == list(range(layout_size(layout))), source
    assert [f.name for f in dataclasses.fields(Sample)] == [f.label for f in SAMPLE_FIELDS]
    assert {f.source for f in itf.STATE_FIELDS} == {"node", "time", "state", "output",
                                                    "status", "derived"}


def test_a_sample_and_the_state_message_read_the_kernel_by_label():
    plant = Driveline(VehicleParams())
    for k in range(300):
        plant.step(60.0, 2.0 * k)
    plant.out[0] = np.arange(len(OUT)) + 0.5  # distinct values: a swapped slot shows
    sample = plant.sample()
    vectors = {"state": (X, plant.x[0]), "output": (OUT, plant.out[0]),
               "status": (STATUS, plant.status[0])}
    for f in SAMPLE_FIELDS:
        value = getattr(sample, f.label)
        if f.source in vectors:
            layout, row = vectors[f.source]
            raw = row[getattr(layout, f.label)]
            assert value == (raw > 0.5 if f.unit == "bool" else raw) or (
                math.isnan(value) and math.isnan(raw)), f.label
    assert sample.slip_speed == plant.x[0, X.engine_speed] - plant.x[0, X.clutch_speed]
    assert sample.time == plant.time
    # the state message: every column at its label's index (distinct values: a swap shows)
    synthetic = Sample(*(k + 0.5 for k in range(len(SAMPLE_FIELDS))))
    own = {"seq": -1.0, "commands_stale": -2.0}
    assert state_row(synthetic, **own) == [
        own[label] if label in own else getattr(synthetic, label) for label in itf.STATE_LABELS]


def test_every_cross_rule_reads_parameters_of_a_node():
    names = {s.name for specs in SCHEMAS.values() for s in specs}
    for read, _ in CROSS_RULES:
        assert set(read) <= names, read


def test_plant_parameters_are_the_blocks_and_the_nodes_own():
    blocks = {s.name for s in TWO_PLATE + SENSOR_FAULTS + ACTUATOR_FAULTS + CLUTCH_ENGINE}
    assert blocks <= {s.name for s in PLANT}
    assert len({s.name for s in PLANT}) == len(PLANT)


# ------------------------------------------------------------------ the mechanism itself
def test_a_kernel_layout_numbers_names_and_blocks_in_order():
    layout = kernel_layout("Example", ("a", Block("gains", 3), "b"), start=2)
    assert tuple(layout) == (2, 3, 6) and layout.b == 6
    assert layout_size(layout) == 5 and layout_end(layout) == 7
    assert layout_names(layout) == ("a", "b")
    with pytest.raises(ValueError, match="declared twice"):
        kernel_layout("Twice", ("a", "b", "a"))


EXAMPLE = kernel_layout("CompiledExample", ("first", Block("block", 4), "last"))


@njit(cache=False)
def _read_example(v):
    total = 0.0
    for i in range(EXAMPLE.block, EXAMPLE.last):
        total += v[i]
    return v[EXAMPLE.last] * 100.0 + total + len(EXAMPLE)


def test_a_layout_is_a_compile_time_constant_in_compiled_code():
    v = np.arange(6.0)
    assert _read_example(v) == 5.0 * 100.0 + (1 + 2 + 3 + 4) + 3


def test_a_values_dataclass_is_frozen_typed_and_refuses_a_doubled_field():
    specs = (spec("group.rate", 2.0, "a rate", "1/s"), spec("group.on", True, "a flag"),
             spec("group.values", [1.0, 2.0], "numbers"), spec("group.n", 3, "a count"))

    @values_dataclass(specs, prefix="group.")
    class Example:
        extra: float = 7.0

    example = Example.from_values({"group.rate": 4, "group.values": [3, 4], "group.n": 5})
    assert example == Example(rate=4.0, on=True, values=(3.0, 4.0), n=5, extra=7.0)
    assert type(example.rate) is float and type(example.values[0]) is float
    with pytest.raises(dataclasses.FrozenInstanceError):
        example.rate = 1.0
    with pytest.raises(ValueError, match="declared twice"):
        values_dataclass((spec("a.x", 1.0, "x"), spec("b.x", 2.0, "x")),
                         prefix=("a.", "b."))(type("Twice", (), {}))


@pytest.mark.parametrize("value, words", [
    (2, None), (True, "must be a number, got bool"), ("x", "must be a number, got str"),
    (math.inf, "must be finite"), (11, "above its maximum 10.0 m"),
    (-1.0, "below its minimum 0.0 m")])
def test_check_value_takes_an_integer_for_a_double_and_names_what_is_wrong(value, words):
    reason = check_value(spec("length", 1.0, "a length", "m", min=0.0, max=10.0), value)
    assert reason is None if words is None else words in reason
