"""The channel map: how one test cell's files name, scale and identify vctlog's channels.

Test cells (INCA, CANape, PUMA, dSPACE exports) name channels their own way, state their own
units and keep the engine id in the file name. A channel map is a TOML file that says how::

    [channels]            # vctlog's name = the channel's name in the file: exact, or a glob
    crank_deg        = "EngAng_180*"
    engine_speed_rpm = "nEng"          # also finds nEng\\ETK:1 (device suffixes need no care)
    ivo_duty         = "VCT_In_PWM"
    # a channel left out keeps vctlog's name

    [units]               # only where the file states no unit or a wrong one
    oil_temp_c = "degF"

    [csv]                 # the CSV dialect, when it is not comma / decimal point / one header row
    separator = ";"
    decimal   = ","
    units_row = true      # a row of units under the header
    encoding  = "utf-8"   # any Python codec name; a byte-order mark is honoured anyway

    [identity]            # engine / bench ids when the file's header or meta.json has none
    engine_id = "E17"
    engine_id_from_filename = '^(?P<engine_id>[^_]+)_'   # a regex with that named group

A name or glob must match exactly one channel of the file (for MDF4 through asammdf's own
channel search; for a Parquet/CSV pair among the columns of the raster's file). Where one
channel lies in several channel groups, the one in the group of its raster (the crank angle's
group for crank channels, the duty's for ctrl channels) is taken. ``time_s`` names a pair's time
column; an MDF4 group's time is always its time master, whose unit ``[units] time_s`` sets
for every group (for masters that state none, or a wrong one).

Identity: the file's own header (MDF4) or ``meta.json`` (pairs) comes first; an id it lacks is
taken from the file name's regex, else from the fixed value. A file name the regex does not
match, with no fixed value to fall back on, is refused: such a file would otherwise join the
drift history of unknown engines.

Without a map every channel keeps vctlog's name and is read in the unit its file states.
"""

from __future__ import annotations

import codecs
import hashlib
import json
import re
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from vctlog.errors import BadRecording, ChannelMapError, UsageError
from vctlog.recording.channels import CRANK_CHANNELS, CTRL_CHANNELS, DUTY_CHANNELS, UNITS
from vctlog.recording.names import FileChannel, closest_channels
from vctlog.recording.raw import Header
from vctlog.recording.units import UnitError, conversion

INBOX_MAP = "channels.toml"
"""The map an inbox may hold for all its recordings (unless one is given explicitly)."""

MAPPABLE = ("time_s",) + CRANK_CHANNELS + CTRL_CHANNELS
"""The names a map may give: every channel of both rasters, and the pair's time column."""

_ID_FIELDS = ("engine_id", "bench_id")

UNFILED_MAP = Path("<channel map>")
"""What the errors of a map built in code (no :attr:`ChannelMap.path`) name instead of its file."""


@dataclass(frozen=True)
class CsvDialect:
    """How a bench writes its CSV files (the defaults are vctlog's own)."""

    separator: str = ","
    decimal: str = "."
    units_row: bool = False
    """A row of units right under the header."""
    encoding: str = "utf-8"
    """Any Python codec name; a byte-order mark (UTF-8 or UTF-16) overrides it."""


@dataclass(frozen=True)
class Identity:
    """Engine and bench ids for files whose header (or meta.json) has none."""

    engine_id: str | None = None
    bench_id: str | None = None
    engine_id_from_filename: str | None = None
    """A regex searched in the recording's stem; its group ``engine_id`` is the id."""
    bench_id_from_filename: str | None = None
    """The same for the bench id (group ``bench_id``)."""


