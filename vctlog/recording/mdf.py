"""Bench recordings as MDF4 (``.mf4``), through asammdf.

Layout: two channel groups, each with its own time master. The crank group holds
``crank_deg``, ``engine_speed_rpm``, ``ivo_deg``, ``evo_deg``; the ctrl group holds
``ivo_ref_deg``, ``evo_ref_deg``, ``ivo_duty``, ``evo_duty``, ``map_kpa``, ``oil_temp_c``
(either actuator's channels may be absent). Groups are found by the channels they hold, not by
their order. Header: the start time in the header block (UTC ns + the UTC offset, to the µs), the
engine and bench ids as ``engine_id``/``bench_id`` entries of the header comment's
``<common_properties>``.

Duty is read by its unit: ``%`` is divided by 100, ``1``/``-``/``fraction`` (or no unit with
values within 0–1) is a fraction; a duty with no or an unknown unit that exceeds 1 is refused.
"""

from __future__ import annotations

import io
import re
import xml.etree.ElementTree as ET
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path
from typing import BinaryIO, Literal

import numpy as np
import polars as pl
from asammdf import MDF, Signal
from asammdf.blocks import v4_constants as v4c
from asammdf.blocks.mdf_v4 import MDF4

from vctlog import ACTUATORS
from vctlog.errors import BadRecording
from vctlog.recording.channels import (
    ACTUATOR_CHANNELS,
    CRANK_CHANNELS,
    CTRL_CHANNELS,
    DUTY_CHANNELS,
    FRACTION_UNITS,
    PERCENT_UNITS,
    UNIT_SPELLINGS,
    UNITS,
)
from vctlog.recording.raw import Header, RawRecording, exception_summary
from vctlog.recording.types import Recording

DutyUnit = Literal["1", "%"]

_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
_ID_FIELDS = ("engine_id", "bench_id")
_NUMERIC_DATA_TYPES = {
    v4c.DATA_TYPE_UNSIGNED_INTEL,
    v4c.DATA_TYPE_UNSIGNED_MOTOROLA,
    v4c.DATA_TYPE_SIGNED_INTEL,
    v4c.DATA_TYPE_SIGNED_MOTOROLA,
    v4c.DATA_TYPE_REAL_INTEL,
    v4c.DATA_TYPE_REAL_MOTOROLA,
}
_REAL_DATA_TYPES = {v4c.DATA_TYPE_REAL_INTEL, v4c.DATA_TYPE_REAL_MOTOROLA}


def read_mdf(path: Path, data: bytes) -> RawRecording:
    """The rasters and header of the MDF4 file ``path`` whose bytes are ``data``.

    Raises BadRecording for an unreadable file or a layout other than the one above.
    """
    try:
        mdf = MDF(io.BytesIO(data))
    except Exception as exc:  # asammdf fails on damaged files with whatever error it meets
        _release_half_built(exc)
        raise BadRecording(path, f"unreadable MDF4 ({exception_summary(exc)})") from None
    with mdf:
        try:
            return _read_open_mdf(mdf, path)
        except BadRecording:
            raise
        except Exception as exc:
            raise BadRecording(path, f"unreadable MDF4 ({exception_summary(exc)})") from None


def write_mdf(rec: Recording, f: BinaryIO, duty_unit: DutyUnit = "1") -> None:
    """Write ``rec`` as uncompressed MDF4 to the open binary file ``f``.

    ``duty_unit`` "%" writes duty in percent (unit ``%``) instead of as a fraction (unit ``1``).
    Every frame column but ``bridged`` is written; nulls become NaN.
    """
    _check_header_writable(rec)
    mdf = MDF(version="4.10")
    try:
        hd = mdf.header
        hd.comment = _header_comment(rec.meta.engine_id, rec.meta.bench_id)
        _set_start_time(hd, rec.meta.started_at)
        for raster, frame in (("crank", rec.crank), ("ctrl", rec.ctrl)):
            mdf.append(
                _signals(frame, duty_unit),
                acq_name=raster,
                comment=f"vctlog {raster} raster",
                common_timebase=True,
            )
        mdf.save(f, compression=v4c.CompressionAlgorithm.NO_COMPRESSION)
    finally:
        mdf.close()


