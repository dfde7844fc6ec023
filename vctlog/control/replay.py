"""Replays: the tuned controllers on the identified models and on the physical simulator.

A replay runs a controller in the bench's own loop (:func:`vctlog.sim.bench.run_loop`): every
10 ms it reads the latest crank-event reading (one per 180° of crank at the replay's engine
speed, with the bench's sensor noise and quantisation unless the settings turn them off) and
its duty reaches the valve after the plant's transport delay. The plant is either an identified
model with end stops at 0 and the travel (:class:`ModelPlant`, the simplified model (7)–(8)
sampled as the fits table means it, :mod:`vctlog.control.model_loop`) or the physical phaser
(1)–(6) at constant conditions (:class:`PhysicsPlant`). On a model, vctlog's own controllers
run the loop compiled (:mod:`vctlog.control.model_loop`, the same numbers): replays of every
window of a night's recordings are most of the nightly work.

Steps (paper §4): for each size, the reference alternates between ``centre ∓ size/2`` every
``hold_s``, ``applications`` times up and as many down, after a lead-in at the lower level. The
true positions after the up steps are averaged, and those after the down steps, and each
average is scored (:func:`vctlog.control.stepinfo.step_metrics`) against the commanded step:
one :class:`StepResponse` per signed step.

Closed-loop validation: the bench's PI replayed on a window's model with the window's recorded
reference, the model's own position fed back every tick (no sensor: the replay is
deterministic), scored by the NRMSE fit of the replayed position to the recorded position
estimate (``position_deg``) over the window's valid ticks.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, fields
from functools import lru_cache
from pathlib import Path
from typing import IO, Protocol

import numpy as np
import polars as pl
import pyarrow as pa

from vctlog.channels import window_slicer
from vctlog.control.margins import Margins
from vctlog.control.model_loop import ModelPhaser, bench_law, loop_law, model_loop
from vctlog.control.pid import PIDGains
from vctlog.control.settings import ReplaySettings
from vctlog.control.stepinfo import StepMetrics, step_metrics
from vctlog.control.tuning import (
    CONTROLLERS,
    TunedController,
    analyse,
    tune,
)
from vctlog.errors import UsageError
from vctlog.identify.scores import nrmse_fit_pct
from vctlog.identify.status import FitStatus
from vctlog.model import MAP_PARAMETERS, PARAMETERS, ActuatorModel, StaticMap
from vctlog.sim.bench import (
    TICK_S,
    Controller,
    LoopRecord,
    PhysicalPlant,
    Plant,
    SensorSpec,
    run_loop,
)
from vctlog.sim.engine import EngineProfile, engine_profile
from vctlog.sim.physics import PhaserParams
from vctlog.sim.scenario import PHASERS

WINDOW_KEYS = ("recording", "engine_id", "actuator", "t_start_s", "t_end_s")
"""The fits table's keys of a window, carried into every replay row."""


class PlantSpec(Protocol):
    """What a replay runs against: built fresh for each run on its engine profile."""

    kind: str
    """``model`` or ``physics`` (the replay table's ``plant``)."""
    travel_deg: float
    oil_temp_c: float

    def build(self, profile: EngineProfile, y0: float) -> Plant: ...


@dataclass(frozen=True)
class ModelPlant:
    """An identified model with end stops at 0 and ``travel_deg`` (deg)."""

    model: ActuatorModel
    travel_deg: float = 60.0
    oil_temp_c: float = 90.0
    """Only sets the engine profile's oil temperature; the model does not depend on it."""
    kind: str = "model"

    def build(self, profile: EngineProfile, y0: float) -> ModelPhaser:
        return ModelPhaser(self.model, self.travel_deg, profile, y0)


@dataclass(frozen=True)
class PhysicsPlant:
    """The physical phaser ``params`` at a constant oil temperature (°C; ±0.5 °C soak wander)."""

    params: PhaserParams
    oil_temp_c: float = 90.0
    kind: str = "physics"

    @property
    def travel_deg(self) -> float:
        return self.params.travel_deg

    def build(self, profile: EngineProfile, y0: float) -> PhysicalPlant:
        return PhysicalPlant(self.params, profile, y0)


@dataclass(frozen=True)
class StepResponse:
    """The averaged response to one signed step: times (s) from the step, the reference and
    position (deg) and the controller's duty (0–1) at those times."""

    step_deg: float
    start_deg: float
    t_s: np.ndarray
    position_deg: np.ndarray
    metrics: StepMetrics
    reference_deg: np.ndarray
    duty: np.ndarray


