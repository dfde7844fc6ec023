"""Bench recordings as MDF4 (``.mf4``), through asammdf.

Layout: channel groups, each with its own time master. The crank group is the one holding
``crank_deg`` (one row per crank event); the ctrl group the one holding the duties
``ivo_duty``/``evo_duty`` (the 10 ms task), which must be another group. Every other channel
(``engine_speed_rpm``, ``ivo_deg``, ``evo_deg`` of the crank raster; ``ivo_ref_deg``,
``evo_ref_deg``, ``map_kpa``, ``oil_temp_c`` of the ctrl raster) is read from whichever group
holds it: its own raster's group when it is there, else another group, whose samples are then
brought onto the raster (:mod:`vctlog.recording.rasters`). Either actuator's channels may be
absent. Groups are found by the channels they hold, not by their order; groups holding no
wanted channel (CAN frames, further engine channels) are not read at all. A channel map
(:mod:`vctlog.recording.channel_map`) gives the channels' names in the file; they are looked up
with asammdf's own channel search.

Units are read from each channel (and each group's time master) and converted into vctlog's
(:mod:`vctlog.recording.units`); a duty with no unit is a fraction when it stays within 0–1 and
refused otherwise. Header: the start time in the header block (UTC ns + the UTC offset, to the
µs), the engine and bench ids as ``engine_id``/``bench_id`` entries of the header comment's
``<common_properties>``.
"""

from __future__ import annotations

import io
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path
from typing import BinaryIO, Literal

import numpy as np
import polars as pl
from asammdf import MDF, Signal
from asammdf.blocks import v4_constants as v4c
from asammdf.blocks.mdf_v4 import MDF4

from vctlog.errors import BadRecording
from vctlog.recording.channel_map import (
    NO_MAP,
    ChannelMap,
    contract_values,
    missing_channels_error,
    same_channel_error,
    several_channels_error,
)
from vctlog.recording.channels import CRANK_CHANNELS, CTRL_CHANNELS, DUTY_CHANNELS, UNITS
from vctlog.recording.names import FileChannel, name_regex
from vctlog.recording.raw import Header, OtherRaster, RawRecording, exception_summary
from vctlog.recording.stored import FrameColumns, StoredFrame
from vctlog.recording.units import UnitError, conversion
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
_MASTER_TYPES = {v4c.CHANNEL_TYPE_MASTER, v4c.CHANNEL_TYPE_VIRTUAL_MASTER}


def read_mdf(path: Path, data: bytes | Path, channel_map: ChannelMap = NO_MAP, store: Path | None = None
             ) -> RawRecording:
    """The rasters and header of the MDF4 file ``path`` whose bytes are ``data`` (or which is
    read from its path ``data``, a channel at a time), its channels named as ``channel_map``
    says. With ``store`` (a folder), the rasters are
    :class:`~vctlog.recording.stored.StoredFrame` in its ``raw_crank`` and ``raw_ctrl``.

    Raises BadRecording for an unreadable file or a layout other than the one above, and
    ChannelMapError where the map's names do not fit the file.
    """
    try:
        # (an unfinished file is copied to be finished: into the store, not a system temporary
        # folder, which may be memory)
        mdf = MDF(io.BytesIO(data) if isinstance(data, bytes) else data,
                  **({} if store is None else {"temporary_folder": str(store)}))
    except Exception as exc:  # asammdf fails on damaged files with whatever error it meets
        _release_half_built(exc)
        raise BadRecording(path, f"unreadable MDF4 ({exception_summary(exc, path.name)})") from None
    with mdf:
        try:
            return _read_open_mdf(mdf, path, channel_map, store)
        except (BadRecording, OSError):  # (a full disk under the store, a failing drive: not a damaged file)
            raise
        except Exception as exc:
            raise BadRecording(path, f"unreadable MDF4 ({exception_summary(exc, path.name)})") from None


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


@dataclass(frozen=True)
class _Located:
    """Where one of vctlog's channels lies in the file."""

    group: int
    index: int
    label: str
    """Its name in the file."""