def _release_half_built(exc: BaseException) -> None:
    # asammdf's MDF4.__del__ raises on an object whose __init__ failed part-way, which prints an
    # "Exception ignored" traceback to stderr for every damaged file. Close such objects here,
    # where the traceback still reaches them, so that the one error line stays the only output.
    tb = exc.__traceback__
    while tb is not None:
        obj = tb.tb_frame.f_locals.get("self")
        if isinstance(obj, MDF4) and not getattr(obj, "_closed", True):
            obj._closed = True
            obj._tempfile.close()
        tb = tb.tb_next


def _read_open_mdf(mdf: MDF, path: Path) -> RawRecording:
    if not str(mdf.version).startswith("4"):
        raise BadRecording(path, f"not MDF4 (MDF version {mdf.version})")
    crank_group, ctrl_group = _raster_groups(mdf, path)
    notes: list[str] = []
    crank = _group_frame(mdf, crank_group, CRANK_CHANNELS, "crank", path, notes)
    ctrl = _group_frame(mdf, ctrl_group, CTRL_CHANNELS, "ctrl", path, notes)
    header = _header(mdf, notes)
    return RawRecording(
        crank=crank, ctrl=ctrl, crank_file=path, ctrl_file=path, header=header, notes=tuple(notes)
    )


def _groups_of(mdf: MDF, name: str) -> list[int]:
    return [g for g, _ in mdf.channels_db.get(name, ())]


def _raster_groups(mdf: MDF, path: Path) -> tuple[int, int]:
    """Indices of the crank group (holding crank_deg) and the ctrl group (holding the duties)."""
    if not any(name in mdf.channels_db for names in ACTUATOR_CHANNELS.values() for name in names):
        prefixes = " nor ".join(f"{p}_*" for p in ACTUATORS.values())
        raise BadRecording(path, f"no actuator channels: neither {prefixes}")
    crank_groups = _groups_of(mdf, "crank_deg")
    if not crank_groups:
        raise BadRecording(path, "required channel crank_deg missing")
    if len(crank_groups) > 1:
        raise BadRecording(
            path, f"crank_deg appears in channel groups {_listed(crank_groups)}; expected one"
        )
    crank = crank_groups[0]
    duty_groups = sorted({g for name in DUTY_CHANNELS for g in _groups_of(mdf, name)})
    if not duty_groups:
        names = " nor ".join(DUTY_CHANNELS)
        raise BadRecording(path, f"no ctrl group: neither {names} found")
    if crank in duty_groups:
        raise BadRecording(
            path,
            f"the duty shares channel group {crank} with crank_deg: the crank raster needs a "
            "channel group of its own with its own time master",
        )
    if len(duty_groups) > 1:
        raise BadRecording(
            path,
            f"duty channels lie in channel groups {_listed(duty_groups)}; expected one ctrl group",
        )
    return crank, duty_groups[0]


def _listed(groups: list[int]) -> str:
    return ", ".join(str(g) for g in groups[:-1]) + f" and {groups[-1]}"


def _group_frame(
    mdf: MDF,
    group: int,
    names: tuple[str, ...],
    raster: str,
    path: Path,
    notes: list[str],
) -> pl.DataFrame:
    """The raster in channel group ``group``: time_s (from its master) and the channels found."""
    wanted: list[tuple[str, int]] = []
    for name in names:
        here = [i for g, i in mdf.channels_db.get(name, ()) if g == group]
        if len(here) > 1:
            raise BadRecording(path, f"{name} appears {len(here)} times in the {raster} group")
        if here:
            wanted.append((name, here[0]))
        elif name in mdf.channels_db:
            raise BadRecording(path, f"{name} is not in the {raster} group (channel group {group})")
    master = _time_master(mdf, group, raster, path)
    _check_record_count(mdf, group, raster, path)
    for name, index in wanted + [("time master", master)]:
        _check_layout(mdf, group, index, name, path)

    signals = mdf.select([(name, group, index) for name, index in wanted], copy_master=False)
    time_s = np.asarray(signals[0].timestamps, dtype=np.float64)
    columns = {"time_s": time_s}
    for (name, _), signal in zip(wanted, signals):
        values = _values(signal, name, time_s.size, path)
        if name in DUTY_CHANNELS:
            values = _duty_fraction(values, name, signal.unit, path, notes)
        else:
            _check_unit(name, signal.unit, path)
        columns[name] = values
    return pl.DataFrame(columns)