@dataclass(frozen=True)
class StepSchedule:
    """A step test's reference (deg, one value per tick) and where its steps are."""

    reference_deg: np.ndarray
    step_ticks: np.ndarray
    step_deg: np.ndarray
    hold_ticks: int


def step_schedule(size_deg: float, centre_deg: float, settings: ReplaySettings) -> StepSchedule:
    """Alternating steps of ``size_deg`` around ``centre_deg``: lead-in low, then up, down, …"""
    hold = round(settings.hold_s / TICK_S)
    lead = round(settings.lead_s / TICK_S)
    lo, hi = centre_deg - 0.5 * size_deg, centre_deg + 0.5 * size_deg
    n_steps = 2 * settings.applications
    levels = np.where(np.arange(n_steps) % 2 == 0, hi, lo)
    ref = np.concatenate((np.full(lead, lo), np.repeat(levels, hold)))
    ticks = lead + hold * np.arange(n_steps)
    steps = np.where(np.arange(n_steps) % 2 == 0, size_deg, -size_deg)
    return StepSchedule(ref, ticks, steps, hold)


@dataclass(frozen=True)
class CrankSampling:
    """A replay's engine: its ``profile``, the crank events' times ``event_t`` (s) and the
    sensor's standard-normal ``noise`` at each event (arrays read-only: shared by replays)."""

    profile: EngineProfile
    event_t: np.ndarray
    noise: np.ndarray


@lru_cache(maxsize=16)
def crank_sampling(n_ticks: int, rpm: float, oil_temp_c: float, seed: int) -> CrankSampling:
    """The engine of a replay of ``n_ticks`` at ``rpm`` and ``oil_temp_c`` (°C), drawn from
    ``seed``: the same for every replay of that length, so drawn once."""
    rng = np.random.default_rng(seed)
    profile = engine_profile(n_ticks * TICK_S, dt=TICK_S, rng=rng, rpm=rpm, oil_temp_c=oil_temp_c)
    events, _ = profile.crank_events()
    noise = rng.standard_normal(len(events))
    for a in (*(getattr(profile, f.name) for f in fields(profile)), events, noise):
        a.flags.writeable = False
    return CrankSampling(profile, events, noise)


def run_replay(plant: PlantSpec, controller: Controller, reference_deg: np.ndarray, *, duty0: float,
               settings: ReplaySettings) -> LoopRecord:
    """Run ``controller`` (reset to ``duty0``) on a fresh ``plant`` resting at the first
    reference, against ``reference_deg`` (one value per tick), crank-sampled at
    ``settings.rpm`` with the settings' sensor. Compiled (:mod:`vctlog.control.model_loop`)
    when the plant is a model and the controller one of vctlog's."""
    engine = crank_sampling(len(reference_deg), float(settings.rpm), float(plant.oil_temp_c), settings.seed)
    built = plant.build(engine.profile, float(reference_deg[0]))
    law = loop_law(controller, duty0)
    if law is not None and isinstance(built, ModelPhaser):
        return model_loop(built, law, reference_deg, engine.profile, engine.event_t, settings.sensor,
                          engine.noise, duty0=duty0)
    return run_loop(built, controller, reference_deg, engine.profile, engine.event_t, settings.sensor,
                    engine.noise, duty0=duty0)


def replay_steps(make_controller: Callable[[], Controller], plant: PlantSpec, *, duty0: float,
                 settings: ReplaySettings = ReplaySettings()) -> tuple[StepResponse, ...]:
    """The averaged step responses (+size and −size for each of the settings' sizes) of a
    fresh controller from ``make_controller`` on ``plant``, resting at ``duty0`` at the start."""
    out: list[StepResponse] = []
    centre = settings.centre(plant.travel_deg)
    for size in settings.steps_deg:
        sched = step_schedule(size, centre, settings)
        rec = run_replay(plant, make_controller(), sched.reference_deg, duty0=duty0, settings=settings)
        t = np.arange(sched.hold_ticks) * TICK_S
        for sign in (1.0, -1.0):
            starts = sched.step_ticks[np.sign(sched.step_deg) == sign]
            held = [slice(k, k + sched.hold_ticks) for k in starts]
            y = np.mean([rec.position_deg[h] for h in held], axis=0)
            duty = np.mean([rec.duty[h] for h in held], axis=0)
            y_start = float(sched.reference_deg[starts[0] - 1])
            step = sign * size
            out.append(StepResponse(step, y_start, t, y, step_metrics(t, y, y_start=y_start, step_deg=step),
                                    reference_deg=sched.reference_deg[held[0]], duty=duty))
    return tuple(out)


