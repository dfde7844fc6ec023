"""Bench files as test cells export them, built from a simulated recording, and its fair twin.

Test support only. Each writer lays a recording out the way one kind of tool does, in its own
names and units: an INCA-style MDF4 (device suffixes ``\\ETK:1``, a 180 °CA crank group, a 10 ms
group, a 100 ms group for manifold pressure and oil temperature, a CAN group of raw frames, no
engine id in the header), a CANape-style MDF4 (``::XCP`` suffixes, a time master in ms, duty as
a plain number, pressure in mbar with no unit stated, oil in K, the ids in the header) and a PUMA-style CSV pair
(``;``, decimal comma, a units row, a byte-order mark, CRLF).

:func:`fair_twin` is the same recording in vctlog's own names, holding exactly what these files
carry: manifold pressure and oil temperature are logged every 100 ms, so the twin's 10 ms
values are those samples repeated ten times (the value the 10 ms task holds); the engine speed
the INCA file logs every 10 ms is the simulator's own 10 ms speed, from which the simulator
interpolates its crank events' speed linearly, as vctlog does.
"""

from __future__ import annotations

import codecs
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
from asammdf import MDF, Signal
from asammdf.blocks import v4_constants as v4c

from vctlog.recording import Recording
from vctlog.recording.mdf import _header_comment, _set_start_time
from vctlog.sim import Simulation

SLOW_EVERY = 10
"""Slow channels are logged every 10th tick (100 ms)."""

INCA_NAMES = {
    "crank_deg": "EngAng_180\\ETK:1",
    "ivo_deg": "CamPhaseIn\\ETK:1",
    "evo_deg": "CamPhaseEx\\ETK:1",
    "engine_speed_rpm": "nEng\\ETK:1",
    "ivo_ref_deg": "CamPhaseIn_Sp\\ETK:1",
    "evo_ref_deg": "CamPhaseEx_Sp\\ETK:1",
    "ivo_duty": "VCT_In_Duty\\ETK:1",
    "evo_duty": "VCT_Ex_Duty\\ETK:1",
    "map_kpa": "p_Intake\\ETK:1",
    "oil_temp_c": "T_Oil\\ETK:1",
}
CANAPE_NAMES = {
    "crank_deg": "CrankAngleSeg::XCP",
    "engine_speed_rpm": "EngineSpeed::XCP",
    "ivo_deg": "CamIntakeAct::XCP",
    "evo_deg": "CamExhaustAct::XCP",
    "ivo_ref_deg": "CamIntakeDes::XCP",
    "evo_ref_deg": "CamExhaustDes::XCP",
    "ivo_duty": "OCV_Intake_DC::XCP",
    "evo_duty": "OCV_Exhaust_DC::XCP",
    "map_kpa": "MAP::XCP",
    "oil_temp_c": "OilTemp::XCP",
}
CSV_NAMES = {
    "time_s": "Zeit",
    "crank_deg": "KW",
    "engine_speed_rpm": "n_Mot",
    "ivo_deg": "NW_Ein",
    "evo_deg": "NW_Aus",
    "ivo_ref_deg": "NW_Ein_Soll",
    "evo_ref_deg": "NW_Aus_Soll",
    "ivo_duty": "PWM_Ein",
    "evo_duty": "PWM_Aus",
    "map_kpa": "p_Saug",
    "oil_temp_c": "T_Oel",
}


def fair_twin(sim: Simulation) -> Recording:
    """``sim``'s recording as the cell files carry it (see the module docstring)."""
    rec = sim.recording
    n = rec.ctrl.height
    held = {
        name: pl.Series(name, np.repeat(rec.ctrl[name].to_numpy()[::SLOW_EVERY], SLOW_EVERY)[:n])
        for name in ("map_kpa", "oil_temp_c")
    }
    return replace(rec, ctrl=rec.ctrl.with_columns(*held.values()))


def write_inca_mf4(sim: Simulation, path: Path) -> Path:
    """The INCA-style MDF4 of ``sim`` at ``path`` (engine id only in the file name)."""
    rec = sim.recording
    crank, ctrl = rec.crank, rec.ctrl
    tc, tt = crank["time_s"].to_numpy(), ctrl["time_s"].to_numpy()
    speed_10ms = sim.truth.frame["engine_speed_rpm"].to_numpy()
    names = INCA_NAMES

    def sig(values, t, name, unit):
        return Signal(np.asarray(values, dtype=np.float64), t, name=name, unit=unit)

    mdf = MDF(version="4.10")
    _set_start_time(mdf.header, rec.meta.started_at)
    mdf.header.comment = _header_comment(None, None)
    mdf.append(
        [sig(crank["crank_deg"], tc, names["crank_deg"], "°CA")]
        + [sig(crank[c], tc, names[c], "°CA") for c in ("ivo_deg", "evo_deg") if c in crank.columns],
        acq_name="180 °CA",
        common_timebase=True,
    )
    ten_ms = [sig(speed_10ms, tt, names["engine_speed_rpm"], "1/min")]
    for p in ("ivo", "evo"):
        if f"{p}_duty" in ctrl.columns:
            ten_ms.append(sig(100.0 * ctrl[f"{p}_duty"].to_numpy(), tt, names[f"{p}_duty"], "%"))
            ten_ms.append(sig(ctrl[f"{p}_ref_deg"], tt, names[f"{p}_ref_deg"], "°CA"))
    ten_ms.append(sig(np.full(tt.size, 1.0), tt, "Lambda\\ETK:1", "-"))  # not vctlog's: ignored
    mdf.append(ten_ms, acq_name="10ms", common_timebase=True)
    slow = slice(None, None, SLOW_EVERY)
    mdf.append(
        [
            sig(10.0 * ctrl["map_kpa"].to_numpy()[slow], tt[slow], names["map_kpa"], "hPa"),
            sig(ctrl["oil_temp_c"].to_numpy()[slow], tt[slow], names["oil_temp_c"], "°C"),
        ],
        acq_name="100ms",
        common_timebase=True,
    )
    mdf.append([can_frames(tt[::5])], acq_name="CAN1", common_timebase=True)
    mdf.save(path, overwrite=True, compression=v4c.CompressionAlgorithm.NO_COMPRESSION)
    mdf.close()
    return path