def _time_master(mdf: MDF, group: int, raster: str, path: Path) -> int:
    index = mdf.masters_db.get(group)
    channels = mdf.groups[group].channels
    if index is None or not 0 <= index < len(channels):
        raise BadRecording(path, f"the {raster} group (channel group {group}) has no time master")
    master = channels[index]
    if master.channel_type != v4c.CHANNEL_TYPE_MASTER or master.sync_type != v4c.SYNC_TYPE_TIME:
        raise BadRecording(
            path,
            f"the {raster} group (channel group {group}) has no time master (its master is "
            f"{v4c.SYNC_TYPE_TO_STRING.get(master.sync_type, master.sync_type)})",
        )
    unit = (master.unit or "").strip()
    if unit and unit.lower() not in UNIT_SPELLINGS["s"]:
        raise BadRecording(path, f"the {raster} group's time master has unit {unit!r}; expected s")
    return index


def _check_record_count(mdf: MDF, group: int, raster: str, path: Path) -> None:
    # asammdf sizes its arrays by the group's record count; a corrupt count would have it
    # allocate terabytes. The records must fit in the group's data blocks.
    grp = mdf.groups[group]
    cg = grp.channel_group
    sizes = [block.original_size for block in grp.data_blocks]
    if None in sizes:
        return
    if cg.cycles_nr * (cg.samples_byte_nr + cg.invalidation_bytes_nr) > sum(sizes):
        raise BadRecording(
            path,
            f"unreadable MDF4 (the {raster} group claims {cg.cycles_nr} records, more than "
            "its data holds)",
        )


def _check_layout(mdf: MDF, group: int, index: int, name: str, path: Path) -> None:
    # asammdf trusts the byte offsets and bit counts it reads; a corrupt one makes its C reader
    # write outside its buffers and kill the process. Refuse such channels before reading data.
    grp = mdf.groups[group]
    channel = grp.channels[index]
    if channel.channel_type not in (v4c.CHANNEL_TYPE_VALUE, v4c.CHANNEL_TYPE_MASTER):
        raise BadRecording(
            path,
            f"{name} is not a plain value channel "
            f"({v4c.CHANNEL_TYPE_TO_STRING.get(channel.channel_type, channel.channel_type)})",
        )
    if channel.data_type not in _NUMERIC_DATA_TYPES:
        raise BadRecording(path, f"{name} is not numeric (MDF data type {channel.data_type})")
    bits = channel.bit_count
    if not 1 <= bits <= 64 or (channel.data_type in _REAL_DATA_TYPES and bits not in (16, 32, 64)):
        raise BadRecording(path, f"unreadable MDF4 ({name} has {bits} bits)")
    end = channel.byte_offset + (channel.bit_offset + bits + 7) // 8
    if end > grp.channel_group.samples_byte_nr:
        raise BadRecording(path, f"unreadable MDF4 ({name} lies outside its group's records)")


def _values(signal: Signal, name: str, n: int, path: Path) -> np.ndarray:
    samples = np.asarray(signal.samples)
    if samples.dtype.kind not in "biuf" or samples.ndim != 1:
        raise BadRecording(path, f"{name} is not a numeric channel ({samples.dtype})")
    if samples.size != n:
        raise BadRecording(
            path, f"unreadable MDF4 ({name} has {samples.size} samples, its time master {n})"
        )
    values = samples.astype(np.float64)  # always a copy: asammdf may hand out shared buffers
    if signal.invalidation_bits is not None:
        values[np.asarray(signal.invalidation_bits, dtype=bool)] = np.nan
    return values


def _check_unit(name: str, unit: str, path: Path) -> None:
    unit = (unit or "").strip()
    expected = UNITS[name]
    if unit and unit.lower() not in UNIT_SPELLINGS[expected]:
        raise BadRecording(path, f"{name} has unit {unit!r}; expected {expected}")


