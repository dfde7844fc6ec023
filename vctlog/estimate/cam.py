"""Cam position and velocity at the controller's 10 ms ticks, from crank-event readings.

The readings arrive once per 180° of crank (irregular in time when the speed changes);
identification wants velocity on the controller's uniform clock. :func:`estimate_cam`
runs the Kalman filter of :mod:`vctlog.estimate.kalman` over one time-ordered sequence
holding both the readings (measurement updates at their true times) and the ticks
(prediction-only nodes), then the RTS smoother over the same sequence. The ticks are
states of the sequence rather than values interpolated afterwards, so each tick gets the
exact smoothed (or, with ``smoother=False``, the causal filtered) estimate at its own time,
with its own covariance; a reading and a tick at the same instant are taken in that order.

Noise settings left ``None`` come from the data by the rule in :mod:`vctlog.estimate.noise`;
end stops are handled as in :mod:`vctlog.estimate.stops`.

Validity: a tick is valid when it lies between the first and the last reading and not
inside a gap longer than ``gap_s`` between consecutive readings (NaN readings are skipped
and so widen gaps). Inside a long gap the estimate is still there, with the uncertainty
the model grows across it, but flagged invalid — never silently bridged. Outside the span
of the readings the arrays hold NaN. ``at_stop`` is a separate flag, set from the last
reading before the actuator reached a stop to the last reading at it: the samples carry
no information for model fits, and the ticks between the last free reading and the
impact are extrapolations of the free motion.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import BinaryIO

import numpy as np
import polars as pl

from vctlog.estimate.kalman import STATE_DIM, Model, NodeChunk, NodeSequence, initial_state, run_chunks
from vctlog.estimate.stops import detect_end_stops
from vctlog.errors import UsageError
from vctlog.recording.stored import StoredColumn

PRIOR_DERIVATIVE_STD = (500.0, 1.0e4)
"""Prior std of velocity (deg/s) and acceleration (deg/s²) at the first reading: wider than
the fastest stop-to-stop motion (~300 deg/s, reached within a few tens of ms)."""

KICK_STD = (0.0, 500.0, 1.0e4)
"""Std (deg, deg/s, deg/s²) of the state kick on the step into an end-stop impact. The
position is continuous through an impact; the velocity (and acceleration) drop to zero
within one event, so they get the prior's width and decouple across the impact."""

MEAS_STD_FLOOR_DEG = 0.01
"""Lower bound of sqrt(R) (deg): readings that never change (a parked actuator behind a
coarse, non-dithering sensor) show no noise at all, and the filter needs some."""

STOP_TOL_SIGMAS = 4.0
"""End-stop tolerance in standard deviations of the reading noise (sqrt R)."""

NIS_CONFIDENCE = 0.95


