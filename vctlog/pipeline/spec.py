"""The pipeline file (TOML) → a typed :class:`PipelineSpec`.

A pipeline file names the stages to run and their settings::

    [pipeline]
    name = "nightly"
    stages = ["ingest", "identify", "drift", "replay", "rerun", "report"]

    [stages.velocity]        # one table per settings section; omitted keys keep their defaults
    model = "cv"

Each ``[stages.<section>]`` table becomes the frozen settings dataclass of that section (see
:data:`vctlog.pipeline.stages.SECTIONS`): keys are the dataclass's fields, TOML arrays become
tuples, tables become nested settings (or ``(name, value)`` pairs for pair-tuple fields).
Anything unknown or out of range is a :class:`~vctlog.errors.UsageError` naming the file and the
key, so that a typo never silently runs with a default: every number must be finite (TOML has
``inf`` and ``nan``), and the settings in :data:`BOUNDS` within their bounds.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vctlog.errors import UsageError
from vctlog.model import T_CTRL
from vctlog.pipeline.stages import SECTIONS, STAGES
from vctlog.resources import resource_dir

NIGHTLY = "nightly.toml"
"""The shipped pipeline that ``vctlog nightly`` runs unless ``--pipeline`` names another."""


@dataclass(frozen=True)
class PipelineSpec:
    """A parsed pipeline: the stages to run (in dependency order) and every section's settings."""

    path: Path
    name: str
    stages: tuple[str, ...]
    settings: dict[str, Any]
    """Section name → its frozen settings object (defaults for sections the file leaves out);
    a plain dict so that the spec pickles (it travels to worker processes and Dask workers)."""

    def section(self, name: str) -> Any:
        return self.settings[name]

    def has(self, stage: str) -> bool:
        return stage in self.stages


@dataclass(frozen=True)
class Bounds:
    """The values a number setting may take: ``low`` … ``high`` (None: unbounded), each end
    included unless ``open_low`` / ``open_high``."""

    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False

    def __contains__(self, value: float) -> bool:
        return ((self.low is None or value > self.low or (value == self.low and not self.open_low))
                and (self.high is None or value < self.high or (value == self.high and not self.open_high)))

    def __str__(self) -> str:
        ends = []
        if self.low is not None:
            ends.append(f"{'>' if self.open_low else '≥'} {self.low:g}")
        if self.high is not None:
            ends.append(f"{'<' if self.open_high else '≤'} {self.high:g}")
        return " and ".join(ends)


POSITIVE = Bounds(0.0, open_low=True)
NON_NEGATIVE = Bounds(0.0)
FRACTION = Bounds(0.0, 1.0, open_low=True, open_high=True)
SHARE = Bounds(0.0, 1.0)
AT_LEAST_ONE = Bounds(1)
WINDOW = Bounds(T_CTRL, 1e6)
"""A window or a hop: at least one control period (a shorter one rounds to no samples, and a
hop of none would fit a window at every sample), at most ~11 days."""

