"""Channel names as bench files spell them: patterns, device suffixes, the closest names.

A channel map names a channel exactly or by a glob (``*`` any text, ``?`` one character,
``[abc]`` one of a set; case matters). Measurement tools append the device a channel came from
(INCA ``CamPhaseIn\\ETK:1``, ``nEng\\CCP:1``; others ``Duty::Device``): a name or glob matches a
channel with or without such a suffix, so ``CamPhaseIn`` finds ``CamPhaseIn\\ETK:1``.
"""

from __future__ import annotations

import difflib
import fnmatch
import re
from collections.abc import Iterable
from dataclasses import dataclass

from vctlog.recording.units import UnitError, conversion

DEVICE_SUFFIX = r"(?:\\[^\\]+|::[^:]+)"
"""A device suffix: ``\\`` and a device (``\\ETK:1``), or ``::`` and a device (``::XCP``)."""


def name_regex(glob: str) -> str:
    """A regular expression (for ``re.search``, anchored) matching the channel names ``glob``
    names, with or without a device suffix."""
    body = fnmatch.translate(glob)
    body = body.removeprefix("(?s:").removesuffix(r")\Z")
    return rf"^(?s:{body}){DEVICE_SUFFIX}?\Z"


def is_glob(pattern: str) -> bool:
    """Whether ``pattern`` holds glob characters (else it is an exact name)."""
    return any(c in pattern for c in "*?[")


def matching_names(names: Iterable[str], glob: str) -> list[str]:
    """Those of ``names`` that ``glob`` matches (see :func:`name_regex`), in their order."""
    rx = re.compile(name_regex(glob))
    return [n for n in names if rx.search(n)]


def base_name(name: str) -> str:
    """``name`` without its device suffix (``CamPhaseIn\\ETK:1`` → ``CamPhaseIn``)."""
    return re.sub(DEVICE_SUFFIX + r"\Z", "", name)


@dataclass(frozen=True)
class FileChannel:
    """A channel as a file holds it: its name and the unit it states ("" for none)."""

    name: str
    unit: str = ""

    def __str__(self) -> str:
        return f"{self.name} [{self.unit}]" if self.unit else self.name


def closest_channels(wanted: str, unit: str, found: Iterable[FileChannel], n: int = 3) -> list[FileChannel]:
    """Up to ``n`` of ``found`` most like the channel ``wanted`` measured in ``unit``, best first.

    The score is difflib's similarity of the lower-case names without device suffixes (0–1)
    plus a half for a unit that converts to ``unit`` (a quarter for no unit stated); channels
    scoring below a half are left out, so a name alike in neither name nor unit is never offered.
    """
    scored = []
    for channel in found:
        similarity = difflib.SequenceMatcher(None, wanted.lower(), base_name(channel.name).lower()).ratio()
        score = similarity + 0.5 * _unit_fits(channel.unit, unit)
        if score >= 0.5:
            scored.append((score, channel))
    scored.sort(key=lambda s: -s[0])
    return [channel for _, channel in scored[:n]]


def _unit_fits(stated: str, unit: str) -> float:
    """1 when ``stated`` converts to ``unit``, 0.5 when no unit is stated, else 0."""
    if not stated.strip():
        return 0.5
    try:
        conversion(stated, unit)
    except UnitError:
        return 0.0
    return 1.0
