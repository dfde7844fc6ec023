"""The settings of the replays (``[stages.replay]``), apart from the code that runs them: the
pipeline reads its settings without loading the replays' loops (see :mod:`vctlog.control.replay`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from vctlog.control.tuning import TuningSettings, reading_period_s
from vctlog.errors import UsageError
from vctlog.sim.bench import BenchPI, SensorSpec


@dataclass(frozen=True)
class ReplaySettings:
    """How replays run. Angles in deg, times in s, speed in rpm.

    The settings of :func:`vctlog.replay` and :func:`vctlog.step_responses`: the step tests
    (the paper's ±10° and ±40°, each applied four times per direction), the engine speed and
    sensor of the simulated bench loop, the designs' targets, and the bench PI replayed
    against each window's data. The constructor raises :class:`vctlog.UsageError` for a value
    out of range.

    Parameters
    ----------
    steps_deg : tuple of float, default (10.0, 40.0)
        Step sizes (deg, > 0); each is replayed up and down.
    applications : int, default 4
        Steps of each size in each direction, averaged per direction (the paper's 4).
    hold_s : float, default 2.0
        Time at each level of the step reference (s).
    lead_s : float, default 1.0
        Settling time at the lower level before the first step (s).
    centre_deg : float, optional
        Mid position the steps alternate around (deg); None: the middle of the travel.
    travel_deg : float, default 60.0
        End stop of the identified models' replays (deg; the fits table does not carry it).
    rpm : float, default 1500.0
        Engine speed of the replays: one position reading per 180° of crank.
    sensor : vctlog.sim.bench.SensorSpec, default 0.2 deg noise, 0.1 deg quantisation
        The cam-timing sensor of the replays.
    seed : int, default 0
        Seed of the replays' engine and sensor noise, so replays are repeatable.
    tuning : TuningSettings, default TuningSettings()
        The designs' targets; their reading period is the replays' (:attr:`loop_tuning`).
    physics : bool, default False
        Also replay on the physical simulator (the window's actuator at its mean oil temperature).
    bench_kp, bench_ki, bench_aw : float, default the bench's PI
        The bench PI replayed by the closed-loop validation (duty/deg, duty/(deg·s), 1/s).

    Examples
    --------
    >>> from vctlog import ReplaySettings
    >>> settings = ReplaySettings(steps_deg=(10.0,), rpm=3000.0)
    >>> settings.loop_tuning.reading_period_s  # one reading per 180° of crank at 3000 rpm
    0.01
    >>> settings.centre(60.0), ReplaySettings(centre_deg=20.0).centre(60.0)
    (30.0, 20.0)
    """

    steps_deg: tuple[float, ...] = (10.0, 40.0)
    applications: int = 4
    """Steps of each size in each direction, averaged per direction (the paper's 4)."""
    hold_s: float = 2.0
    lead_s: float = 1.0
    """Settling time at the lower level before the first step."""
    centre_deg: float | None = None
    """Mid position the steps alternate around; None: the middle of the travel."""
    travel_deg: float = 60.0
    """End stop of the identified models' replays (the fits table does not carry it)."""
    rpm: float = 1500.0
    """Engine speed of the replays: one position reading per 180° of crank."""
    sensor: SensorSpec = field(default_factory=SensorSpec)
    seed: int = 0
    tuning: TuningSettings = field(default_factory=TuningSettings)
    """The designs' targets; their reading period is the replays' (:attr:`loop_tuning`)."""
    physics: bool = False
    """Also replay on the physical simulator (the window's actuator at its mean oil temperature)."""
    bench_kp: float = BenchPI.kp
    bench_ki: float = BenchPI.ki
    bench_aw: float = BenchPI.k_aw
    """The bench PI replayed by the closed-loop validation (duty/deg, duty/(deg·s), 1/s)."""

    def __post_init__(self) -> None:
        if not self.steps_deg or any(not s > 0.0 for s in self.steps_deg):
            raise UsageError("replay steps_deg must be positive sizes in degrees")
        if self.applications < 1 or not self.hold_s > 0.0 or self.lead_s < 0.0:
            raise UsageError("replay needs applications >= 1, hold_s > 0 and lead_s >= 0")
        if not (math.isfinite(self.rpm) and self.rpm > 0.0):
            raise UsageError("replay rpm must be a positive engine speed")

    @property
    def loop_tuning(self) -> TuningSettings:
        """:attr:`tuning` with the reading period of the replays' engine speed.

        Returns
        -------
        TuningSettings
            ``tuning`` with ``reading_period_s`` for :attr:`rpm`.
        """
        return replace(self.tuning, reading_period_s=reading_period_s(self.rpm))

    def centre(self, travel_deg: float) -> float:
        """Mid position of the step tests on an actuator of travel ``travel_deg``.

        Parameters
        ----------
        travel_deg : float
            The actuator's travel (deg).

        Returns
        -------
        float
            :attr:`centre_deg`, or half the travel when it is None (deg).
        """
        return 0.5 * travel_deg if self.centre_deg is None else self.centre_deg