def _read_open_mdf(mdf: MDF, path: Path, channel_map: ChannelMap, store: Path | None) -> RawRecording:
    if not str(mdf.version).startswith("4"):
        raise BadRecording(path, f"not MDF4 (MDF version {mdf.version})")
    found = _file_channels(mdf)
    located = _located(mdf, path, channel_map)
    crank_group, ctrl_group = _raster_groups(located, path)
    notes: list[str] = []
    by_group: dict[int, dict[str, _Located]] = {}
    for name, where in located.items():
        by_group.setdefault(where.group, {})[name] = where
    frames: dict[int | None, pl.DataFrame | StoredFrame] = {
        crank_group: pl.DataFrame({"time_s": []}), ctrl_group: pl.DataFrame({"time_s": []})}
    elsewhere: dict[str, OtherRaster] = {}
    for group, channels in sorted(by_group.items()):
        raster = "crank" if group == crank_group else "ctrl" if group == ctrl_group else None
        own = CRANK_CHANNELS if raster == "crank" else CTRL_CHANNELS if raster == "ctrl" else ()
        columns = FrameColumns(None if store is None or raster is None else store / f"raw_{raster}")
        # (the group's times are kept only for channels brought onto another raster: a day's
        # ticks are 69 MB)
        others = any(name not in own for name in channels)
        time_s, other_values = None, {}
        for name, values in _group_channels(mdf, group, channels, path, channel_map, notes):
            if name == "time_s":
                time_s = values if others else None
                if raster is not None:
                    columns.add(name, values)
            elif name in own:
                columns.add(name, values)
            else:
                other_values[name] = values
            del values  # (before the next column is read)
        if raster is not None:
            frames[group] = columns.frame()
        for name, values in other_values.items():
            elsewhere[name] = OtherRaster(time_s, values, _group_label(mdf, group))
    return RawRecording(
        crank=frames[crank_group],
        ctrl=frames[ctrl_group],
        crank_file=path,
        ctrl_file=path,
        header=_header(mdf, notes),
        notes=tuple(notes),
        elsewhere=elsewhere,
        crank_found=found,
        ctrl_found=found,
    )


def _file_channels(mdf: MDF) -> tuple[FileChannel, ...]:
    """Every channel of the file but the time masters, once per name (only the channel blocks
    are read, no data)."""
    seen: dict[str, FileChannel] = {}
    for grp in mdf.groups:
        for channel in grp.channels:
            if channel.channel_type not in _MASTER_TYPES and channel.name not in seen:
                seen[channel.name] = FileChannel(channel.name, (channel.unit or "").strip())
    return tuple(seen.values())


def _located(mdf: MDF, path: Path, channel_map: ChannelMap) -> dict[str, _Located]:
    """Where each of vctlog's channels that the file holds lies. A name found in several groups
    is taken from its raster's group (the crank angle's for crank channels, the duty's for ctrl
    channels) when it lies there once."""
    located: dict[str, _Located] = {}
    for name in ("crank_deg", *DUTY_CHANNELS):
        where = _locate(mdf, name, None, path, channel_map)
        if where is not None:
            located[name] = where
    crank = located["crank_deg"].group if "crank_deg" in located else None
    duty = next((located[n].group for n in DUTY_CHANNELS if n in located), None)
    for name in CRANK_CHANNELS + CTRL_CHANNELS:
        if name not in located:
            where = _locate(mdf, name, crank if name in CRANK_CHANNELS else duty, path, channel_map)
            if where is not None:
                located[name] = where
    by_channel: dict[tuple[int, int], str] = {}
    for name, where in located.items():
        other = by_channel.setdefault((where.group, where.index), name)
        if other != name:
            raise same_channel_error(channel_map, other, name, where.label, path)
    return located


def _locate(mdf: MDF, name: str, preferred: int | None, path: Path, channel_map: ChannelMap) -> _Located | None:
    """Where the channel ``name`` lies (None when the file has none, and the map does not name
    it), found by asammdf's channel search for the map's name or glob."""
    hits = mdf.search(name_regex(channel_map.pattern(name)), mode="regex")
    entries = sorted({
        entry for hit in hits for entry in mdf.channels_db[hit]
        if mdf.groups[entry[0]].channels[entry[1]].channel_type not in _MASTER_TYPES
    })
    if not entries:
        if channel_map.is_mapped(name):
            raise missing_channels_error(channel_map, [name], path, _file_channels(mdf))
        return None
    if len(entries) > 1:
        # one channel logged in several groups is taken from its raster's group; several
        # channels that the name or glob matches are the map's ambiguity, never resolved here
        names = {mdf.groups[g].channels[i].name for g, i in entries}
        mine = [e for e in entries if e[0] == preferred]
        if len(names) > 1 or len(mine) != 1:
            described = [f"{mdf.groups[g].channels[i].name} ({_group_label(mdf, g)})" for g, i in entries]
            raise several_channels_error(channel_map, name, path, described)
        entries = mine
    group, index = entries[0]
    return _Located(group, index, mdf.groups[group].channels[index].name)


