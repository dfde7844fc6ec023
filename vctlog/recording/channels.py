"""The channels of a bench recording: names in output order, units, actuator prefixes."""

from __future__ import annotations

from vctlog import ACTUATORS
from vctlog.recording.types import CRANK_COLUMNS, CTRL_COLUMNS, actuator_columns

CRANK_CHANNELS: tuple[str, ...] = CRANK_COLUMNS[1:] + tuple(
    c for a in ACTUATORS for c in actuator_columns(a)["crank"]
)
"""Crank-raster channels besides ``time_s``, in output column order."""

REF_CHANNELS = tuple(f"{p}_ref_deg" for p in ACTUATORS.values())
DUTY_CHANNELS = tuple(f"{p}_duty" for p in ACTUATORS.values())

CTRL_CHANNELS: tuple[str, ...] = REF_CHANNELS + DUTY_CHANNELS + CTRL_COLUMNS[1:]
"""Ctrl-raster channels besides ``time_s``, in output column order (the order of docs/formats.md)."""

ACTUATOR_CHANNELS = {
    a: actuator_columns(a)["crank"] + actuator_columns(a)["ctrl"] for a in ACTUATORS
}
"""Every channel an actuator contributes, e.g. inlet → ivo_deg, ivo_ref_deg, ivo_duty."""

UNITS = {
    "time_s": "s",
    "crank_deg": "deg",
    "engine_speed_rpm": "rpm",
    "map_kpa": "kPa",
    "oil_temp_c": "degC",
    **{c: "deg" for c in REF_CHANNELS},
    **{c: "1" for c in DUTY_CHANNELS},
    **{actuator_columns(a)["crank"][0]: "deg" for a in ACTUATORS},
}
"""The unit each channel is written and read in (duty as a fraction, unit ``1``); what a file
states is converted into it (:mod:`vctlog.recording.units`)."""