@dataclass(frozen=True)
class ChannelMap:
    """A parsed channel map (the empty map when nothing is given: vctlog's own names).

    Says how one test cell's files name, scale and identify vctlog's channels (the module
    docstring shows the TOML file). Read one with
    :func:`vctlog.recording.load_channel_map` and pass it (or the file's path) to
    :func:`vctlog.read_recording` as ``channel_map``.

    Parameters
    ----------
    path : Path or None, default None
        The map file, named in every error about it (None for the empty map).
    channels : tuple of (str, str), default ()
        vctlog name → name or glob in the file, sorted by vctlog name.
    units : tuple of (str, str), default ()
        vctlog name → the unit to read it in, whatever the file states.
    csv : CsvDialect, default vctlog's own
        Separator, decimal mark, units row and encoding of the cell's CSV files.
    identity : Identity, default no rules
        Engine and bench ids (fixed, or regexes on the file name) for files whose header
        has none.

    Examples
    --------
    >>> from pathlib import Path
    >>> from vctlog.recording.channel_map import parse_channel_map
    >>> cell = parse_channel_map('''
    ... [channels]
    ... ivo_duty = "VCT_In_PWM"
    ... [units]
    ... oil_temp_c = "degF"
    ... [identity]
    ... engine_id_from_filename = '^(?P<engine_id>[^_]+)_'
    ... ''', Path("cell.toml"))
    >>> cell.pattern("ivo_duty"), cell.pattern("map_kpa"), cell.is_mapped("map_kpa")
    ('VCT_In_PWM', 'map_kpa', False)
    >>> cell.stated_unit("oil_temp_c", "degC"), cell.stated_unit("map_kpa", "kPa")
    ('degF', 'kPa')
    """

    path: Path | None = None
    """The map file, named in every error about it (None for the empty map)."""
    channels: tuple[tuple[str, str], ...] = ()
    """vctlog name → name or glob in the file."""
    units: tuple[tuple[str, str], ...] = ()
    """vctlog name → the unit to read it in, whatever the file states."""
    csv: CsvDialect = field(default_factory=CsvDialect)
    identity: Identity = field(default_factory=Identity)

    def pattern(self, name: str) -> str:
        """The name or glob the file uses for the channel ``name``.

        Parameters
        ----------
        name : str
            One of vctlog's channel names.

        Returns
        -------
        str
            The map's name or glob for it, else ``name`` itself.
        """
        return dict(self.channels).get(name, name)

    def is_mapped(self, name: str) -> bool:
        """Whether ``[channels]`` gives a name for vctlog's channel ``name``.

        Parameters
        ----------
        name : str
            One of vctlog's channel names.

        Returns
        -------
        bool
            False for a channel the file names as vctlog does.
        """
        return name in dict(self.channels)

    def stated_unit(self, name: str, file_unit: str) -> str:
        """The unit to read ``name`` in: the map's override, else what the file states.

        Parameters
        ----------
        name : str
            One of vctlog's channel names.
        file_unit : str
            The unit the file states for it ("" when none).

        Returns
        -------
        str
            The ``[units]`` entry for ``name``, else ``file_unit``.
        """
        return dict(self.units).get(name, file_unit)

    @property
    def digest(self) -> str:
        """sha256 (hex) of the map's content, not its layout: comments, order and spacing of the
        file change nothing, a changed name, unit, dialect or identity rule changes it.

        Returns
        -------
        str
            64 hex digits; the nightly's cache keys include it.

        Examples
        --------
        >>> from pathlib import Path
        >>> from vctlog.recording.channel_map import parse_channel_map
        >>> a = parse_channel_map('[channels]\\nivo_duty = "PWM"  # the inlet valve', Path("a.toml"))
        >>> b = parse_channel_map('[channels]\\n\\nivo_duty="PWM"', Path("b.toml"))
        >>> a.digest == b.digest, len(a.digest)
        (True, 64)
        """
        doc = {
            "channels": sorted(self.channels),
            "units": sorted(self.units),
            "csv": asdict(self.csv),
            "identity": asdict(self.identity),
        }
        text = json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    def error(self, reason: str) -> ChannelMapError:
        """The configuration error ``reason`` about this map.

        Parameters
        ----------
        reason : str
            What is wrong, in one line.

        Returns
        -------
        vctlog.errors.ChannelMapError
            A :class:`vctlog.BadRecording` and :class:`vctlog.UsageError` naming :attr:`path`,
            or ``<channel map>`` for a map built in code without a file.
        """
        # A map built in code has no file to name, but its misfit is still the map's: a
        # ChannelMapError, so that a batch fails only the recording it met.
        return ChannelMapError(self.path if self.path is not None else UNFILED_MAP, reason)

    def identified(self, header: Header, stem: str) -> tuple[Header, tuple[str, ...]]:
        """``header`` with the ids it lacks taken from the identity rules for the file ``stem``,
        and a note per id so taken.

        Parameters
        ----------
        header : vctlog.recording.raw.Header
            The ids (and start) the file itself states.
        stem : str
            The recording's name, which the ``*_from_filename`` regexes search.

        Returns
        -------
        (Header, tuple of str)
            The completed header and the notes (``"engine_id 'E17' from the file name"``).

        Raises
        ------
        vctlog.errors.ChannelMapError
            When a regex does not match the stem and no fixed id stands in.

        Examples
        --------
        >>> from pathlib import Path
        >>> from vctlog.recording.channel_map import parse_channel_map
        >>> from vctlog.recording.raw import Header
        >>> cell = parse_channel_map("[identity]\\nengine_id_from_filename = '^(?P<engine_id>[^_]+)_'",
        ...                          Path("cell.toml"))
        >>> header, notes = cell.identified(Header(), "E17_steps_001")
        >>> header.engine_id, notes
        ('E17', ("engine_id 'E17' from the file name",))
        """
        ids: dict[str, str | None] = {}
        notes = []
        for name in _ID_FIELDS:
            if getattr(header, name) is not None:
                continue
            rx = getattr(self.identity, f"{name}_from_filename")
            fixed = getattr(self.identity, name)
            found = re.search(rx, stem) if rx is not None else None
            if found is not None and found.group(name):
                ids[name] = found.group(name)
                notes.append(f"{name} {ids[name]!r} from the file name")
            elif fixed is not None:
                ids[name] = fixed
                notes.append(f"{name} {fixed!r} from the channel map")
            elif rx is not None:
                raise self.error(f"{name}_from_filename {rx!r} does not match the file name {stem!r}")
        return replace(header, **ids), tuple(notes)