@dataclass(frozen=True)
class ClosedLoopFit:
    """The bench PI replayed on a model against a window's record: ``fit_pct`` (NRMSE, %) of
    ``replayed_deg`` to ``measured_deg`` over ``valid`` ticks; ``reference_deg`` the recorded
    reference it followed (gaps filled), ``duty`` the replayed PI's (0–1)."""

    fit_pct: float
    t_s: np.ndarray
    measured_deg: np.ndarray
    replayed_deg: np.ndarray
    valid: np.ndarray
    reference_deg: np.ndarray
    duty: np.ndarray


def closed_loop_fit(model: ActuatorModel, frame: pl.DataFrame, *,
                    settings: ReplaySettings = ReplaySettings()) -> ClosedLoopFit:
    """Closed-loop validation of ``model`` on one window of an actuator's 10 ms channels
    (columns ``t_s``, ``position_deg``, ``reference_deg``, ``duty``, ``valid``): the bench PI
    with the settings' gains, the recorded reference, the model's own position fed back. The
    model starts at rest at the first valid position, the valve having held the first logged
    duty, the PI's integrator at that duty less its proportional part."""
    if frame.height < 2:
        raise ValueError("closed-loop validation needs a window of at least two ticks")
    cols = frame.select(
        pl.col("t_s").cast(pl.Float64),
        *(pl.col(c).cast(pl.Float64).fill_nan(None).forward_fill().backward_fill() for c in ("reference_deg", "duty")),
        pl.col("position_deg").cast(pl.Float64).fill_null(np.nan),
        pl.col("valid").fill_null(False),
    )
    t, ref, duty, meas, valid = (cols[c].to_numpy() for c in ("t_s", "reference_deg", "duty", "position_deg", "valid"))
    valid = valid & np.isfinite(meas)
    if not valid.any() or not np.all(np.isfinite(ref)) or not np.all(np.isfinite(duty)):
        raise ValueError("closed-loop validation needs a reference, a duty and valid positions")
    y0 = float(meas[np.flatnonzero(valid)[0]])
    zeros = np.zeros_like(t)  # the model plant reads the ticks only
    profile = EngineProfile(t_s=t - t[0], rpm=zeros, crank_deg=zeros, oil_temp_c=zeros, coil_temp_c=zeros,
                            map_kpa=zeros)
    plant = ModelPhaser(model, settings.travel_deg, profile, y0)
    # A reading at every tick after the first: the PI sees the model's position of its tick.
    events = profile.t_s[1:]
    # Picked up mid-record: the integrator that, with the first tick's error, gives the first
    # tick's logged duty, whatever the valve held before the window.
    pi = bench_law(settings.bench_kp, settings.bench_ki, settings.bench_aw, TICK_S,
                   float(duty[0]) - settings.bench_kp * (float(ref[0]) - y0))
    rec = model_loop(plant, pi, ref, profile, events, SensorSpec(noise_deg=0.0, quant_deg=1e-9),
                     np.zeros(len(events)), duty0=float(duty[0]))
    fit = nrmse_fit_pct(meas[valid], rec.position_deg[valid])
    return ClosedLoopFit(fit, t, meas, rec.position_deg, valid, reference_deg=ref, duty=rec.duty)


# -- the replay table ---------------------------------------------------------------------------

@dataclass(frozen=True)
class FittedWindow:
    """One ``ok`` row of the fits table: its keys, mean oil temperature and model."""

    keys: tuple
    oil_temp_c: float
    model: ActuatorModel

    @property
    def actuator(self) -> str:
        return self.keys[WINDOW_KEYS.index("actuator")]

    @property
    def t_start_s(self) -> float:
        return self.keys[WINDOW_KEYS.index("t_start_s")]

    @property
    def t_end_s(self) -> float:
        return self.keys[WINDOW_KEYS.index("t_end_s")]


