"""Bench tests as the simulator runs them: scenario → recording + truth."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime, timedelta
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
import polars as pl

from vctlog import ACTUATORS
from vctlog.model import ActuatorModel, StaticMap
from vctlog.recording.channels import CRANK_CHANNELS, CTRL_CHANNELS
from vctlog.recording.types import Recording, RecordingMeta
from vctlog.sim.bench import (
    TICK_S,
    BenchPI,
    PhysicalPlant,
    SensorSpec,
    SimplifiedPlant,
    run_loop,
    step_references,
)
from vctlog.sim.engine import COIL_ABOVE_OIL_K, EngineProfile, engine_profile
from vctlog.sim.physics import EXHAUST, INLET, Conditions, PhaserParams
from vctlog.sim.truth import null_duty, static_map, velocity_step_fit

Scenario = Literal["steps", "warmup"]
PlantKind = Literal["physics", "simplified"]

PHASERS: dict[str, PhaserParams] = {"inlet": INLET, "exhaust": EXHAUST}

SIMPLIFIED: dict[str, ActuatorModel] = {
    "inlet": ActuatorModel(
        StaticMap(u0=0.56, a1=60.0, a2=1200.0, b1=80.0, b2=-1100.0, u_lo=0.22, u_hi=0.86),
        M=0.025, td_steps=3),
    "exhaust": ActuatorModel(
        StaticMap(u0=0.53, a1=50.0, a2=1500.0, b1=60.0, b2=-800.0, u_lo=0.22, u_hi=0.84),
        M=0.030, td_steps=4),
}
"""Parameters of the simplified-model plant (its truth), shaped like the physics' maps."""

MAP_DUTY_GRID = np.round(np.arange(0.0, 1.0 + 1e-9, 0.02), 4)
MAP_OIL_TEMPS_C = (20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0)
NULL_EVERY_S = 10.0
SIM_EPOCH = datetime(2026, 1, 5, 22, 0, tzinfo=UTC)


@dataclass(frozen=True)
class SimConfig:
    """A simulated bench test.

    ``scenario``: ``steps`` — hot oil (90 °C), ~1500 rpm, 100 s, the paper's test; ``warmup``
    — oil 20 → 90 °C over 15 minutes (the coil warming with it), the paper's model 1 vs model
    2. ``rpm``: a constant speed or ``(start, end)`` for a sweep. ``plant``: the physical
    phaser (1)–(6) or the simplified model (7)–(8) sampled exactly. ``dropout_rate``: fraction of
    crank events lost at random (missing rows, as a bench loses them). ``phasers``: physical
    parameters per actuator name instead of :data:`PHASERS` (a phaser of
    :mod:`vctlog.sim.family`).
    """

    scenario: Scenario = "steps"
    duration_s: float | None = None
    seed: int = 0
    rpm: float | tuple[float, float] = 1500.0
    plant: PlantKind = "physics"
    actuators: tuple[str, ...] = ("inlet", "exhaust")
    sensor: SensorSpec = field(default_factory=SensorSpec)
    dropout_rate: float = 0.0
    engine_id: str = "SIM-ENGINE-1"
    bench_id: str = "SIM-BENCH-1"
    phasers: tuple[tuple[str, PhaserParams], ...] = ()

    @property
    def duration(self) -> float:
        if self.duration_s is not None:
            return float(self.duration_s)
        return 100.0 if self.scenario == "steps" else 900.0

    @property
    def oil_temp(self) -> float | tuple[float, float]:
        return 90.0 if self.scenario == "steps" else (20.0, 90.0)


@dataclass(frozen=True)
class ActuatorTruth:
    """What the simulator knows about one actuator (the truth written beside a simulated recording)."""

    transport_delay_s: float
    """Pure delay from the logged duty to the valve (s)."""
    effective_delay_s: float
    """Dead time of a first-order-plus-dead-time fit to the velocity step response at the
    test's conditions (s): what the simplified model's ``td`` should come out as."""
    time_constant_s: float
    """Time constant of that fit (s): the simplified model's ``M``."""
    null_t_s: np.ndarray
    null_duty: np.ndarray
    """Null duty (velocity zero) at times ``null_t_s`` of the test."""
    map_duty: np.ndarray
    map_oil_temp_c: np.ndarray
    map_rpm: float
    map_velocity_deg_s: np.ndarray
    """Steady-state velocity (deg/s), shape (len(map_oil_temp_c), len(map_duty))."""
    model: dict | None = None
    """The simplified plant's own parameters, when that plant ran."""

    def map_at(self, oil_temp_c: float) -> np.ndarray:
        """The true static map at an oil temperature, interpolated between the grid's rows."""
        return np.array([np.interp(oil_temp_c, self.map_oil_temp_c, col) for col in self.map_velocity_deg_s.T])

    def to_json(self) -> dict:
        d = {
            "transport_delay_s": self.transport_delay_s,
            "effective_delay_s": self.effective_delay_s,
            "time_constant_s": self.time_constant_s,
            "null_duty": {"t_s": self.null_t_s.tolist(), "duty": self.null_duty.tolist()},
            "static_map": {
                "duty": self.map_duty.tolist(),
                "oil_temp_c": self.map_oil_temp_c.tolist(),
                "rpm": self.map_rpm,
                "velocity_deg_s": self.map_velocity_deg_s.tolist(),
            },
        }
        if self.model is not None:
            d["model"] = self.model
        return d

    @classmethod
    def from_json(cls, d: dict) -> ActuatorTruth:
        sm = d["static_map"]
        return cls(
            transport_delay_s=d["transport_delay_s"],
            effective_delay_s=d["effective_delay_s"],
            time_constant_s=d["time_constant_s"],
            null_t_s=np.asarray(d["null_duty"]["t_s"]),
            null_duty=np.asarray(d["null_duty"]["duty"]),
            map_duty=np.asarray(sm["duty"]),
            map_oil_temp_c=np.asarray(sm["oil_temp_c"]),
            map_rpm=sm["rpm"],
            map_velocity_deg_s=np.asarray(sm["velocity_deg_s"]),
            model=d.get("model"),
        )


