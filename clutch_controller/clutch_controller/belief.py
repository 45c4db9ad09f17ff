"""The controller's model of the vehicle (no ROS imports): the vehicle it is given with the
deliberate errors of its ``model_error.*`` parameters applied, in one place for the node and
the offline simulator."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from clutch_msgs_config.params import MODEL_ERROR
from clutch_msgs_config.vehicle import VehicleParams

RELATIVE = tuple(s.name.removeprefix("model_error.") for s in MODEL_ERROR
                 if s.name != "model_error.gear")


def model_errors(values: Mapping[str, Any]) -> dict[str, Any]:
    """The ``model_error.*`` entries of a controller's parameter values that differ from
    none (``{"gear": 2, "mass": 0.3}``; empty: the controller believes the vehicle)."""
    out: dict[str, Any] = {}
    if int(values.get("model_error.gear", 0)):
        out["gear"] = int(values["model_error.gear"])
    for name in RELATIVE:
        error = float(values.get(f"model_error.{name}", 0.0))
        if error != 0.0:
            out[name] = error
    return out


def believed_vehicle(vehicle: VehicleParams, values: Mapping[str, Any]) -> VehicleParams:
    """``vehicle`` as the controller believes it: the gear of ``model_error.gear`` (when not
    0) and each ``model_error.<field>`` as a relative error of that field (SI units)."""
    errors = model_errors(values)
    if not errors:
        return vehicle
    changes: dict[str, Any] = {name: getattr(vehicle, name) * (1.0 + errors[name])
                               for name in RELATIVE if name in errors}
    if "gear" in errors:
        changes["gear"] = errors["gear"]
    return dataclasses.replace(vehicle, **changes)