def fitted_windows(fits: pl.DataFrame, T: float = TICK_S) -> list[FittedWindow]:
    """The windows of a fits table whose status is ``ok``, with their models."""
    missing = [c for c in (*WINDOW_KEYS, *PARAMETERS, "status") if c not in fits.columns]
    if missing:
        raise UsageError(f"fits table lacks column(s) {', '.join(missing)}")
    out = []
    for row in fits.filter(pl.col("status") == FitStatus.OK).iter_rows(named=True):
        f = StaticMap(*(row[p] for p in MAP_PARAMETERS))
        model = ActuatorModel(f, M=row["M"], td_steps=round(row["td_s"] / T), T=T)
        oil = row.get("oil_temp_c")
        out.append(FittedWindow(tuple(row[k] for k in WINDOW_KEYS),
                                float("nan") if oil is None else float(oil), model))
    return out


def _margin_columns(m: Margins, suffix: str = "") -> dict:
    return {
        f"gm{suffix}_db": m.gm_db, f"pm{suffix}_deg": m.pm_deg,
        f"wc{suffix}_rad_s": m.wgc_rad_s, f"wpc{suffix}_rad_s": m.wpc_rad_s,
    }


def _design_columns(design: TunedController) -> dict:
    g = design.gains
    return {
        "kp": g.kp, "ki": g.ki, "kd": g.kd, "tau": g.tau, "aw_gain": g.aw_gain,
        "u_op": design.u_op, "plant_gain": design.plant.gain,
        **_margin_columns(design.margins), **_margin_columns(design.margins_pade, "_pade"),
        **_margin_columns(design.margins_sampled, "_sampled"),
    }


def _step_columns(r: StepResponse | None) -> dict:
    m = r.metrics if r is not None else None
    return {
        "step_deg": None if m is None else m.step_deg,
        "overshoot_pct": None if m is None else m.overshoot_pct,
        "settling_s": None if m is None else m.settling_s,
        "settling_1deg_s": None if m is None else m.settling_1deg_s,
        "rise_s": None if m is None else m.rise_s,
    }


def _tuned_on(window: FittedWindow) -> dict:
    return {"tuned_on_recording": window.keys[WINDOW_KEYS.index("recording")],
            "tuned_on_t_start_s": window.t_start_s, "tuned_on_t_end_s": window.t_end_s}


def design_rows(window: FittedWindow, design: TunedController, plant: PlantSpec,
                settings: ReplaySettings, tuned_on: FittedWindow | None = None,
                responses: Sequence[StepResponse] | None = None) -> list[dict]:
    """Replay-table rows of ``design``'s step replays on ``plant``, keyed by ``window`` (the
    plant's window) and ``tuned_on`` (the design's window; the same when None); the replays
    are run unless their ``responses`` are given."""
    src = tuned_on or window
    base = {
        **dict(zip(WINDOW_KEYS, window.keys)), "controller": design.controller, "plant": plant.kind,
        **_design_columns(design), "fit_closed_loop_pct": None,
        **_tuned_on(src),
    }
    if responses is None:
        responses = replay_steps(design.build, plant, duty0=design.model.f.u0, settings=settings)
    return [{**base, **_step_columns(r)} for r in responses]


def bench_row(window: FittedWindow, frame: pl.DataFrame, settings: ReplaySettings,
              fit: ClosedLoopFit | None = None) -> dict:
    """The closed-loop validation row (``bench_pi``) of a window, from its slice of channels
    (or the validation's ``fit`` when given), with the bench PI's margins on the window's model
    linearised as for the linear PID (no derivative: ``kd`` 0, ``tau`` null)."""
    gains = PIDGains(settings.bench_kp, settings.bench_ki, 0.0, 1.0 / TICK_S, settings.bench_aw)
    design = analyse("pid", window.model, gains, settings.loop_tuning)
    if fit is None:
        fit = closed_loop_fit(window.model, frame, settings=settings)
    return {
        **dict(zip(WINDOW_KEYS, window.keys)), "controller": "bench_pi", "plant": "model",
        **_design_columns(design), "tau": None, "fit_closed_loop_pct": fit.fit_pct,
        **_tuned_on(window), **_step_columns(None),
    }


def tune_window(window: FittedWindow, settings: ReplaySettings,
                fixed: Mapping[str, PIDGains] | None = None) -> list[TunedController]:
    """Both designs on a window's model: tuned, or analysed with the ``fixed`` gains given
    per controller (``pid``/``nli_pid``). A model that admits no design for a controller (no
    slope at the operating duty, no margins reachable) leaves that controller out."""
    fixed = fixed or {}
    designs = []
    for c in CONTROLLERS:
        try:
            designs.append(analyse(c, window.model, fixed[c], settings.loop_tuning) if c in fixed
                           else tune(c, window.model, settings.loop_tuning))
        except ValueError:
            continue
    return designs