BOUNDS: dict[str, Bounds] = {
    "ValidationSettings.max_dropout_s": POSITIVE,
    "ValidationSettings.crank_step_deg": POSITIVE,
    "ValidationSettings.crank_step_tolerance_deg": NON_NEGATIVE,
    "ValidationSettings.event_timing_factor": Bounds(1.0),
    "KalmanSettings.sensor_std_deg": POSITIVE,
    "KalmanSettings.quant_deg": NON_NEGATIVE,
    "KalmanSettings.process_noise": POSITIVE,
    "KalmanSettings.gap_s": POSITIVE,
    "KalmanSettings.stop_min_events": AT_LEAST_ONE,
    "IdentifySettings.window_s": WINDOW,
    "IdentifySettings.hop_s": WINDOW,
    "IdentifySettings.train_fraction": FRACTION,
    "IdentifySettings.delay_search": NON_NEGATIVE,
    "IdentifySettings.max_delay_steps": NON_NEGATIVE,
    "IdentifySettings.null_halfwidth": POSITIVE,
    "IdentifySettings.stop_tolerance_deg": NON_NEGATIVE,
    "IdentifySettings.stop_release_s": NON_NEGATIVE,
    "IdentifySettings.min_usable_fraction": SHARE,
    "IdentifySettings.min_reference_span_deg": NON_NEGATIVE,
    "IdentifySettings.min_velocity_snr": NON_NEGATIVE,
    "IdentifySettings.min_branch_fraction": SHARE,
    "IdentifySettings.limit_evidence": NON_NEGATIVE,
    "IdentifySettings.readings_max_loss_pct": NON_NEGATIVE,
    "IdentifySettings.reading_segment_s": POSITIVE,
    "IdentifySettings.min_fitted_readings": AT_LEAST_ONE,
    "IdentifySettings.hac_lag_s": NON_NEGATIVE,
    "IdentifySettings.projection_order": AT_LEAST_ONE,
    "IdentifySettings.max_speed_ratio": Bounds(1.0, open_low=True),
    "DriftSettings.baseline_windows": AT_LEAST_ONE,
    "DriftSettings.ewma_lambda": Bounds(0.0, 1.0, open_low=True),  # the EWMA's weight of the newest window
    "DriftSettings.limit": POSITIVE,
    "DriftSettings.relative_floor": NON_NEGATIVE,
    "ReplaySettings.applications": AT_LEAST_ONE,
    "ReplaySettings.hold_s": POSITIVE,
    "ReplaySettings.lead_s": NON_NEGATIVE,
    "ReplaySettings.travel_deg": POSITIVE,
    "ReplaySettings.rpm": POSITIVE,
    "ReplaySettings.bench_kp": NON_NEGATIVE,
    "ReplaySettings.bench_ki": NON_NEGATIVE,
    "ReplaySettings.bench_aw": NON_NEGATIVE,
    "SensorSpec.noise_deg": NON_NEGATIVE,
    "SensorSpec.quant_deg": NON_NEGATIVE,
    "TuningSettings.u_op": FRACTION,
    "TuningSettings.tau_max_rad_s": POSITIVE,
    "TuningSettings.pid_integral_ratio": Bounds(1.0, open_low=True),
    "TuningSettings.nli_integral_ratio": Bounds(1.0, open_low=True),
    "TuningSettings.reading_period_s": NON_NEGATIVE,
    "TuningSettings.aw_tracking_ratio": POSITIVE,
    "TuningSettings.aw_gain": POSITIVE,
    "TuningSettings.T": POSITIVE,
    "LogSettings.train_fraction": FRACTION,
    "LogSettings.map_points": Bounds(2),
    "LogSettings.band_sigmas": POSITIVE,
    "LogSettings.window_plot_points": Bounds(4),
    "ReportSettings.band_sigma": POSITIVE,
}
"""Bounds of number settings, by ``<settings class>.<field>``: outside them a setting does not
mean anything (a negative dropout limit, an EWMA weight of 2, a hop of zero)."""


def checked_setting(cls: type, name: str, value: Any, where: str) -> Any:
    """``value`` for the field ``name`` of the settings class ``cls``, typed and within its
    :data:`BOUNDS`, else UsageError (``where`` names the setting in the message)."""
    value = coerce(typing.get_type_hints(cls)[name], value, where)
    bounds = BOUNDS.get(f"{cls.__name__}.{name}")
    if bounds is not None and value is not None and value not in bounds:
        raise UsageError(f"{where}: must be {bounds}, got {value!r}")
    return value


def default_pipeline() -> Path:
    """The shipped ``pipelines/nightly.toml``."""
    return resource_dir("pipelines") / NIGHTLY


def load_pipeline(path: str | Path | None = None) -> PipelineSpec:
    """Read and check the pipeline file ``path`` (the shipped nightly pipeline when None)."""
    path = default_pipeline() if path is None else Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UsageError(f"{path}: pipeline file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read the pipeline file ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: not valid TOML ({exc})") from None
    return parse_pipeline(doc, path)


def parse_pipeline(doc: Mapping[str, Any], path: Path) -> PipelineSpec:
    """The spec that the parsed TOML document ``doc`` (read from ``path``) describes."""
    unknown = set(doc) - {"pipeline", "stages"}
    if unknown:
        raise UsageError(f"{path}: unknown table(s) {_names(unknown)} (expected [pipeline] and [stages.*])")
    head = _table(doc.get("pipeline"), f"{path}: [pipeline]")
    extra = set(head) - {"name", "stages"}
    if extra:
        raise UsageError(f"{path}: [pipeline] has unknown key(s) {_names(extra)}")
    stages = head.get("stages")
    if not isinstance(stages, list) or not stages or not all(isinstance(s, str) for s in stages):
        raise UsageError(f"{path}: [pipeline] stages must be a non-empty list of stage names")
    _check_stages(tuple(stages), path)
    name = head.get("name", path.stem)
    if not isinstance(name, str):
        raise UsageError(f"{path}: [pipeline] name must be a string")

    tables = _table(doc.get("stages", {}), f"{path}: [stages]")
    unknown = set(tables) - set(SECTIONS)
    if unknown:
        raise UsageError(f"{path}: unknown settings section(s) {_names('stages.' + u for u in unknown)} "
                         f"(known: {_names(SECTIONS)})")
    settings: dict[str, Any] = {}
    for section in SECTIONS:
        where = f"{path}: [stages.{section}]"
        table = _table(tables.get(section, {}), where)
        settings[section] = build_settings(SECTIONS[section], table, where)
    return PipelineSpec(path=path, name=name, stages=tuple(stages), settings=settings)


