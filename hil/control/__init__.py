"""hil.control: pitch-control algorithms (pure; see docs/control.md).

``CONTROLLERS = {"str", "pi", "none"}``; build one with ``build_controller(name, params_dict)`` and call
``ctrl.step(meas_dict, t_now_s=None) -> dict`` every ``ctrl.ts_s``.
"""
from .controllers import (CONTROLLERS, TELEMETRY_KEYS, NoneController, PIController, PitchController,  # noqa: F401
                          STRController, build_controller)