def _duty_fraction(
    values: np.ndarray, name: str, unit: str, path: Path, notes: list[str]
) -> np.ndarray:
    unit = (unit or "").strip()
    if unit in PERCENT_UNITS:
        notes.append(f"{name} converted from % to a fraction")
        return values / 100.0
    if unit.lower() in FRACTION_UNITS:
        return values
    finite = values[np.isfinite(values)]
    peak = float(finite.max()) if finite.size else 0.0
    if peak > 1.0:
        what = "has no unit" if not unit else f"has unit {unit!r}, which is not understood,"
        raise BadRecording(
            path, f"{name} {what} and reaches {peak:.6g}: percent or fraction? refusing to guess"
        )
    if unit:
        notes.append(f"{name} unit {unit!r} not understood; values within 0–1 read as a fraction")
    return values


def _header(mdf: MDF, notes: list[str]) -> Header:
    hd = mdf.header
    ids = _common_properties(hd.comment)
    return Header(
        engine_id=ids.get("engine_id"),
        bench_id=ids.get("bench_id"),
        started_at=_start_time(hd, notes),
    )


def _common_properties(comment: str) -> dict[str, str]:
    try:
        root = ET.fromstring(re.sub(r"\sxmlns=(['\"]).*?\1", "", comment))
    except ET.ParseError:
        return {}
    return {
        e.get("name"): e.text or ""
        for e in root.findall("./common_properties/e")
        if e.get("name") in _ID_FIELDS
    }


def _start_time(hd, notes: list[str]) -> datetime | None:
    """The header's start time: abs_time is ns since the epoch, in UTC unless flagged local."""
    if hd.abs_time == 0:
        return None
    if hd.time_flags & v4c.FLAG_HD_LOCAL_TIME:
        notes.append("the MDF4 header gives local time without a UTC offset: start time unknown")
        return None
    offset = timedelta(0)
    if hd.time_flags & v4c.FLAG_HD_TIME_OFFSET_VALID:
        offset = timedelta(minutes=hd.tz_offset + hd.daylight_save_time)
    utc = _EPOCH + timedelta(microseconds=hd.abs_time // 1000)
    return utc.astimezone(timezone(offset))


def _check_header_writable(rec: Recording) -> None:
    started = rec.meta.started_at
    if started is not None and started.utcoffset() is None:
        raise ValueError("started_at must be timezone-aware to be written")
    for field in _ID_FIELDS:
        value = getattr(rec.meta, field)
        if value is not None and ("\n" in value or "\r" in value):
            raise ValueError(f"{field} must be a single line to be written to an MDF4 header")


def _header_comment(engine_id: str | None, bench_id: str | None) -> str:
    root = ET.Element("HDcomment")
    ET.SubElement(root, "TX").text = "vctlog bench recording"
    props = ET.SubElement(root, "common_properties")
    for name, value in (("engine_id", engine_id), ("bench_id", bench_id)):
        if value is not None:
            ET.SubElement(props, "e", name=name).text = value
    return ET.tostring(root, encoding="unicode")


def _set_start_time(hd, started_at: datetime | None) -> None:
    if started_at is None:
        hd.abs_time = 0
        hd.tz_offset = hd.daylight_save_time = 0
        hd.time_flags = 0
        return
    hd.start_time = started_at  # sets the UTC offset fields and flags
    # ... but goes through a float timestamp; store the exact µs instead.
    hd.abs_time = (started_at - _EPOCH) // timedelta(microseconds=1) * 1000


def _signals(frame: pl.DataFrame, duty_unit: DutyUnit) -> list[Signal]:
    time_s = frame["time_s"].cast(pl.Float64).to_numpy()
    signals = []
    for name in frame.columns:
        if name in ("time_s", "bridged"):
            continue
        values = frame[name].cast(pl.Float64).fill_null(np.nan).to_numpy()
        unit = UNITS.get(name, "")
        if name in DUTY_CHANNELS and duty_unit == "%":
            values, unit = values * 100.0, "%"
        signals.append(Signal(samples=values, timestamps=time_s, name=name, unit=unit))
    return signals