def window_plants(window: FittedWindow, settings: ReplaySettings) -> list[PlantSpec]:
    """The plants a window's designs replay on: its model, and the simulator when asked."""
    plants: list[PlantSpec] = [ModelPlant(window.model, settings.travel_deg)]
    if settings.physics:
        oil = window.oil_temp_c if np.isfinite(window.oil_temp_c) else 90.0
        plants.append(PhysicsPlant(PHASERS[window.actuator], oil))
    return plants


@dataclass(frozen=True)
class ReplayResults:
    """A recording's replays: the replay ``table`` (:data:`REPLAY_SCHEMA`) and the ``traces``
    behind it, one row per sample (:data:`vctlog.viz.inputs.REPLAY_TRACE_SCHEMA`): the averaged
    step responses of each design and plant, and the bench PI's closed-loop replay of each
    window (``step_deg`` null, ``t_s`` from the window's start). ``traces`` is None for a table
    read back without them, or replayed with its traces written to a file as they were made.

    What :func:`vctlog.replay` returns; :func:`vctlog.log_rerun` draws both parts.

    Attributes
    ----------
    table : polars.DataFrame
        One row per window, controller (``pid``, ``nli_pid``, ``bench_pi``), plant (``model``,
        ``physics``) and step: gains, margins (dB, deg), crossover (rad/s), rise and settling
        times (s), overshoot (%) and the closed-loop fit (%); what ``vctlog replay`` writes.
    traces : polars.DataFrame or None
        The time series behind the table's own replays (not the cross ones).

    Examples
    --------
    >>> import polars as pl
    >>> from vctlog import ReplayResults
    >>> from vctlog.control.replay import REPLAY_SCHEMA
    >>> results = ReplayResults(table=pl.DataFrame(schema=REPLAY_SCHEMA), traces=None)
    >>> results.table.height, "overshoot_pct" in results.table.columns, results.traces is None
    (0, True, True)
    """

    table: pl.DataFrame
    traces: pl.DataFrame | pl.LazyFrame | None


TRACE_SINK_ROWS = 1 << 17
"""Traces (rows, at least) handed to a sink at once, of whole windows (~11 600 rows each): a row
group of the traces file holds a dozen windows, about as many rows as polars' had."""

TraceSink = Callable[[pl.DataFrame], None]
"""Where :func:`replay_results` puts the traces: called with consecutive frames of them
(:data:`vctlog.viz.inputs.REPLAY_TRACE_SCHEMA`), whole windows each, in the fits table's order."""


def replay_results(fits: pl.DataFrame, pieces: Iterable[Mapping[str, pl.DataFrame]], *,
                   settings: ReplaySettings = ReplaySettings(),
                   fixed: Mapping[str, PIDGains] | None = None,
                   traces: TraceSink | None = None, spill_dir: str | Path | None = None) -> ReplayResults:
    """The replay table of one recording's fits, and its traces.

    ``fits``: the fits table (rows with a status other than ``ok`` are skipped); ``pieces``:
    the recording's 10 ms channels per actuator name (``t_s``, ``position_deg``,
    ``reference_deg``, ``duty``, ``valid``), in consecutive stretches of time as
    :meth:`vctlog.channels.Channels.pieces` cuts them (channels in memory may come as a single
    piece: ``[{"inlet": frame}]``), sliced to each window for the closed-loop validation.
    Per window: the PID and the NLI-PID tuned on its model (or ``fixed`` gains) replayed on the
    model (and on the simulator with ``settings.physics``), and the bench PI's closed-loop
    validation when the actuator's channels are given. What a window's model cannot support
    yields no rows: a design it admits none for, replays on a model without a sample of delay
    (the sampled plant needs one), a validation without valid ticks.

    Each window is replayed once the pieces have reached its end, and only the ticks from the
    earliest window still to replay are kept: rows and traces are the same, in the fits
    table's order, however the channels are cut. The traces go to ``traces`` (a
    :data:`TraceSink`, e.g. :func:`traces_file`'s) as they are made, and the results' ``traces``
    is then None; without a sink they are collected into the results. A window replayed before
    one that comes earlier in the fits table (windows are replayed in time order, the table
    lists an actuator's after another's) waits in a temporary file in ``spill_dir`` (None: the
    system's), not in memory.
    """
    windows = fitted_windows(fits)
    collected: list[pl.DataFrame] = []
    done: dict[int, list[dict]] = {}
    held: dict[str, pl.DataFrame] = {}
    seen_s = -np.inf
    """Every tick up to this time (s) has come in: pieces cut all actuators at the same times."""

    with _TracesInOrder(collected.append if traces is None else traces, spill_dir) as ordered:
        def replay_due(finished: bool) -> None:
            slicers = {name: window_slicer(frame) for name, frame in held.items()}
            for j, w in enumerate(windows):
                if j not in done and (finished or w.t_end_s <= seen_s):
                    done[j], made = _window_replays(w, slicers.get(w.actuator), settings, fixed)
                    ordered.add(j, made)

        for piece in pieces:
            for name, frame in piece.items():
                if name not in held or not held[name].height:
                    held[name] = frame
                elif frame.height:
                    held[name] = pl.concat([held[name], frame])
                if frame.height:
                    seen_s = max(seen_s, frame["t_s"].max())
            replay_due(finished=False)
            for name, frame in held.items():
                starts = [w.t_start_s for j, w in enumerate(windows) if j not in done and w.actuator == name]
                held[name] = frame.filter(pl.col("t_s") >= min(starts)) if starts else frame.clear()
        replay_due(finished=True)
    rows = [row for j in range(len(windows)) for row in done[j]]
    if traces is not None:
        return ReplayResults(replay_frame(rows), None)
    return ReplayResults(replay_frame(rows), pl.concat(collected) if collected else trace_frame([]))