def can_frames(t: np.ndarray) -> Signal:
    """A bus-logging channel of raw CAN frames (ID, length, 8 data bytes) at the times ``t``."""
    frames = np.zeros(
        t.size,
        dtype=[("CAN_DataFrame.ID", "<u4"), ("CAN_DataFrame.DLC", "u1"),
               ("CAN_DataFrame.DataBytes", "u1", (8,))],
    )
    frames["CAN_DataFrame.ID"] = 0x1A0
    frames["CAN_DataFrame.DLC"] = 8
    frames["CAN_DataFrame.DataBytes"] = np.arange(t.size)[:, None] % 256
    return Signal(frames, t, name="CAN_DataFrame")


def write_canape_mf4(sim: Simulation, path: Path, *, engine_id: str, bench_id: str | None = None) -> Path:
    """The CANape-style MDF4 of ``sim`` at ``path``: the ids in the header, the 10 ms group's
    time master in ms, duty as a plain number (``-``), pressure in mbar without a unit stated,
    oil in K."""
    rec = sim.recording
    crank, ctrl = rec.crank, rec.ctrl
    tc, tt = crank["time_s"].to_numpy(), ctrl["time_s"].to_numpy()
    names = CANAPE_NAMES

    mdf = MDF(version="4.10")
    _set_start_time(mdf.header, rec.meta.started_at)
    mdf.header.comment = _header_comment(engine_id, bench_id)
    mdf.append(
        [Signal(crank[c].to_numpy(), tc, name=names[c], unit=u)
         for c, u in (("crank_deg", "deg"), ("engine_speed_rpm", "rpm"), ("ivo_deg", "deg"),
                      ("evo_deg", "deg")) if c in crank.columns],
        acq_name="Segment",
        common_timebase=True,
    )
    t_ms = tt * 1000.0
    ten_ms = []
    for p in ("ivo", "evo"):
        if f"{p}_duty" in ctrl.columns:
            ten_ms.append(Signal(ctrl[f"{p}_duty"].to_numpy(), t_ms, name=names[f"{p}_duty"], unit="-"))
            ten_ms.append(Signal(ctrl[f"{p}_ref_deg"].to_numpy(), t_ms, name=names[f"{p}_ref_deg"], unit="deg"))
    mdf.append(ten_ms, acq_name="10 ms", common_timebase=True)
    group = mdf.groups[-1]
    group.channels[mdf.masters_db[len(mdf.groups) - 1]].unit = "ms"
    slow = slice(None, None, SLOW_EVERY)
    mdf.append(
        [
            # states no unit: the map's [units] says mbar
            Signal(10.0 * ctrl["map_kpa"].to_numpy()[slow], tt[slow], name=names["map_kpa"], unit=""),
            Signal(ctrl["oil_temp_c"].to_numpy()[slow] + 273.15, tt[slow], name=names["oil_temp_c"], unit="K"),
        ],
        acq_name="100 ms",
        common_timebase=True,
    )
    mdf.save(path, overwrite=True, compression=v4c.CompressionAlgorithm.NO_COMPRESSION)
    mdf.close()
    return path


CSV_UNITS = {
    "time_s": ("ms", 1000.0), "crank_deg": ("°KW", 1.0), "engine_speed_rpm": ("U/min", 1.0),
    "ivo_deg": ("°KW", 1.0), "evo_deg": ("°KW", 1.0), "ivo_ref_deg": ("°KW", 1.0),
    "evo_ref_deg": ("°KW", 1.0), "ivo_duty": ("%", 100.0), "evo_duty": ("%", 100.0),
    "map_kpa": ("mbar", 10.0), "oil_temp_c": ("°C", 1.0),
}
"""Unit written in the CSV's units row, and the factor from vctlog's unit."""


def write_puma_csv(rec: Recording, stem: Path, others: int = 0) -> list[Path]:
    """``rec`` as a PUMA-style CSV pair ``<stem>.crank.csv`` + ``<stem>.ctrl.csv``: ``;``,
    decimal comma, a units row, a UTF-8 byte-order mark, CRLF line ends, German names; with
    ``others`` channels vctlog does not read after each of its own (numbers, and text in every
    third), as a cell's export holds them."""
    written = []
    for raster, frame in (("crank", rec.crank), ("ctrl", rec.ctrl)):
        names, units, data = [], [], []
        for c in (c for c in frame.columns if c != "bridged"):
            names.append(CSV_NAMES[c])
            units.append(CSV_UNITS[c][0])
            data.append([repr(float(x)).replace(".", ",") for x in frame[c].to_numpy() * CSV_UNITS[c][1]])
            for k in range(others):
                names.append(f"{CSV_NAMES[c]}_Kanal{k}")
                units.append("-" if k % 3 else "")
                data.append([f"{k},{i % 7}" if k % 3 else f"Zustand {i % 5}" for i in range(frame.height)])
        lines = [";".join(names), ";".join(units)]
        for row in zip(*data):
            lines.append(";".join(row))
        path = stem.with_name(f"{stem.name}.{raster}.csv")
        path.write_bytes(codecs.BOM_UTF8 + ("\r\n".join(lines) + "\r\n").encode("utf-8"))
        written.append(path)
    return written