@dataclass(frozen=True)
class Truth:
    """The truth of a simulated recording: per actuator, and the true states at 10 ms
    (``frame``: ``t_s``, ``engine_speed_rpm``, ``oil_temp_c``, ``coil_temp_c``, and per actuator
    ``<name>_position_deg``, ``<name>_velocity_deg_s``, ``<name>_valve_duty``)."""

    config: dict
    actuators: dict[str, ActuatorTruth]
    frame: pl.DataFrame

    def to_json(self) -> dict:
        return {
            "vctlog_truth": 1,
            "config": self.config,
            "actuators": {a: t.to_json() for a, t in self.actuators.items()},
        }

    def write(self, stem: Path) -> list[Path]:
        """``<stem>.truth.json`` and ``<stem>.truth.parquet``, each written atomically."""
        from vctlog.atomic import atomic_path

        js = stem.parent / f"{stem.name}.truth.json"
        pq = stem.parent / f"{stem.name}.truth.parquet"
        with atomic_path(js) as tmp:
            tmp.write_text(json.dumps(self.to_json(), indent=1))
        with atomic_path(pq) as tmp:
            self.frame.write_parquet(tmp)
        return [js, pq]

    @classmethod
    def read(cls, stem: Path) -> Truth:
        d = json.loads((stem.parent / f"{stem.name}.truth.json").read_text())
        frame = pl.read_parquet(stem.parent / f"{stem.name}.truth.parquet")
        return cls(config=d["config"], actuators={a: ActuatorTruth.from_json(t) for a, t in d["actuators"].items()},
                   frame=frame)


@dataclass(frozen=True)
class Simulation:
    recording: Recording
    truth: Truth


@lru_cache(maxsize=4096)
def _null(params: PhaserParams, rpm: float, oil: float) -> float:
    return null_duty(params, Conditions(rpm, oil, oil + COIL_ABOVE_OIL_K))


def _physics_truth(params: PhaserParams, profile: EngineProfile, duration: float) -> ActuatorTruth:
    rpm_map = float(np.round(np.median(profile.rpm), -1))
    grid_t = np.arange(0.0, duration + 1e-9, NULL_EVERY_S)
    idx = np.minimum(np.searchsorted(profile.t_s, grid_t), len(profile.t_s) - 1)
    # Round conditions so a steady test reuses one root instead of recomputing it.
    nulls = np.array([
        _null(params, float(np.round(profile.rpm[i], -1)), float(np.round(profile.oil_temp_c[i], 1)))
        for i in idx
    ])
    maps = np.array([
        static_map(params, Conditions(rpm_map, T, T + COIL_ABOVE_OIL_K), MAP_DUTY_GRID) for T in MAP_OIL_TEMPS_C
    ])
    t_mid = float(np.median(profile.oil_temp_c))
    fit = velocity_step_fit(params, Conditions(rpm_map, t_mid, t_mid + COIL_ABOVE_OIL_K))
    return ActuatorTruth(
        transport_delay_s=params.transport_delay_s,
        effective_delay_s=fit.delay_s,
        time_constant_s=fit.tau_s,
        null_t_s=grid_t,
        null_duty=nulls,
        map_duty=MAP_DUTY_GRID,
        map_oil_temp_c=np.array(MAP_OIL_TEMPS_C),
        map_rpm=rpm_map,
        map_velocity_deg_s=maps,
    )


def _simplified_truth(model: ActuatorModel, duration: float) -> ActuatorTruth:
    f = model.f
    grid_t = np.arange(0.0, duration + 1e-9, NULL_EVERY_S)
    row = np.asarray(f(MAP_DUTY_GRID))
    return ActuatorTruth(
        transport_delay_s=model.td_s,
        effective_delay_s=model.td_s,
        time_constant_s=model.M,
        null_t_s=grid_t,
        null_duty=np.full(len(grid_t), f.u0),
        map_duty=MAP_DUTY_GRID,
        map_oil_temp_c=np.array(MAP_OIL_TEMPS_C),
        map_rpm=0.0,
        map_velocity_deg_s=np.tile(row, (len(MAP_OIL_TEMPS_C), 1)),
        model={**asdict(f), "M": model.M, "b": model.b, "td_s": model.td_s, "td_steps": model.td_steps},
    )