class _TracesInOrder:
    """Windows' traces handed to a sink in the fits table's order, :data:`TRACE_SINK_ROWS` at a
    time, from windows added in any order (a context manager: the rest are handed on at its end).

    A window added when every earlier one has been handed on goes to the sink; any other
    waits, its samples in an Arrow IPC file (unlinked from the start: nothing is left behind)
    and only its traces' keys and lengths in memory, until the end."""

    def __init__(self, sink: TraceSink, spill_dir: str | Path | None) -> None:
        self._sink = sink
        self._spill_dir = spill_dir
        self._next = 0
        """The first window not handed on."""
        self._batch: list[Trace] = []
        self._rows = 0
        self._waiting: dict[int, tuple[list[tuple[tuple, int]], int]] = {}
        """Window → its traces' keys and lengths, and its record batch in the spill file."""
        self._file: IO[bytes] | None = None
        self._writer: pa.ipc.RecordBatchFileWriter | None = None

    def __enter__(self) -> _TracesInOrder:
        return self

    def __exit__(self, kind: type | None, *exc: object) -> None:
        try:
            if kind is None:
                self._finish()
        finally:
            if self._file is not None:
                self._file.close()  # (unlinked already: the spill goes with it)

    def add(self, j: int, traces: Sequence[Trace]) -> None:
        """Window ``j``'s traces (the fits table's ``j``-th fitted window)."""
        if j == self._next:
            self._pass(traces)
            self._next += 1
            return
        if self._writer is None:
            self._file = tempfile.TemporaryFile(dir=self._spill_dir)
            self._writer = pa.ipc.new_file(self._file, _SPILL_SCHEMA)
        self._waiting[j] = ([(t.keys, len(t.samples[0])) for t in traces], self._writer.stats.num_record_batches)
        columns = [np.concatenate([t.samples[i] for t in traces]) if traces else np.empty(0, np.float32)
                   for i in range(len(_SPILL_SCHEMA))]
        self._writer.write_batch(pa.record_batch(columns, schema=_SPILL_SCHEMA))

    def _pass(self, traces: Sequence[Trace]) -> None:
        self._batch.extend(traces)
        self._rows += sum(len(t.samples[0]) for t in traces)
        if self._rows >= TRACE_SINK_ROWS:
            self._flush()

    def _flush(self) -> None:
        if self._batch:
            self._sink(trace_frame(self._batch))
        self._batch, self._rows = [], 0

    def _finish(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._file.seek(0)
            # read a window at a time: a memory-mapped spill would stay resident as it is read
            reader = pa.ipc.open_file(self._file)
            for j in sorted(self._waiting):
                keys, at = self._waiting.pop(j)
                batch = reader.get_batch(at)
                columns = [batch.column(i).to_numpy() for i in range(batch.num_columns)]
                bounds = np.cumsum([0, *(n for _, n in keys)])
                self._pass([Trace(k, tuple(c[a:b] for c in columns))
                            for (k, _), a, b in zip(keys, bounds[:-1], bounds[1:])])
        self._flush()


def _window_replays(w: FittedWindow, slicer: Callable[[float, float], pl.DataFrame] | None,
                    settings: ReplaySettings, fixed: Mapping[str, PIDGains] | None
                    ) -> tuple[list[dict], list[Trace]]:
    """One window's rows of :func:`replay_results` and their traces; ``slicer``: the window's
    actuator's channels by time, None when there are none."""
    rows: list[dict] = []
    traces: list[Trace] = []
    for design in tune_window(w, settings, fixed):
        for plant in window_plants(w, settings):
            try:
                responses = replay_steps(design.build, plant, duty0=design.model.f.u0, settings=settings)
            except ValueError:
                continue
            rows.extend(design_rows(w, design, plant, settings, responses=responses))
            traces.extend(_trace(w, design.controller, plant.kind, r.step_deg, r.t_s, r.reference_deg,
                                 r.position_deg, r.duty) for r in responses)
    if slicer is not None:
        frame = slicer(w.t_start_s, w.t_end_s)
        try:
            fit = closed_loop_fit(w.model, frame, settings=settings)
        except ValueError:
            return rows, traces
        rows.append(bench_row(w, frame, settings, fit))
        traces.append(_trace(w, "bench_pi", "model", np.nan, fit.t_s - fit.t_s[0], fit.reference_deg,
                             fit.replayed_deg, fit.duty))
    return rows, traces


def replay_windows(fits: pl.DataFrame, pieces: Iterable[Mapping[str, pl.DataFrame]], *,
                   settings: ReplaySettings = ReplaySettings(),
                   fixed: Mapping[str, PIDGains] | None = None) -> pl.DataFrame:
    """The replay table of :func:`replay_results`."""
    return replay_results(fits, pieces, settings=settings, fixed=fixed).table


@dataclass(frozen=True)
class Trace:
    """One replayed time series: its keys (:data:`vctlog.viz.inputs.TRACE_KEYS`) and its
    sample columns (``t_s``, ``reference_deg``, ``position_deg``, ``duty``), equally long, in
    the precision the traces file keeps."""

    keys: tuple[str, float, str, str, float]
    samples: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _trace(window: FittedWindow, controller: str, plant: str, step_deg: float, t_s: np.ndarray,
           reference_deg: np.ndarray, position_deg: np.ndarray, duty: np.ndarray) -> Trace:
    """One trace (``step_deg`` NaN: null), made single precision at once: an hour's traces
    held and joined in double precision were the replay stage's largest allocation."""
    # Imported here: vctlog.viz loads the Rerun SDK, which the replays themselves do not need.
    from vctlog.viz.inputs import TRACE_BITS, significant

    single = np.float32
    return Trace((window.actuator, window.t_start_s, controller, plant, step_deg),
                 (np.asarray(t_s, single), np.asarray(reference_deg, single),
                  significant(position_deg, TRACE_BITS).astype(single), significant(duty, TRACE_BITS).astype(single)))


def trace_frame(traces: Sequence[Trace]) -> pl.DataFrame:
    """Traces, one after the other, as a frame of the replay-trace schema."""
    from vctlog.viz.inputs import REPLAY_TRACE_SCHEMA, TRACE_KEYS

    # The keys are repeated by index rather than as per-sample object arrays, which polars
    # would convert one Python string at a time.
    lengths = np.array([len(t.samples[0]) for t in traces], dtype=np.int64)
    keys = pl.DataFrame([t.keys for t in traces], schema={k: REPLAY_TRACE_SCHEMA[k] for k in TRACE_KEYS},
                        orient="row").with_columns(pl.col("step_deg").fill_nan(None))
    frame = keys[np.repeat(np.arange(len(traces)), lengths)] if traces else keys
    sample_cols = [k for k in REPLAY_TRACE_SCHEMA if k not in TRACE_KEYS]
    samples = {k: pl.Series(k, np.concatenate([t.samples[i] for t in traces]) if traces else np.empty(0, np.float32),
                            dtype=REPLAY_TRACE_SCHEMA[k])
               for i, k in enumerate(sample_cols)}
    return frame.with_columns(**samples).select(list(REPLAY_TRACE_SCHEMA))


_SPILL_SCHEMA = pa.schema([(name, pa.float32()) for name in ("t_s", "reference_deg", "position_deg", "duty")])
"""A waiting window's samples in the spill file of :func:`replay_results`: :class:`Trace`'s."""


@contextmanager
def traces_file(path: str | Path) -> Iterator[TraceSink]:
    """A :data:`TraceSink` that writes the traces to the Parquet file ``path`` (the traces file,
    ``replay_traces.parquet``), one row group per frame handed to it.

    The file holds what ``trace_frame(...).write_parquet(path)`` would have written, as polars
    reads it back: the same schema (the keys as enums), zstd-compressed, about as large. It is
    complete when the block ends, with no rows when no frame came.
    """
    import pyarrow.parquet as pq

    empty = trace_frame([])
    enums = [name for name, dtype in empty.schema.items() if isinstance(dtype, pl.Enum)]
    # As polars writes: dictionaries for the enums only, one data page per column of a row
    # group (pyarrow's 20 000-row pages compress the repeating sample times ~6 times worse).
    with pq.ParquetWriter(path, empty.to_arrow().schema, compression="zstd", compression_level=3,
                          use_dictionary=enums, data_page_size=1 << 26, max_rows_per_page=1 << 20) as writer:
        yield lambda frame: writer.write_table(frame.to_arrow(), row_group_size=frame.height)


def cross_replays(windows: Sequence[FittedWindow], *, settings: ReplaySettings = ReplaySettings(),
                  designs: Sequence[Sequence[TunedController]] | None = None) -> pl.DataFrame:
    """Robustness: every window's designs replayed on every other window's model (a cross
    matrix; the diagonal is left to :func:`replay_windows`). Rows are keyed by the plant's
    window, with the design's window in ``tuned_on_recording``/``tuned_on_t_start_s``/
    ``tuned_on_t_end_s``; windows of different actuators are not crossed.
    ``designs`` (per window, as :func:`tune_window` returns them) saves re-tuning."""
    if designs is None:
        designs = [tune_window(w, settings) for w in windows]
    rows: list[dict] = []
    for i, src in enumerate(windows):
        for j, dst in enumerate(windows):
            if i == j or src.actuator != dst.actuator:
                continue
            for design in designs[i]:
                rows.extend(design_rows(dst, design, ModelPlant(dst.model, settings.travel_deg),
                                        settings, tuned_on=src))
    return replay_frame(rows)


REPLAY_SCHEMA: dict[str, pl.DataType] = {
    "recording": pl.String, "engine_id": pl.String, "actuator": pl.String,
    "t_start_s": pl.Float64, "t_end_s": pl.Float64, "controller": pl.String, "plant": pl.String,
    "step_deg": pl.Float64, "kp": pl.Float64, "ki": pl.Float64, "kd": pl.Float64, "tau": pl.Float64,
    "aw_gain": pl.Float64, "gm_db": pl.Float64, "pm_deg": pl.Float64, "wc_rad_s": pl.Float64,
    "overshoot_pct": pl.Float64, "settling_s": pl.Float64, "settling_1deg_s": pl.Float64,
    "rise_s": pl.Float64, "fit_closed_loop_pct": pl.Float64,
    "wpc_rad_s": pl.Float64, "gm_pade_db": pl.Float64, "pm_pade_deg": pl.Float64,
    "wc_pade_rad_s": pl.Float64, "wpc_pade_rad_s": pl.Float64, "gm_sampled_db": pl.Float64,
    "pm_sampled_deg": pl.Float64, "wc_sampled_rad_s": pl.Float64, "wpc_sampled_rad_s": pl.Float64,
    "u_op": pl.Float64, "plant_gain": pl.Float64,
    "tuned_on_recording": pl.String, "tuned_on_t_start_s": pl.Float64, "tuned_on_t_end_s": pl.Float64,
}
"""Columns of the replay table, the contract's first, then the extras: ``wpc_rad_s`` (phase
crossover), the Padé and sampled-loop margins, the linearisation duty ``u_op`` and plant gain,
and the window a design was tuned on (the row's own window but in cross replays)."""


def replay_frame(rows: Iterable[dict]) -> pl.DataFrame:
    """Rows as the replay table, in :data:`REPLAY_SCHEMA`'s columns and types."""
    rows = list(rows)
    return pl.DataFrame([{k: r.get(k) for k in REPLAY_SCHEMA} for r in rows], schema=REPLAY_SCHEMA)