def _check_stages(stages: tuple[str, ...], path: Path) -> None:
    seen: set[str] = set()
    for stage in stages:
        if stage not in STAGES:
            owner = next((s.name for s in STAGES.values() if stage in s.sections), None)
            if owner:
                raise UsageError(f"{path}: {stage!r} is not a stage but the settings of stage "
                                 f"{owner!r}: set them in [stages.{stage}]")
            raise UsageError(f"{path}: unknown stage {stage!r} (known: {_names(STAGES)})")
        if stage in seen:
            raise UsageError(f"{path}: stage {stage!r} is listed twice")
        missing = [n for n in STAGES[stage].needs if n not in seen]
        if missing:
            raise UsageError(f"{path}: stage {stage!r} needs {_names(missing)} listed before it")
        seen.add(stage)


def build_settings(cls: type, table: Mapping[str, Any], where: str) -> Any:
    """An instance of the frozen dataclass ``cls`` from the TOML table ``table``.

    A class may define ``from_table(table, build, where)`` to lay its table out differently
    (``build`` is this function, for its nested parts).
    """
    if hasattr(cls, "from_table"):
        return _constructed(lambda: cls.from_table(table, build_settings, where), where)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = set(table) - set(fields)
    if unknown:
        raise UsageError(f"{where}: unknown setting(s) {_names(unknown)} (known: {_names(fields)})")
    kwargs = {k: checked_setting(cls, k, v, f"{where} {k}") for k, v in table.items()}
    return _constructed(lambda: cls(**kwargs), where)


def _constructed(make, where: str) -> Any:
    try:
        return make()
    except UsageError as exc:
        raise UsageError(f"{where}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{where}: {exc}") from None


def coerce(tp: Any, value: Any, where: str) -> Any:
    """``value`` (as TOML gives it) as the annotated type ``tp``, or UsageError."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        arms = [a for a in typing.get_args(tp) if a is not type(None)]
        errors = []
        for arm in arms:
            try:
                return coerce(arm, value, where)
            except UsageError as exc:
                errors.append(str(exc))
        raise UsageError(errors[0] if len(errors) == 1 else f"{where}: {value!r} fits none of {tp}")
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise UsageError(f"{where}: must be one of {', '.join(map(repr, allowed))}, not {value!r}")
        return value
    if origin is tuple:
        return _coerce_tuple(typing.get_args(tp), value, where)
    if dataclasses.is_dataclass(tp):
        return build_settings(tp, _table(value, where), where)
    if tp is bool:
        if not isinstance(value, bool):
            raise UsageError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UsageError(f"{where}: expected a whole number, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise UsageError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise UsageError(f"{where}: expected a string, got {value!r}")
        return value
    raise UsageError(f"{where}: settings of type {tp} cannot be given in a pipeline file")


def _coerce_tuple(args: tuple[Any, ...], value: Any, where: str) -> tuple:
    pair_table = len(args) == 2 and args[1] is Ellipsis and typing.get_origin(args[0]) is tuple
    if isinstance(value, dict) and pair_table:
        # ``name = value`` tables stand for tuples of (name, value) pairs, e.g. per-parameter floors.
        value = list(value.items())
    if not isinstance(value, (list, tuple)):
        raise UsageError(f"{where}: expected an array, got {value!r}")
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(coerce(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise UsageError(f"{where}: expected {len(args)} values, got {len(value)}")
    return tuple(coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))


def _table(value: Any, where: str) -> Mapping[str, Any]:
    if value is None:
        raise UsageError(f"{where} is missing")
    if not isinstance(value, dict):
        raise UsageError(f"{where} must be a table")
    return value


def _names(items) -> str:
    return ", ".join(sorted(str(i) for i in items))
