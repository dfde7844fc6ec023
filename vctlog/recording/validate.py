"""Validation of a bench recording: structure, time, plausible ranges, dropouts.

Uncompressed MDF4 has no checksum, so corrupt bytes read back silently: every value is
range-checked, and the crank raster's event angles and times are checked against each other, so
that corruption is refused rather than passed on.

Dropouts (NaN/inf, or null in Parquet/CSV) shorter than ``max_dropout_s`` are bridged and flagged
in the ``bridged`` column: on the crank raster the readings are left null (the estimator skips
them); on the ctrl raster values are held from the last good row (the first good one for a
leading dropout). A dropout's length is the time from its first bad row to the next good row,
so n bad rows on a 10 ms raster last n·10 ms. Gaps are measured alike and refused at the same
length: missing crank events from where the first of them was due to the next event logged,
missing ctrl ticks beyond the one tick expected, and the stretches without samples of a channel
logged on another raster (:mod:`vctlog.recording.rasters`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from vctlog import ACTUATORS
from vctlog.errors import BadRecording, UsageError
from vctlog.recording.channel_map import (
    MAPPABLE,
    NO_MAP,
    ChannelMap,
    foreign_channels_reason,
    missing_channels_error,
)
from vctlog.recording.channels import ACTUATOR_CHANNELS, CRANK_CHANNELS, CTRL_CHANNELS
from vctlog.recording.rasters import held, interpolated, longest_gap
from vctlog.recording.raw import OtherRaster, RawRecording
from vctlog.recording.stored import FrameColumns, StoredFrame, column_array
from vctlog.recording.types import CRANK_COLUMNS, CTRL_COLUMNS, Recording, RecordingMeta

_EPS_S = 1e-9
"""Slack on time comparisons, so that 10 rows of 0.01 s count as 0.1 s despite rounding."""


@dataclass(frozen=True)
class ValidationSettings:
    """Limits a recording must respect; values outside them are taken as corruption.

    Uncompressed MDF4 has no checksum, so every value read is range-checked against these
    limits, and a recording outside them is refused with :class:`vctlog.BadRecording` rather
    than passed on. The defaults suit a passenger-car engine on a bench; widen a limit for an
    engine that really goes beyond it. Pass them to :func:`vctlog.read_recording` or
    :func:`vctlog.recording_from_frames` (``validation=``). The constructor raises
    :class:`vctlog.UsageError` for a range whose low end is not below its high end.

    Parameters
    ----------
    max_dropout_s : float, default 0.1
        Dropouts (and ctrl-raster gaps) this long or longer make a recording bad (s); shorter
        ones are bridged and flagged in ``bridged``.
    crank_step_deg : float, default 180.0
        Crank angle between consecutive crank events (deg).
    crank_step_tolerance_deg : float, default 10.0
        Allowed deviation of a ``crank_deg`` step from a whole number of events (deg).
    event_timing_factor : float, default 2.0
        How far an event interval may differ from what ``engine_speed_rpm`` implies
        (a factor, either way).
    engine_speed_rpm : (float, float), default (100.0, 10000.0)
        Plausible engine speed (rpm).
    cam_deg : (float, float), default (-100.0, 200.0)
        Plausible cam timing, measured and reference (crank deg).
    duty : (float, float), default (0.0, 1.0)
        Plausible duty (fraction).
    map_kpa : (float, float), default (0.0, 400.0)
        Plausible manifold pressure (kPa).
    oil_temp_c : (float, float), default (-50.0, 200.0)
        Plausible oil temperature (°C).

    Examples
    --------
    >>> from vctlog import ValidationSettings
    >>> settings = ValidationSettings(max_dropout_s=0.2, oil_temp_c=(-40.0, 160.0))
    >>> settings.range_of("oil_temp_c")
    ((-40.0, 160.0), ' °C')
    >>> settings.range_of("ivo_duty")
    ((0.0, 1.0), ' (duty is a fraction)')
    """

    max_dropout_s: float = 0.1
    """Dropouts (and ctrl-raster gaps) this long or longer make a recording bad, s."""
    crank_step_deg: float = 180.0
    """Crank angle between consecutive crank events, deg."""
    crank_step_tolerance_deg: float = 10.0
    """Allowed deviation of a crank_deg step from a whole number of events, deg."""
    event_timing_factor: float = 2.0
    """How far an event interval may differ from what engine_speed_rpm implies (×/÷)."""
    engine_speed_rpm: tuple[float, float] = (100.0, 10000.0)
    cam_deg: tuple[float, float] = (-100.0, 200.0)
    """Cam timing, measured and reference, crank deg."""
    duty: tuple[float, float] = (0.0, 1.0)
    map_kpa: tuple[float, float] = (0.0, 400.0)
    oil_temp_c: tuple[float, float] = (-50.0, 200.0)

    def __post_init__(self) -> None:
        # A range the wrong way round (or of one value) would refuse every recording as corrupt,
        # each naming the file rather than the setting at fault.
        for name in ("engine_speed_rpm", "cam_deg", "duty", "map_kpa", "oil_temp_c"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise UsageError(f"validation {name} must be (low, high) with low < high, got ({lo:g}, {hi:g})")

    def range_of(self, channel: str) -> tuple[tuple[float, float], str] | None:
        """(lo, hi) and unit text for a channel's plausible values; None for crank_deg.

        Parameters
        ----------
        channel : str
            One of vctlog's channel names (``engine_speed_rpm``, ``ivo_duty``, ``evo_deg``…).

        Returns
        -------
        ((float, float), str) or None
            The limits and the unit as error messages write it after a value; None for a
            channel without a range check (``crank_deg``, ``time_s``).
        """
        if channel == "engine_speed_rpm":
            return self.engine_speed_rpm, " rpm"
        if channel.endswith("_duty"):
            return self.duty, " (duty is a fraction)"
        if channel == "map_kpa":
            return self.map_kpa, " kPa"
        if channel == "oil_temp_c":
            return self.oil_temp_c, " °C"
        if channel.endswith("_deg") and channel != "crank_deg":
            return self.cam_deg, "°"
        return None


def validated(
    raw: RawRecording,
    meta: RecordingMeta,
    settings: ValidationSettings,
    channel_map: ChannelMap = NO_MAP,
    store: Path | None = None,
) -> Recording:
    """The Recording that ``raw`` holds, checked and with short dropouts bridged; channels found
    on other rasters are brought onto their own (:mod:`vctlog.recording.rasters`). With
    ``store`` (a folder), its rasters are :class:`~vctlog.recording.stored.StoredFrame` there,
    each column written as soon as it is checked, rather than frames in memory.

    Raises BadRecording (naming the raster's file and one reason) for the first problem found;
    a ChannelMapError naming ``channel_map``'s file when a channel the map should name is missing.
    """
    actuators = _checked_presence(raw, channel_map)
    crank_names = CRANK_COLUMNS[1:] + tuple(c for c in CRANK_CHANNELS if _wanted(c, actuators))
    ctrl_names = tuple(c for c in CTRL_CHANNELS if c in CTRL_COLUMNS or _wanted(c, actuators))

    notes = list(raw.notes)
    crank_raster = _Raster(raw.crank, {}, raw.crank_file)
    ctrl_raster = _Raster(raw.ctrl, {}, raw.ctrl_file)
    crank_t = _checked_time(crank_raster.column("time_s"), "crank raster", raw.crank_file)
    ctrl_t = _checked_time(ctrl_raster.column("time_s"), "ctrl raster", raw.ctrl_file)
    if crank_t[-1] < ctrl_t[0] or ctrl_t[-1] < crank_t[0]:
        raise BadRecording(
            raw.crank_file,
            f"crank raster (t={crank_t[0]:.2f}…{crank_t[-1]:.2f} s) and ctrl raster "
            f"(t={ctrl_t[0]:.2f}…{ctrl_t[-1]:.2f} s) do not overlap",
        )
    for name, other in raw.elsewhere.items():
        if name in CRANK_CHANNELS:
            crank_raster.onto[name] = _onto_raster(name, other, crank_t, "crank events", settings, raw.crank_file,
                                                   notes)
        else:
            ctrl_raster.onto[name] = _onto_raster(name, other, ctrl_t, "ctrl ticks", settings, raw.ctrl_file, notes)
    # (a long recording's times are tens of MB: the ticks', checked, are read again after the
    # crank raster's checks, and the events' go before the ctrl raster's)
    del ctrl_t
    crank = _validated_crank(crank_raster, crank_t, crank_names, settings, notes, FrameColumns(None if store is None else store / "crank"))
    del crank_t, crank_raster
    ctrl = _validated_ctrl(ctrl_raster, ctrl_raster.column("time_s"), ctrl_names, settings, notes,
                           FrameColumns(None if store is None else store / "ctrl"))
    return Recording(crank=crank, ctrl=ctrl, meta=meta, notes=tuple(notes))


@dataclass(frozen=True)
class _Raster:
    """A raster as read, a column at a time (those brought from other rasters included)."""

    frame: pl.DataFrame | StoredFrame
    onto: dict[str, np.ndarray]
    file: Path

    def column(self, name: str) -> np.ndarray:
        return self.onto[name] if name in self.onto else column_array(self.frame, name)


def _wanted(channel: str, actuators: tuple[str, ...]) -> bool:
    return any(channel in ACTUATOR_CHANNELS[a] for a in actuators)


def _checked_presence(raw: RawRecording, channel_map: ChannelMap) -> tuple[str, ...]:
    """The actuators ``raw`` holds; refuses a raster that lacks a channel it needs (every
    actuator's when it holds none)."""
    found = set(raw.crank.columns) | set(raw.ctrl.columns) | set(raw.elsewhere)
    actuators = tuple(a for a in ACTUATORS if found & set(ACTUATOR_CHANNELS[a]))
    needed = actuators or tuple(ACTUATORS)
    missing: dict[str, list[str]] = {}
    for raster, frame, names in (("crank", raw.crank, CRANK_CHANNELS), ("ctrl", raw.ctrl, CTRL_CHANNELS)):
        here = set(frame.columns) | set(raw.elsewhere)
        required = ("time_s",) + tuple(
            c for c in names if c in CRANK_COLUMNS + CTRL_COLUMNS or _wanted(c, needed)
        )
        missing[raster] = [c for c in required if c not in here]
    if raw.crank_file == raw.ctrl_file:  # one file (MDF4): one message for all it lacks
        missing = {"crank": missing["crank"] + missing["ctrl"], "ctrl": []} if missing["crank"] else missing
    for raster, names in missing.items():
        if names:
            _refuse_missing(raw, names, raster, channel_map, no_actuator=not actuators)
    return actuators


def _refuse_missing(
    raw: RawRecording, missing: list[str], raster: str, channel_map: ChannelMap, no_actuator: bool
) -> None:
    """Refuse a raster lacking the channels ``missing``: the map's error with a map; without
    one, for a file named in foreign names, what it lacks, the closest it has, what it holds."""
    file, found = (
        (raw.crank_file, raw.crank_found) if raster == "crank" else (raw.ctrl_file, raw.ctrl_found)
    )
    if channel_map.path is not None:
        raise missing_channels_error(channel_map, missing, file, found)
    if any(c.name not in MAPPABLE for c in found):
        raise BadRecording(file, foreign_channels_reason(missing, found))
    if no_actuator:
        prefixes = " nor ".join(f"{p}_*" for p in ACTUATORS.values())
        raise BadRecording(file, f"no actuator channels: neither {prefixes}")
    raise BadRecording(file, f"required channel {missing[0]} missing from the {raster} raster")


def _checked_time(t: np.ndarray, raster: str, file: Path) -> np.ndarray:
    """The raster's time_s (s), which must be finite and strictly increasing over ≥ 2 rows."""
    if t.size < 2:
        raise BadRecording(file, f"{raster} has {t.size} row(s); at least 2 are needed")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        value = "NaN" if np.isnan(t[bad[0]]) else t[bad[0]]
        raise BadRecording(file, f"{raster}: time_s is {value} at index {bad[0]}")
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        i = int(back[0]) + 1
        raise BadRecording(
            file,
            f"{raster}: time_s is not strictly increasing at index {i} "
            f"(t={t[i]:.6g} s after t={t[i - 1]:.6g} s)",
        )
    return t


def _onto_raster(
    name: str,
    other: OtherRaster,
    t: np.ndarray,
    onto: str,
    settings: ValidationSettings,
    file: Path,
    notes: list[str],
) -> np.ndarray:
    """The channel ``name`` from its own raster ``other`` on the times ``t`` of its raster."""
    t_src = _checked_time(other.time_s, f"{name}'s raster ({other.where})", file)
    gap = longest_gap(t_src, t)
    if gap.skipped_s >= settings.max_dropout_s - _EPS_S:
        raise BadRecording(
            file,
            f"{name} ({other.where}) has no sample for {gap.length_s:.2f} s after "
            f"t={gap.after_s:.2f} s (its interval is {gap.interval_s * 1e3:.3g} ms; gaps of "
            f"{settings.max_dropout_s:g} s or more are not bridged)",
        )
    how = "interpolated linearly onto" if onto == "crank events" else "held onto"
    notes.append(f"{name} from {other.where} (every {gap.interval_s * 1e3:.3g} ms), {how} the {onto}")
    if onto == "crank events":
        return interpolated(t_src, other.values, t)
    return held(t_src, other.values, t)


@dataclass(frozen=True)
class _Dropouts:
    """Runs of non-finite values in one channel: first row, row after the run, length in s."""

    starts: np.ndarray
    ends: np.ndarray
    durations_s: np.ndarray

    @property
    def rows(self) -> int:
        return int((self.ends - self.starts).sum())


def _dropouts(bad: np.ndarray, t: np.ndarray) -> _Dropouts:
    edges = np.diff(bad.view(np.int8), prepend=np.int8(0), append=np.int8(0))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    # A run reaching the end lasts until the row that would have come next.
    t_end = np.where(ends < t.size, t[np.minimum(ends, t.size - 1)], t[-1] + (t[-1] - t[-2]))
    return _Dropouts(starts, ends, t_end - t[starts])


def _checked_values(
    name: str, x: np.ndarray, t: np.ndarray, settings: ValidationSettings, file: Path
) -> tuple[np.ndarray, _Dropouts]:
    """The channel's non-finite mask and its dropouts, refusing long dropouts and implausible values."""
    bad = ~np.isfinite(x)
    drops = _dropouts(bad, t)
    if bad.all():
        raise BadRecording(file, f"{name} has no finite value")
    long = np.flatnonzero(drops.durations_s >= settings.max_dropout_s - _EPS_S)
    if long.size:
        i = long[0]
        start = drops.starts[i]
        kind = "NaN" if np.isnan(x[start]) else f"{x[start]}"
        raise BadRecording(
            file,
            f"{name} is {kind} for {drops.durations_s[i]:.2f} s from t={t[start]:.2f} s "
            f"(only dropouts shorter than {settings.max_dropout_s:g} s are bridged)",
        )
    limits = settings.range_of(name)
    if limits is not None:
        (lo, hi), unit = limits
        with np.errstate(invalid="ignore"):
            outside = np.flatnonzero(((x < lo) | (x > hi)) & ~bad)
        if outside.size:
            i = outside[0]
            raise BadRecording(
                file, f"{name} = {x[i]:.6g} at t={t[i]:.2f} s is outside {lo:g}…{hi:g}{unit}"
            )
    return bad, drops


def _dropout_note(name: str, drops: _Dropouts, t: np.ndarray, how: str) -> str:
    n = drops.starts.size
    return (
        f"{name}: {n} short dropout{'s' if n > 1 else ''} bridged ({drops.rows} rows, longest "
        f"{drops.durations_s.max():.3f} s, first at t={t[drops.starts[0]]:.2f} s); {how}"
    )


def _validated_crank(
    raw: _Raster,
    t: np.ndarray,
    names: tuple[str, ...],
    settings: ValidationSettings,
    notes: list[str],
    out: FrameColumns,
) -> pl.DataFrame | StoredFrame:
    file = raw.file
    # (a column at a time: a long recording's raster is hundreds of MB; the angle and the speed
    # stay for the events' check at the end)
    deg = raw.column("crank_deg")
    # An event whose angle is unknown is a missing event: its row goes, as if never logged.
    no_angle, drops = _checked_values("crank_deg", deg, t, settings, file)
    keep = None
    if no_angle.any():
        keep = ~no_angle
        notes.append(_dropout_note("crank_deg", drops, t, "rows dropped"))
        t, deg = t[keep], deg[keep]
        if t.size < 2:
            raise BadRecording(file, "crank raster has fewer than 2 events with a crank angle")
    out.add("time_s", t)
    out.add("crank_deg", deg)

    bridged = np.zeros(t.size, dtype=bool)
    rpm = None
    for name in names[1:]:
        x = raw.column(name)
        x = x if keep is None else x[keep]
        bad, drops = _checked_values(name, x, t, settings, file)
        if bad.any():
            bridged |= bad
            x = np.where(bad, np.nan, x)  # inf too becomes null below
            notes.append(_dropout_note(name, drops, t, "readings left null"))
        out.add(name, x)
        if name == "engine_speed_rpm":
            rpm = x
    out.add("bridged", bridged)

    events = _checked_events(deg, t, rpm, settings, file)
    missing = events - 1
    # Missing events last from where the first of them was due to the next event logged, the
    # same measure as a dropout's, and are refused at the same length.
    dt = np.diff(t)
    missed_s = dt * missing / events
    long = np.flatnonzero(missed_s >= settings.max_dropout_s - _EPS_S)
    if long.size:
        i = long[0]
        raise BadRecording(
            file,
            f"crank raster has no events for {missed_s[i]:.2f} s after t={t[i]:.2f} s "
            f"({int(missing[i])} crank events missing; only gaps shorter than "
            f"{settings.max_dropout_s:g} s are bridged)",
        )
    if missing.any():
        gaps = np.flatnonzero(missing)
        worst = gaps[np.argmax(missing[gaps])]
        notes.append(
            f"crank raster: {int(missing.sum())} missing crank events in {gaps.size} "
            f"gap{'s' if gaps.size > 1 else ''} (longest {int(missing[worst])} events "
            f"before t={t[worst + 1]:.2f} s)"
        )
    return out.frame()


_EVENT_BLOCK = 1 << 18
"""Crank-event steps checked at once: the checks take a dozen arrays of the steps' length."""


def _checked_events(
    deg: np.ndarray, t: np.ndarray, rpm: np.ndarray, settings: ValidationSettings, file: Path
) -> np.ndarray:
    """Crank events per row step (1, or more where events are missing), checked against time."""
    n = deg.size - 1
    events = np.empty(n, dtype=np.int64)
    for a in range(0, n, _EVENT_BLOCK):
        b = min(a + _EVENT_BLOCK, n)
        step = np.diff(deg[a : b + 1])
        whole = np.rint(step / settings.crank_step_deg)
        off = np.abs(step - whole * settings.crank_step_deg)
        wrong = np.flatnonzero((whole < 1) | (off > settings.crank_step_tolerance_deg))
        if wrong.size:
            k = wrong[0]
            raise BadRecording(
                file,
                f"crank_deg steps by {step[k]:.6g}° at t={t[a + k + 1]:.3f} s (index {a + k + 1}); "
                f"expected a whole number of {settings.crank_step_deg:g}° crank events",
            )
        events[a:b] = whole
    # (a second pass: a step's error anywhere comes before a timing's)
    seconds_per_event = 60.0 * settings.crank_step_deg / 360.0
    f = settings.event_timing_factor
    for a in range(0, n, _EVENT_BLOCK):
        b = min(a + _EVENT_BLOCK, n)
        # Either neighbouring speed reading may describe the interval, depending on the bench.
        with np.errstate(invalid="ignore", divide="ignore"):
            fastest = np.fmax(rpm[a:b], rpm[a + 1 : b + 1])
            slowest = np.fmin(rpm[a:b], rpm[a + 1 : b + 1])
            dt = np.diff(t[a : b + 1])
            too_short = dt < events[a:b] * seconds_per_event / fastest / f
            too_long = dt > events[a:b] * seconds_per_event / slowest * f
        wrong = np.flatnonzero(too_short | too_long)
        if wrong.size:
            k = wrong[0]
            i = a + k
            implied = events[i] * seconds_per_event / (fastest[k] if too_short[k] else slowest[k])
            raise BadRecording(
                file,
                f"crank event at t={t[i + 1]:.6g} s comes {dt[k] * 1e3:.4g} ms after the previous "
                f"one, but {int(events[i])}×{settings.crank_step_deg:g}° at engine_speed_rpm "
                f"{rpm[i]:.6g}/{rpm[i + 1]:.6g} takes about {implied * 1e3:.4g} ms",
            )
    return events


def _validated_ctrl(
    raw: _Raster,
    t: np.ndarray,
    names: tuple[str, ...],
    settings: ValidationSettings,
    notes: list[str],
    out: FrameColumns,
) -> pl.DataFrame | StoredFrame:
    file = raw.file
    _checked_ticks(t, settings, file, notes)
    bridged = np.zeros(t.size, dtype=bool)
    out.add("time_s", t)
    for name in names:
        x = raw.column(name)
        bad, drops = _checked_values(name, x, t, settings, file)
        if bad.any():
            bridged |= bad
            x = _held(x, ~bad)
            notes.append(_dropout_note(name, drops, t, "values held from the last good row"))
        out.add(name, x)
    out.add("bridged", bridged)
    return out.frame()


def _checked_ticks(t: np.ndarray, settings: ValidationSettings, file: Path, notes: list[str]) -> None:
    """Refuses a gap between the ctrl raster's ticks ``t`` (s) too long to bridge, and notes
    the shorter ones. (Its own function: the steps are arrays of the ticks, a day's 69 MB.)"""
    dt = np.diff(t)
    tick = float(np.median(dt))
    long = np.flatnonzero(dt - tick >= settings.max_dropout_s - _EPS_S)
    if long.size:
        i = long[0]
        raise BadRecording(
            file,
            f"ctrl raster has no rows for {dt[i]:.2f} s after t={t[i]:.2f} s "
            f"(its tick is {tick * 1e3:.3g} ms; gaps of {settings.max_dropout_s:g} s or more "
            "are not bridged)",
        )
    gaps = np.flatnonzero(dt > 1.5 * tick)
    if gaps.size:
        notes.append(
            f"ctrl raster: {gaps.size} gap{'s' if gaps.size > 1 else ''} of missing ticks "
            f"(longest {dt[gaps].max():.3f} s, first after t={t[gaps[0]]:.2f} s)"
        )


_HOLD_BLOCK = 1 << 16
"""Rows :func:`_held` fills at a time."""


def _held(x: np.ndarray, good: np.ndarray) -> np.ndarray:
    """``x`` with each bad value replaced by the last good one before it (first good one if
    none), a block of rows at a time (whole, the indices took twice a day's column)."""
    out = np.empty_like(x)
    last = int(np.argmax(good))  # the last good row before the block: the first good one, before any
    for a in range(0, x.size, _HOLD_BLOCK):
        here = good[a : a + _HOLD_BLOCK]
        source = np.where(here, np.arange(a, a + here.size), -1)
        np.maximum.accumulate(source, out=source)
        source[source < 0] = last
        out[a : a + here.size] = x[source]
        last = int(source[-1])
    return out
