"""Units as bench files state them, converted into the units vctlog works in, through pint.

vctlog's channels are in ``s``, ``deg`` (crank degrees), ``rpm``, ``kPa``, ``degC`` and, for
duty, a fraction (``1``). A file may state any unit pint knows that measures the same quantity
(``ms``, ``µs``; ``rad``; ``hPa``, ``bar``, ``mbar``, ``Pa``, ``psi``; ``K``, ``degF``;
``percent``), plus the spellings test cells use that pint does not know: ``°CA``, ``degCA``,
``°KW``, ``Grad KW`` (crank degrees; a bare ``kW`` stays kilowatts), ``U/min`` (revolutions
per minute), ``-`` (a plain number), ``pct``, ``°C``, ``deg C``. An engine speed stated as a
bare rate (``1/min``, ``min^-1``, ``1/s``, ``Hz``) counts revolutions, as it does on every
bench (pint alone would read ``1/min`` as radians per minute).

Angles are a quantity of their own here: pint counts radians as plain numbers, which would let
a duty in ``°`` pass as a fraction, so a unit is an angle when its root units hold a radian,
and angles convert only into angles.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pint

CONTRACT_UNITS = ("s", "deg", "rpm", "kPa", "degC", "1")
"""The units vctlog's channels are in (duty: ``1``, a fraction)."""

BENCH_SPELLINGS = {
    "°ca": "degree",
    "degca": "degree",
    "deg ca": "degree",
    "grad kw": "degree",
    "°kw": "degree",
    "u/min": "revolution / minute",
    "-": "dimensionless",
    "pct": "percent",
    "fraction": "dimensionless",
    "frac": "dimensionless",
    "°c": "degree_Celsius",
    "deg c": "degree_Celsius",
    "c": "degree_Celsius",
    "sec": "second",
    "usec": "microsecond",
    "msec": "millisecond",
}
"""Unit texts (compared case-insensitively) that pint does not read as bench files mean them."""


class UnitError(ValueError):
    """A unit text that is no unit, or that does not measure the quantity wanted."""


@dataclass(frozen=True)
class Conversion:
    """How values stated in one unit become values in another (pint does the arithmetic)."""

    source: str
    """The unit text as the file (or the channel map) states it."""
    target: str
    from_unit: pint.Unit | None = None
    """None (and ``to_unit`` None): the text is the target's own, nothing to convert."""
    to_unit: pint.Unit | None = None

    @property
    def identity(self) -> bool:
        return self.from_unit == self.to_unit

    def apply(self, values: np.ndarray) -> np.ndarray:
        """``values`` in the target unit (a new float64 array)."""
        values = np.array(values, dtype=np.float64)
        if self.identity:
            return values
        return registry().Quantity(values, self.from_unit).to(self.to_unit).magnitude


@cache
def registry() -> pint.UnitRegistry:
    """The one pint registry (building one takes a while, so it is built once, on first use)."""
    # imported here: pint takes longer to import (~0.6 s) than the rest of a worker's start-up,
    # and files in vctlog's own units never need it
    import pint

    return pint.UnitRegistry()


def parsed_unit(text: str) -> pint.Unit:
    """The pint unit ``text`` names, bench spellings included; an empty text is a plain number.

    Raises UnitError for a text that names no unit.
    """
    spelled = BENCH_SPELLINGS.get(text.strip().lower(), text.strip())
    ureg = registry()
    try:
        return ureg.parse_units(spelled or "dimensionless")
    except (_pint_error(), ValueError, TypeError, AttributeError, AssertionError):
        # pint's parser rejects malformed texts with whatever its tokenizer meets
        raise UnitError(f"{text!r} is not a unit") from None


def is_angle(unit: pint.Unit) -> bool:
    """Whether ``unit`` measures an angle (or an angular rate): its root units hold a radian."""
    root = registry().Quantity(1.0, unit).to_root_units()
    return any(name == "radian" for name, _ in root.unit_items())


def conversion(text: str, target: str) -> Conversion:
    """The conversion of values stated in the unit ``text`` into ``target`` (one of
    :data:`CONTRACT_UNITS`, or any pint unit).

    Raises UnitError when ``text`` is no unit or measures another quantity than ``target``.
    """
    if text.strip() == target:
        return Conversion(source=text, target=target)
    ureg = registry()
    source, wanted = parsed_unit(text), parsed_unit(target)
    try:
        if (wanted == ureg.revolutions_per_minute and source.dimensionality == wanted.dimensionality
                and not is_angle(source)):
            source = source * ureg.revolution  # a bare rate of an engine speed counts revolutions
        fits = is_angle(source) == is_angle(wanted)
        if fits:
            ureg.Quantity(1.0, source).to(wanted)
    except (_pint_error(), ValueError, TypeError):
        fits = False  # pint refuses e.g. offset units in products: no conversion either
    if not fits:
        raise UnitError(f"{text!r} does not convert to {target}")
    return Conversion(source=text, target=target, from_unit=source, to_unit=wanted)


def converted(values: np.ndarray, text: str, target: str) -> np.ndarray:
    """``values`` stated in ``text`` as values in ``target`` (see :func:`conversion`)."""
    return conversion(text, target).apply(values)


def _pint_error() -> type[Exception]:
    import pint

    return pint.errors.PintError
