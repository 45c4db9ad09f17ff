"""The control law's settings as typed values, generated from the controller's parameter
schema (``params.CONTROLLER``: names, defaults, units and ranges there, nowhere else; no ROS
imports). Each field may be an (N,) array for a batch of rigs."""

from __future__ import annotations

import numpy as np

from clutch_msgs_config.params import CONTROLLER
from clutch_msgs_config.schema import choice_reason, values_dataclass

# the node's own parameters and the two loops' gains (``pid.Gains``) are not the law's
_NOT_LAW = ("engine_pid.", "slip_pid.", "open_loop.", "feedback_timeout",
            "frozen_feedback_timeout", "model_error.", "vehicle_mismatch")


@values_dataclass(s for s in CONTROLLER if not s.name.startswith(_NOT_LAW))
class Settings:
    """The reference, limit and observer settings of the control law (SI units, see
    docs/parameters.md); ``from_values`` takes ROS parameter names."""

    def validate(self) -> str | None:
        """Why these settings are unusable (a name not among a choice's), or None."""
        for name, spec in self.SPECS.items():
            if spec.choices:
                value = getattr(self, name)
                for given in [value] if isinstance(value, str) else np.ravel(value):
                    reason = choice_reason(name, spec.choices, given)
                    if reason:
                        return reason
        return None

    def choice_index(self, name: str) -> float | list[int]:
        """The field ``name`` of a choice as its index among the choices (per rig)."""
        value, choices = getattr(self, name), self.SPECS[name].choices
        if isinstance(value, str):
            return choices.index(value)
        return [choices.index(v) for v in np.ravel(value)]