def simulate(config: SimConfig = SimConfig(), progress: Callable[[int], None] | None = None) -> Simulation:
    """Run the bench test ``config`` and return the recording it logs and the truth behind it.

    Deterministic for a given config: each random part (speed wander, references, sensor
    noise, dropouts) draws from its own stream spawned from ``config.seed``.
    """
    unknown = (set(config.actuators) | set(dict(config.phasers))) - set(ACTUATORS)
    if unknown or not config.actuators:
        raise ValueError(f"actuators must be some of {tuple(ACTUATORS)}, got {config.actuators}")
    duration = config.duration
    streams = np.random.SeedSequence(config.seed).spawn(2 + 3 * len(ACTUATORS))
    rng_engine, rng_drop = (np.random.default_rng(s) for s in streams[:2])
    profile = engine_profile(duration, dt=TICK_S, rng=rng_engine, rpm=config.rpm, oil_temp_c=config.oil_temp)
    event_t, event_deg = profile.crank_events()
    n = len(profile.t_s)

    truth_cols: dict[str, np.ndarray] = {
        "t_s": profile.t_s, "engine_speed_rpm": profile.rpm,
        "oil_temp_c": profile.oil_temp_c, "coil_temp_c": profile.coil_temp_c,
    }
    ctrl_cols: dict[str, np.ndarray] = {"time_s": profile.t_s}
    crank_cols: dict[str, np.ndarray] = {
        "time_s": event_t, "crank_deg": event_deg,
        "engine_speed_rpm": np.interp(event_t, profile.t_s, profile.rpm),
    }
    truths: dict[str, ActuatorTruth] = {}
    for i, name in enumerate(ACTUATORS):
        if name not in config.actuators:
            continue
        rng_ref, rng_noise, _ = (np.random.default_rng(s) for s in streams[2 + 3 * i: 5 + 3 * i])
        params = dict(config.phasers).get(name, PHASERS[name])
        refs = step_references(n, travel_deg=params.travel_deg, rng=rng_ref)
        if config.plant == "physics":
            plant = PhysicalPlant(params, profile)
            truths[name] = _physics_truth(params, profile, duration)
        else:
            plant = SimplifiedPlant(SIMPLIFIED[name], params.travel_deg, profile)
            truths[name] = _simplified_truth(SIMPLIFIED[name], duration)
        rec = run_loop(plant, BenchPI(), refs, profile, event_t, config.sensor,
                       rng_noise.standard_normal(len(event_t)), duty0=0.5, progress=progress)
        p = ACTUATORS[name]
        ctrl_cols[f"{p}_ref_deg"] = refs
        ctrl_cols[f"{p}_duty"] = rec.duty
        crank_cols[f"{p}_deg"] = rec.reading_deg
        truth_cols[f"{name}_position_deg"] = rec.position_deg
        truth_cols[f"{name}_velocity_deg_s"] = rec.velocity_deg_s
        truth_cols[f"{name}_valve_duty"] = rec.valve_duty
    ctrl_cols["map_kpa"] = profile.map_kpa
    ctrl_cols["oil_temp_c"] = np.round(profile.oil_temp_c, 1)

    keep = rng_drop.random(len(event_t)) >= config.dropout_rate
    # Columns in the order the readers return them, so a recording equals its read-back.
    crank = pl.DataFrame({k: crank_cols[k][keep] for k in ("time_s", *CRANK_CHANNELS) if k in crank_cols})
    ctrl = pl.DataFrame({k: ctrl_cols[k] for k in ("time_s", *CTRL_CHANNELS) if k in ctrl_cols})
    crank, ctrl = (f.with_columns(bridged=pl.lit(False)) for f in (crank, ctrl))
    cfg = asdict(config)
    cfg["duration_s"] = duration
    meta = RecordingMeta(
        source=Path(f"sim-{config.scenario}-{config.seed}"),
        sha256="",
        engine_id=config.engine_id,
        bench_id=config.bench_id,
        started_at=SIM_EPOCH + timedelta(hours=config.seed),
    )
    return Simulation(
        recording=Recording(crank=crank, ctrl=ctrl, meta=meta),
        truth=Truth(config=cfg, actuators=truths, frame=pl.DataFrame(truth_cols)),
    )


def write_simulation(sim: Simulation, stem: Path, fmt: Literal["mf4", "parquet", "csv"]) -> list[Path]:
    """Write the recording in ``fmt`` and its truth beside it; returns the files written."""
    from vctlog.recording import write_recording

    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    return [*write_recording(sim.recording, stem, fmt), *sim.truth.write(stem)]


__all__ = [
    "PHASERS",
    "SIMPLIFIED",
    "ActuatorTruth",
    "SimConfig",
    "Simulation",
    "Truth",
    "simulate",
    "write_simulation",
]