@dataclass(frozen=True)
class KalmanSettings:
    """Configuration of :func:`estimate_cam`; ``None`` fields are estimated from the data.

    The settings of the Kalman filter and smoother that turn the crank-event readings into
    position and velocity on the 10 ms ticks (:func:`vctlog.estimate_channels`). The defaults
    take every noise setting from the recording itself, by the rule in
    :mod:`vctlog.estimate.noise`; settings taken from the data come from the whole recording,
    for the filter as for the smoother. The constructor raises :class:`vctlog.UsageError` for
    a value out of range.

    Parameters
    ----------
    model : {"cv", "ca"}, default "cv"
        ``"cv"``: position and velocity, driven by white acceleration; ``"ca"``: adds the
        acceleration, driven by white jerk.
    smoother : bool, default True
        RTS-smoothed estimates (batch logs can look ahead); False: the causal forward filter.
    sensor_std_deg : float, optional
        White noise of the sensor before quantisation (deg, 1σ); None: from the data.
    quant_deg : float, optional
        Quantisation step of the readings (deg; 0 for none); None: from the data.
    process_noise : float, optional
        Spectral density of the driving noise (deg²/s³ for cv, deg²/s⁵ for ca), then constant.
        None: from the data, by maximum likelihood for a constant q or, with
        ``adaptive_noise``, as the base level of the adaptive profile (rule steps 5–6 of
        :mod:`vctlog.estimate.noise`).
    adaptive_noise : bool, default True
        With ``process_noise`` None, scale the process noise step by step to the motion.
    gap_s : float, default 0.1
        A stretch without readings longer than this makes the ticks inside it invalid (s).
    end_stops : bool, default True
        Detect end stops and kick the state at impacts (:mod:`vctlog.estimate.stops`).
    end_stop_levels_deg : (float, float), optional
        (low, high) travel limits (deg) when known; None: from the readings.
    stop_min_events : int, default 5
        Readings in a row at a level that make a stop (≥ 2).

    Examples
    --------
    >>> from vctlog import KalmanSettings
    >>> settings = KalmanSettings(sensor_std_deg=0.2, quant_deg=0.1)
    >>> round(settings.meas_var_deg2, 6), round(settings.meas_std_deg, 4)  # 0.2² + 0.1²/12
    (0.040833, 0.2021)
    >>> KalmanSettings().meas_var_deg2
    Traceback (most recent call last):
        ...
    ValueError: sensor_std_deg and quant_deg must be set (see estimate_cam)
    """

    model: Model = "cv"
    smoother: bool = True
    sensor_std_deg: float | None = None
    quant_deg: float | None = None
    process_noise: float | None = None
    adaptive_noise: bool = True
    gap_s: float = 0.1
    end_stops: bool = True
    end_stop_levels_deg: tuple[float, float] | None = None
    stop_min_events: int = 5

    def __post_init__(self):
        if self.model not in STATE_DIM:
            raise UsageError(f"kalman model must be one of {sorted(STATE_DIM)}, got {self.model!r}")
        for name in ("sensor_std_deg", "quant_deg"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise UsageError(f"kalman {name} must be finite and ≥ 0, got {value}")
        if self.process_noise is not None and not (math.isfinite(self.process_noise) and self.process_noise > 0):
            raise UsageError(f"kalman process_noise must be finite and > 0, got {self.process_noise}")
        if not self.gap_s > 0:
            raise UsageError(f"kalman gap_s must be > 0, got {self.gap_s}")
        if self.stop_min_events < 2:
            raise UsageError(f"kalman stop_min_events must be ≥ 2, got {self.stop_min_events}")
        if self.end_stop_levels_deg is not None:
            lo, hi = self.end_stop_levels_deg
            if not lo < hi:
                raise UsageError(f"kalman end_stop_levels_deg must be (low, high), got {self.end_stop_levels_deg}")

    @property
    def meas_var_deg2(self) -> float:
        """Reading variance R = max(σ_sensor² + q_step²/12, MEAS_STD_FLOOR_DEG²) (deg²).

        Returns
        -------
        float
            R in deg²; raises ValueError unless ``sensor_std_deg`` and ``quant_deg`` are set.
        """
        if self.sensor_std_deg is None or self.quant_deg is None:
            raise ValueError("sensor_std_deg and quant_deg must be set (see estimate_cam)")
        from vctlog.estimate.noise import measurement_variance

        return max(measurement_variance(self.sensor_std_deg, self.quant_deg), MEAS_STD_FLOOR_DEG**2)

    @property
    def meas_std_deg(self) -> float:
        """Reading std sqrt(R) (deg).

        Returns
        -------
        float
            The square root of :attr:`meas_var_deg2`, in deg.
        """
        return math.sqrt(self.meas_var_deg2)


@dataclass(frozen=True)
class InnovationStats:
    """Forward-filter innovation statistics of the readings.

    ``nis`` (per input event): normalised innovation squared ν²/S, NaN at events without an
    update (NaN readings, the first reading, which is the prior, and end-stop impacts,
    whose innovation is set by the kick). ``mean_nis``: mean over the ``count`` updates;
    ``band``: its two-sided 95 % interval for a consistent filter, χ²(count)/count.
    ``log_likelihood``: innovations log-likelihood of those updates. With the adaptive
    process noise estimated from the data, ``mean_nis`` is 1 by construction (rule step 6 in
    :mod:`vctlog.estimate.noise`); it is a test of the filter for a given or constant q.
    """

    nis: np.ndarray
    count: int
    mean_nis: float
    band: tuple[float, float]
    log_likelihood: float

    @property
    def consistent(self) -> bool:
        """Mean NIS inside its 95 % band."""
        return self.band[0] <= self.mean_nis <= self.band[1]


@dataclass(frozen=True)
class CamEstimate:
    """Estimated cam position and velocity at each tick.

    Arrays (one value per tick): ``t_s`` (s), ``position_deg``, ``velocity_deg_s``,
    ``position_std_deg``, ``velocity_std_deg_s`` (one standard deviation), ``valid``
    (estimate backed by readings around it), ``at_stop`` (actuator at an end stop),
    ``noise_factor`` (process noise of the step into the tick over ``settings.process_noise``:
    1 for a constant q, large where the actuator manoeuvres). ``settings``: the settings
    used, every estimated field filled in (``end_stop_levels_deg`` holds the levels used,
    None if no stop was found or detection was off).
    """

    t_s: np.ndarray
    position_deg: np.ndarray
    velocity_deg_s: np.ndarray
    position_std_deg: np.ndarray
    velocity_std_deg_s: np.ndarray
    valid: np.ndarray
    at_stop: np.ndarray
    noise_factor: np.ndarray
    settings: KalmanSettings
    innovations: InnovationStats = field(repr=False)

    def to_frame(self) -> pl.DataFrame:
        """The per-tick arrays as a polars DataFrame (NaN estimates become null)."""
        return pl.DataFrame(
            {
                "t_s": self.t_s,
                "position_deg": self.position_deg,
                "velocity_deg_s": self.velocity_deg_s,
                "position_std_deg": self.position_std_deg,
                "velocity_std_deg_s": self.velocity_std_deg_s,
                "valid": self.valid,
                "at_stop": self.at_stop,
                "noise_factor": self.noise_factor,
            }
        ).with_columns(pl.col(pl.Float64).fill_nan(None))


def _check_inputs(event_t: np.ndarray, event_deg: np.ndarray, tick_t: np.ndarray | StoredColumn) -> None:
    if event_t.ndim != 1 or event_t.shape != event_deg.shape:
        raise ValueError(f"event_t and event_deg must be 1-D and alike, got {event_t.shape}, {event_deg.shape}")
    if tick_t.ndim != 1:
        raise ValueError(f"tick_t must be 1-D, got shape {tick_t.shape}")
    # (a block at a time: a day's ticks are tens of MB, and each test an array of them)
    for name, t in (("event_t", event_t), ("tick_t", tick_t)):
        for a in range(0, t.size, _CHECK_BLOCK):
            block = t[a : a + _CHECK_BLOCK + 1]
            if not np.all(np.isfinite(block)):
                raise ValueError(f"{name} must be finite")
            if np.any(np.diff(block) <= 0):
                raise ValueError(f"{name} must be strictly increasing")
    if any(np.any(np.isinf(event_deg[a : a + _CHECK_BLOCK])) for a in range(0, event_deg.size, _CHECK_BLOCK)):
        raise ValueError("event_deg must not hold ±inf (NaN marks a missing reading)")


_CHECK_BLOCK = 1 << 20
"""Values :func:`_check_inputs` tests at a time."""


@dataclass
class _InnovationSums:
    """The innovations' statistics gathered a chunk at a time (so that no array of all
    readings' innovations is needed): NIS per reading, written to ``file`` in reading order
    (NaN where unused), count, sum and log-likelihood of the used."""

    file: BinaryIO
    count: int = 0
    total: float = 0.0
    log_likelihood: float = 0.0

    def add(self, first: int, nu: np.ndarray, s: np.ndarray, skip: np.ndarray) -> None:
        """The innovations ``nu`` (deg) and their variances ``s`` (deg²) of the readings from
        ``first`` on; ``skip`` marks those left out (impacts)."""
        used = np.isfinite(s) & ~skip
        s_used = s[used]
        ratio = np.square(nu[used]) / s_used
        nis = np.full(nu.size, np.nan)
        nis[used] = ratio
        self.file.seek(first * nis.itemsize)
        nis.tofile(self.file)
        self.count += int(used.sum())
        self.total += float(ratio.sum())
        self.log_likelihood += float(-0.5 * np.sum(np.log(2.0 * math.pi * s_used) + ratio))


_EXPAND_BLOCK = 1 << 20
"""Events whose NIS :func:`_innovation_stats` lays out at a time."""


def _innovation_stats(read: np.ndarray, sums: _InnovationSums, spill_dir: str | Path | None) -> InnovationStats:
    """Statistics of the innovations ``sums`` gathered of the valid readings, which ``read``
    marks among the input events. The NIS per event is mapped from a file (of ``sums``, or
    laid out in a new one in ``spill_dir`` when some events have no reading), read from disk
    only where it is looked at: a day's readings are tens of MB a track."""
    source = sums.file
    if not read.all():
        source = tempfile.TemporaryFile(dir=spill_dir)
        sums.file.seek(0)
        for a in range(0, read.size, _EXPAND_BLOCK):
            here = read[a : a + _EXPAND_BLOCK]
            block = np.full(here.size, np.nan)
            block[here] = np.fromfile(sums.file, dtype=np.float64, count=int(np.count_nonzero(here)))
            block.tofile(source)
    source.flush()
    # (the mapping holds its own handle on the file: it stays readable after the file is closed)
    nis = np.memmap(source, dtype=np.float64, mode="r", shape=(read.size,))
    if source is not sums.file:
        source.close()
    count, ll = sums.count, sums.log_likelihood
    tail = (1.0 - NIS_CONFIDENCE) / 2.0
    # the χ²(count) quantiles (scipy.stats' chi2.ppf, whose import costs a second at start-up;
    # scipy.special itself imported here: the pipeline's planning needs only the settings above)
    from scipy.special import gammaincinv

    band = (float(2.0 * gammaincinv(count / 2.0, tail) / count),
            float(2.0 * gammaincinv(count / 2.0, 1.0 - tail) / count))
    mean = sums.total / count if count else float("nan")
    return InnovationStats(nis, count, mean, band, ll)


def estimate_cam(
    event_t: np.ndarray,
    event_deg: np.ndarray,
    tick_t: np.ndarray,
    settings: KalmanSettings | None = None,
) -> CamEstimate:
    """Cam position and velocity at the ticks ``tick_t`` (s, increasing) from the readings
    ``event_deg`` (deg; NaN = missing, skipped) taken at the crank-event times ``event_t``
    (s, increasing). ``settings`` None → ``KalmanSettings()``: every noise setting from the
    data (rule in :mod:`vctlog.estimate.noise`). Needs at least 5 valid readings.
    """
    with track_cam(event_t, event_deg, tick_t, settings) as track:
        est = track.estimate(0, track.ticks)
    # (in memory, as an estimate of this size is; the track maps the NIS from its file)
    return replace(est, innovations=replace(est.innovations, nis=np.array(est.innovations.nis)))


CHUNK_TICKS = 1 << 16
"""Ticks per chunk of :func:`track_cam`'s pass (~11 min of 10 ms ticks): with the readings
between them ~100 000 nodes, whose filtered states take ~5 MB (cv) to ~10 MB (ca)."""

_TICK_ROW = np.dtype([("mean", "f8", 2), ("var", "f8", 2), ("noise_factor", "f8"), ("valid", "?"),
                      ("at_stop", "?")])
"""What :class:`CamTrack` keeps of a tick: position and velocity, their variances, and what the
tick takes from the interval between readings it lies in (its step's process noise factor, its
gap, its stop flag), so that the track holds nothing of the readings in memory."""


@dataclass(frozen=True)
class _ChunkLayout:
    """Where a chunk of :func:`track_cam` starts among the readings and the ticks, and where
    its readings and its ticks lie among its nodes."""

    first_reading: int
    first_tick: int
    readings: np.ndarray
    ticks: np.ndarray
    next_reading: np.ndarray
    """For each tick, the reading at or after it, which closes the interval it lies in."""


@dataclass(frozen=True)
class CamTrack:
    """The estimate of :func:`estimate_cam` at every tick, kept in a temporary file and read
    back a stretch of ticks at a time (:meth:`estimate`); what :func:`track_cam` gives.

    ``settings`` and ``innovations`` are the whole recording's, as in :class:`CamEstimate`
    (the NIS per event mapped from a temporary file, read from disk where it is looked at);
    ``ticks`` counts the ticks; ``inside`` (first, end) is the range of ticks between the first
    and the last reading, the only ones with estimates.
    """

    settings: KalmanSettings
    innovations: InnovationStats = field(repr=False)
    ticks: int
    inside: tuple[int, int]
    _tick_t: np.ndarray | StoredColumn = field(repr=False)
    _store: BinaryIO = field(repr=False)

    def estimate(self, start: int, stop: int) -> CamEstimate:
        """The estimate at ticks ``start`` to ``stop - 1``, as :func:`estimate_cam` gives it
        for all of them (NaN outside :attr:`inside`)."""
        if self._store.closed:
            raise ValueError("the track's block has ended: read its estimates inside it")
        start, stop = max(start, 0), min(stop, self.ticks)
        n = max(stop - start, 0)
        i0, i1 = self.inside
        lo, hi = max(start, i0), min(stop, i1)
        kept = np.zeros(n, dtype=_TICK_ROW)
        kept["mean"] = kept["var"] = kept["noise_factor"] = np.nan
        if hi > lo:
            self._store.seek((lo - i0) * _TICK_ROW.itemsize)
            kept[lo - start : hi - start] = np.fromfile(self._store, dtype=_TICK_ROW, count=hi - lo)
        return CamEstimate(
            t_s=self._tick_t[start:stop],
            position_deg=kept["mean"][:, 0].copy(),
            velocity_deg_s=kept["mean"][:, 1].copy(),
            position_std_deg=np.sqrt(kept["var"][:, 0]),
            velocity_std_deg_s=np.sqrt(kept["var"][:, 1]),
            valid=kept["valid"].copy(),
            at_stop=kept["at_stop"].copy(),
            noise_factor=kept["noise_factor"].copy(),
            settings=self.settings,
            innovations=self.innovations,
        )


@contextmanager
def track_cam(
    event_t: np.ndarray,
    event_deg: np.ndarray,
    tick_t: np.ndarray | StoredColumn,
    settings: KalmanSettings | None = None,
    chunk_ticks: int | None = None,
    spill_dir: str | Path | None = None,
) -> Iterator[CamTrack]:
    """:func:`estimate_cam` for a long recording: the estimate at every tick, in memory that
    holds the readings and one chunk of ``chunk_ticks`` ticks (None: :data:`CHUNK_TICKS`), not
    the ticks' estimates.

    The noise settings come from the readings as a whole (as in :func:`estimate_cam`); then the
    filter runs over readings and ticks chunk by chunk and the smoother back (each chunk's nodes
    built afresh on each way), and the ticks' estimates and the readings' NIS go to temporary
    files, deleted when the block ends (the NIS mapped from its file while it is read); the
    temporary files are in ``spill_dir`` (None: the system's temporary folder). ``tick_t`` may be
    a column left in its file (:class:`~vctlog.recording.stored.StoredColumn`). The numbers are
    :func:`estimate_cam`'s, bit for bit, wherever the chunks are cut (the innovations'
    log-likelihood and mean NIS, summed a chunk at a time, within rounding).
    """
    settings = KalmanSettings() if settings is None else settings
    chunk_ticks = CHUNK_TICKS if chunk_ticks is None else chunk_ticks
    if chunk_ticks < 1:
        raise ValueError(f"chunk_ticks must be ≥ 1, got {chunk_ticks}")
    event_t = np.asarray(event_t, dtype=np.float64)
    event_deg = np.asarray(event_deg, dtype=np.float64)
    if not isinstance(tick_t, StoredColumn):
        tick_t = np.ascontiguousarray(tick_t, dtype=np.float64)
    _check_inputs(event_t, event_deg, tick_t)
    read = np.isfinite(event_deg)
    count = int(np.count_nonzero(read))
    if count < 5:
        raise ValueError(f"need at least 5 valid readings, got {count}")
    # (a long recording's arrays are tens of MB: with no reading missing, the events' own serve)
    ev_t, ev_z = (event_t, event_deg) if count == read.size else (event_t[read], event_deg[read])
    del event_deg  # (the readings go on as ev_z)
    # (scipy's optimisers with it: imported by the runs, not by the settings' users)
    from vctlog.estimate.noise import adaptive_process_noise, process_noise_ml, quantisation_step, sensor_noise_std

    quant = quantisation_step(ev_z) if settings.quant_deg is None else settings.quant_deg
    sensor = sensor_noise_std(ev_t, ev_z, quant) if settings.sensor_std_deg is None else settings.sensor_std_deg
    used = replace(settings, sensor_std_deg=sensor, quant_deg=quant)
    R = used.meas_var_deg2

    if settings.end_stops:
        stops = detect_end_stops(
            ev_z, STOP_TOL_SIGMAS * math.sqrt(R), settings.stop_min_events, settings.end_stop_levels_deg
        )
        at_stop_ev, impact, levels = stops.at_stop, stops.impact, stops.levels_deg
    else:
        at_stop_ev = impact = np.zeros(ev_z.size, dtype=bool)
        levels = None

    model = settings.model
    d = STATE_DIM[model]
    kick_var = np.square(KICK_STD[:d])
    x0, P0 = initial_state(model, ev_z[0], R, PRIOR_DERIVATIVE_STD)
    q = settings.process_noise
    readings = NodeSequence(model, ev_t, ev_z, impact, x0, P0, R, kick_var)
    if q is None and settings.adaptive_noise:
        q, factors = adaptive_process_noise(readings, spill_dir)
    else:
        q = process_noise_ml(readings) if q is None else q
        factors = np.ones(ev_t.size)
    del readings
    used = replace(used, process_noise=q, end_stop_levels_deg=levels)

    # the ticks between the first and the last reading, cut in chunks; each chunk takes the
    # readings up to its last tick (the last one the rest), so that the chunks in turn are the
    # time order one sort of all nodes gives, a reading before a tick at the same instant
    i0 = int(tick_t.searchsorted(ev_t[0], side="left"))
    i1 = int(tick_t.searchsorted(ev_t[-1], side="right"))
    tick_bounds = np.append(np.arange(i0, i1, chunk_ticks), i1) if i1 > i0 else np.array([i0, i0])
    reading_bounds = np.searchsorted(ev_t, np.array([tick_t[k - 1] for k in tick_bounds[1:-1]]), side="right")
    reading_bounds = np.concatenate([[0], reading_bounds, [ev_t.size]])

    def chunk(k: int) -> NodeChunk:
        (a, b), (r0, r1) = tick_bounds[k : k + 2], reading_bounds[k : k + 2]
        ticks = tick_t[a:b]
        times = np.concatenate([ev_t[r0:r1], ticks])
        order = np.argsort(times, kind="stable")
        where = np.empty(order.size, dtype=np.int64)
        where[order] = np.arange(order.size)
        nxt = np.searchsorted(ev_t, ticks, side="left")
        return NodeChunk(
            t=times[order],
            z=np.concatenate([ev_z[r0:r1], np.full(ticks.size, np.nan)])[order],
            kick=np.concatenate([impact[r0:r1], np.zeros(ticks.size, dtype=bool)])[order],
            q=q * np.concatenate([factors[r0:r1], factors[nxt]])[order],
            layout=_ChunkLayout(first_reading=int(r0), first_tick=int(a), readings=where[: r1 - r0],
                                ticks=where[r1 - r0 :], next_reading=nxt),
        )

    def innovations(c: NodeChunk, nu: np.ndarray, s: np.ndarray) -> None:
        first, at = c.layout.first_reading, c.layout.readings
        sums.add(first, nu[at], s[at], impact[first : first + at.size])

    with tempfile.TemporaryFile(dir=spill_dir) as store, tempfile.TemporaryFile(dir=spill_dir) as nis_file:
        sums = _InnovationSums(nis_file)

        def states(c: NodeChunk, x: np.ndarray, P: np.ndarray, *_energies) -> None:
            at, nxt = c.layout.ticks, c.layout.next_reading
            rows = np.empty(at.size, dtype=_TICK_ROW)
            rows["mean"] = x[at, :2]
            rows["var"] = np.stack([P[at, 0, 0], P[at, 1, 1]], axis=1)
            # the interval (previous reading, next reading] a tick lies in gives its gap, its
            # stop flag and its step's process noise
            ticks, closing, opening = c.t[at], ev_t[nxt], ev_t[np.maximum(nxt - 1, 0)]
            rows["valid"] = ~((closing - opening > settings.gap_s) & (ticks < closing))
            rows["at_stop"] = at_stop_ev[nxt]
            rows["noise_factor"] = factors[nxt]
            store.seek((c.layout.first_tick - i0) * _TICK_ROW.itemsize)
            rows.tofile(store)

        run_chunks(model, chunk, tick_bounds.size - 1, x0, P0, R, kick_var, settings.smoother,
                   innovations=innovations, states=states, spill_dir=spill_dir)
        stats = _innovation_stats(read, sums, spill_dir)
        # The block stays open while the estimates are read, and this frame with it: what the
        # reads do not need goes now (per actuator, six arrays of the readings' length, some
        # 130 MB at 24 h; the other actuator's run comes while this one waits).
        del event_t, read, ev_t, ev_z, impact, at_stop_ev, factors, sums
        yield CamTrack(
            settings=used,
            innovations=stats,
            ticks=tick_t.size,
            inside=(i0, i1),
            _tick_t=tick_t,
            _store=store,
        )