NO_MAP = ChannelMap()


def load_channel_map(path: str | Path) -> ChannelMap:
    """The channel map in the TOML file ``path``.

    Raises UsageError (the file and the problem) for a file that cannot be read, is not TOML, or
    holds an unknown table or key, an unknown channel name, a unit that does not measure its
    channel's quantity, a bad CSV dialect or a bad regex.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsageError(f"{path}: channel map not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read the channel map ({exc})") from None
    return parse_channel_map(text, path)


def parse_channel_map(text: str, path: Path) -> ChannelMap:
    """The channel map written ``text`` (read from ``path``, which errors name)."""

    def bad(problem: str) -> UsageError:
        return UsageError(f"{path}: {problem}")

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise bad(f"not valid TOML ({exc})") from None
    tables = {"channels": {}, "units": {}, "csv": {}, "identity": {}}
    unknown = sorted(set(doc) - set(tables))
    if unknown:
        raise bad(f"unknown table(s) {', '.join(unknown)} (a channel map has "
                  "[channels], [units], [csv] and [identity])")
    for name in tables:
        if not isinstance(doc.get(name, {}), dict):
            raise bad(f"{name} must be a table ([{name}])")
        tables[name] = doc.get(name, {})
    channels = _names(tables["channels"], "channels", bad)
    units = _names(tables["units"], "units", bad)
    for name, unit in units:
        try:
            conversion(unit, UNITS[name])
        except UnitError as exc:
            raise bad(f"[units] {name} = {unit!r}: {exc}") from None
    return ChannelMap(
        path=path,
        channels=channels,
        units=units,
        csv=_dialect(tables["csv"], bad),
        identity=_identity(tables["identity"], bad),
    )


def inbox_channel_map(inbox: Path, given: str | Path | None) -> ChannelMap | None:
    """The map for every recording of ``inbox``: ``given`` when given, else the inbox's own
    ``channels.toml`` when it has one, else None (vctlog's own names)."""
    if given is not None:
        return load_channel_map(given)
    own = Path(inbox) / INBOX_MAP
    return load_channel_map(own) if own.is_file() else None


def contract_values(
    name: str,
    values: np.ndarray,
    unit: str,
    file: Path,
    notes: list[str],
    label: str = "",
    units_stated: bool = True,
) -> np.ndarray:
    """The channel ``name``'s ``values``, stated in ``unit``, in vctlog's unit for it.

    ``label`` is the channel's name in the file, named in messages beside ``name``. No unit
    means vctlog's unit. But where the file states units (``units_stated``: MDF4, a CSV with a
    units row), a duty without one is a fraction only when it stays within 0–1, and refused
    otherwise (percent or fraction cannot be told). Raises BadRecording naming the channel and
    the unit when the unit is none or measures something else.
    """
    target = UNITS[name]
    unit = unit.strip()
    shown = name if not label or label == name else f"{name} ({label})"
    if not unit:
        if name in DUTY_CHANNELS and units_stated:
            finite = values[np.isfinite(values)]
            peak = float(finite.max()) if finite.size else 0.0
            if peak > 1.0:
                raise BadRecording(
                    file,
                    f"{shown} has no unit and reaches {peak:.6g}: percent or fraction? refusing "
                    "to guess (state it in the channel map's [units])",
                )
        # (no copy: a recording's columns are its largest arrays, and nothing writes into them)
        return np.asarray(values, dtype=np.float64)
    try:
        convert = conversion(unit, target)
    except UnitError as exc:
        wanted = "a fraction (duty)" if target == "1" else target
        reason = "is not a unit" if "is not a unit" in str(exc) else f"does not convert to {wanted}"
        raise BadRecording(
            file,
            f"{shown} has unit {unit!r}, which {reason} (state the right one in the channel "
            "map's [units])",
        ) from None
    if not convert.identity:
        notes.append(f"{shown} converted from {unit} to {'a fraction' if target == '1' else target}")
    return convert.apply(values)


def missing_channels_error(
    channel_map: ChannelMap, names: list[str], file: Path, found: tuple[FileChannel, ...]
) -> ChannelMapError:
    """The map's error for the channels ``names`` that ``file`` (holding ``found``) lacks."""
    parts = []
    for name in names:
        hint = _closest_hint(name, found)
        if channel_map.is_mapped(name):
            parts.append(f"{name} = {channel_map.pattern(name)!r} matches no channel{hint}")
        else:
            parts.append(f"{name} is not in [channels] and no channel has that name{hint}")
    return channel_map.error(f"for {file.name}: {'; '.join(parts)}")


def several_channels_error(
    channel_map: ChannelMap, name: str, file: Path, candidates: list[str]
) -> BadRecording:
    """The error for a name or glob that matches several channels (``candidates`` described):
    the map's when it maps ``name``, else the file's."""
    listed = ", ".join(candidates)
    if channel_map.is_mapped(name):
        return channel_map.error(
            f"{name} = {channel_map.pattern(name)!r} matches {len(candidates)} channels of "
            f"{file.name}: {listed}; it must match exactly one"
        )
    return BadRecording(file, f"{name} appears {len(candidates)} times: {listed}; expected one")


def same_channel_error(
    channel_map: ChannelMap, first: str, second: str, label: str, file: Path
) -> BadRecording:
    """The error for two of vctlog's channels found as the one channel ``label`` of ``file``."""
    reason = f"{first} and {second} both name the channel {label} of {file.name}"
    return channel_map.error(reason) if channel_map.path is not None else BadRecording(file, reason)


def foreign_channels_reason(missing: list[str], found: tuple[FileChannel, ...]) -> str:
    """Why a file whose channels are not vctlog's is refused: what it lacks, the closest names
    it has for each, and what it holds (at most 20 of them)."""
    parts = [f"{name}{_closest_hint(name, found)}" for name in missing]
    shown = ", ".join(str(c) for c in found[:20])
    more = f" and {len(found) - 20} more" if len(found) > 20 else ""
    return (
        f"not vctlog's channel names and no channel map (--channels MAP): missing "
        f"{'; '.join(parts)}; found {len(found)} channel(s): {shown}{more}"
    )


def _closest_hint(name: str, found: tuple[FileChannel, ...]) -> str:
    close = closest_channels(name, UNITS[name], found)
    return f" (closest: {', '.join(str(c) for c in close)})" if close else " (nothing alike)"


def _names(table: Mapping[str, Any], section: str, bad) -> tuple[tuple[str, str], ...]:
    pairs = []
    for name, value in table.items():
        if name not in MAPPABLE:
            raise bad(f"[{section}] {name}: not one of vctlog's channels ({', '.join(MAPPABLE)})")
        if not isinstance(value, str) or not value.strip():
            raise bad(f"[{section}] {name}: expected a non-empty string, got {value!r}")
        pairs.append((name, value.strip()))
    return tuple(sorted(pairs))


def _checked_keys(table: Mapping[str, Any], cls: type, section: str, bad) -> None:
    known = [f.name for f in fields(cls)]
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise bad(f"[{section}] unknown key(s) {', '.join(unknown)} (known: {', '.join(known)})")


def _dialect(table: Mapping[str, Any], bad) -> CsvDialect:
    _checked_keys(table, CsvDialect, "csv", bad)
    dialect = CsvDialect(**table)
    if not (isinstance(dialect.separator, str) and len(dialect.separator) == 1
            and dialect.separator not in "\r\n\""):
        raise bad(f"[csv] separator: expected one character, got {dialect.separator!r}")
    if dialect.decimal not in (".", ","):
        raise bad(f"[csv] decimal: expected \".\" or \",\", got {dialect.decimal!r}")
    if dialect.decimal == dialect.separator:
        raise bad(f"[csv] decimal and separator are both {dialect.separator!r}")
    if not isinstance(dialect.units_row, bool):
        raise bad(f"[csv] units_row: expected true or false, got {dialect.units_row!r}")
    try:
        codecs.lookup(dialect.encoding)
    except (LookupError, TypeError):
        raise bad(f"[csv] encoding: {dialect.encoding!r} is not a text encoding") from None
    return dialect


def _identity(table: Mapping[str, Any], bad) -> Identity:
    _checked_keys(table, Identity, "identity", bad)
    for key, value in table.items():
        if not isinstance(value, str) or not value:
            raise bad(f"[identity] {key}: expected a non-empty string, got {value!r}")
    for name in _ID_FIELDS:
        key = f"{name}_from_filename"
        rx = table.get(key)
        if rx is None:
            continue
        try:
            compiled = re.compile(rx)
        except re.error as exc:
            raise bad(f"[identity] {key}: bad regex {rx!r} ({exc})") from None
        if name not in compiled.groupindex:
            raise bad(f"[identity] {key}: the regex {rx!r} has no group (?P<{name}>…)")
    return Identity(**table)