def _group_label(mdf: MDF, group: int) -> str:
    acq = (mdf.groups[group].channel_group.acq_name or "").strip()
    return f"channel group {group} ({acq})" if acq else f"channel group {group}"


def _raster_groups(located: dict[str, _Located], path: Path) -> tuple[int | None, int | None]:
    """The crank group (holding crank_deg) and the ctrl group (holding the duties); None for a
    raster whose defining channel is missing (validation then says what is missing)."""
    crank = located["crank_deg"].group if "crank_deg" in located else None
    duty_groups = sorted({located[n].group for n in DUTY_CHANNELS if n in located})
    if len(duty_groups) > 1:
        raise BadRecording(
            path,
            f"duty channels lie in channel groups {_listed(duty_groups)}; expected one ctrl group",
        )
    ctrl = duty_groups[0] if duty_groups else None
    if crank is not None and crank == ctrl:
        raise BadRecording(
            path,
            f"the duty shares channel group {crank} with crank_deg: the crank raster needs a "
            "channel group of its own with its own time master",
        )
    return crank, ctrl


def _listed(groups: list[int]) -> str:
    return ", ".join(str(g) for g in groups[:-1]) + f" and {groups[-1]}"


def _group_channels(
    mdf: MDF,
    group: int,
    channels: dict[str, _Located],
    path: Path,
    channel_map: ChannelMap,
    notes: list[str],
) -> Iterator[tuple[str, np.ndarray]]:
    """``("time_s", time (s))`` and then each of ``channels`` with its values (in vctlog's
    units) in channel group ``group``, read one at a time (the group's layout checked first)."""
    where = _group_label(mdf, group)
    master, master_unit = _time_master(mdf, group, where, path)
    _check_record_count(mdf, group, where, path)
    for name, located in channels.items():
        _check_layout(mdf, group, located.index, located.label, path)
    _check_layout(mdf, group, master, "time master", path)
    master_unit = channel_map.stated_unit("time_s", master_unit)
    try:
        to_seconds = conversion(master_unit or "s", "s")
    except UnitError:
        raise BadRecording(
            path, f"the time master of {where} has unit {master_unit!r}; expected a time (s, ms, µs)"
        ) from None
    time_s = to_seconds.apply(mdf.get_master(group))
    n = time_s.size
    yield "time_s", time_s
    del time_s
    for name, located in channels.items():
        samples, invalid = mdf.get(located.label, group, located.index, samples_only=True)
        values = _values(samples, invalid, located.label, n, path)
        del samples, invalid
        unit = channel_map.stated_unit(name, _unit(mdf.groups[group].channels[located.index]))
        yield name, contract_values(name, values, unit, path, notes, label=located.label)


def _unit(channel) -> str:
    """The channel's unit as asammdf's Signal states it: its conversion's, else its own."""
    conv = channel.conversion
    return ((conv and conv.unit) or channel.unit or "").strip()


def _time_master(mdf: MDF, group: int, where: str, path: Path) -> tuple[int, str]:
    """The index of ``group``'s time master and the unit it states."""
    index = mdf.masters_db.get(group)
    channels = mdf.groups[group].channels
    if index is None or not 0 <= index < len(channels):
        raise BadRecording(path, f"{where} has no time master")
    master = channels[index]
    if master.channel_type != v4c.CHANNEL_TYPE_MASTER or master.sync_type != v4c.SYNC_TYPE_TIME:
        raise BadRecording(
            path,
            f"{where} has no time master (its master is "
            f"{v4c.SYNC_TYPE_TO_STRING.get(master.sync_type, master.sync_type)})",
        )
    return index, (master.unit or "").strip()


def _check_record_count(mdf: MDF, group: int, where: str, path: Path) -> None:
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
            f"unreadable MDF4 ({where} claims {cg.cycles_nr} records, more than its data holds)",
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


def _values(samples, invalidation_bits, name: str, n: int, path: Path) -> np.ndarray:
    samples = np.asarray(samples)
    if samples.dtype.kind not in "biuf" or samples.ndim != 1:
        raise BadRecording(path, f"{name} is not a numeric channel ({samples.dtype})")
    if samples.size != n:
        raise BadRecording(
            path, f"unreadable MDF4 ({name} has {samples.size} samples, its time master {n})"
        )
    values = samples.astype(np.float64)  # always a copy: asammdf may hand out shared buffers
    if invalidation_bits is not None:
        values[np.asarray(invalidation_bits, dtype=bool)] = np.nan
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
