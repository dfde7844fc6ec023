"""The public Python API: from a bench file (or two polars frames) to fits, models and replays.

Every function here is a thin layer over the same internals the ``vctlog`` commands and the
nightly stages run, so a notebook and the command line give the same tables. The numerics run
with one BLAS thread (:func:`single_blas_thread`): they are many small solves, which a
multi-threaded BLAS makes far slower, and this holds for library users as it does for the CLI.

Heavy modules (polars, numba, rerun) are imported inside the functions, so ``import vctlog``
stays fast.
"""

from __future__ import annotations

import functools
import hashlib
import io
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    import polars as pl

    from vctlog.channels import ChannelSource, Channels, ChannelsFile, SpilledChannels
    from vctlog.control.replay import ReplayResults, ReplaySettings, StepResponse
    from vctlog.control.tuning import TunedController, TuningSettings
    from vctlog.estimate import KalmanSettings
    from vctlog.identify import IdentifySettings
    from vctlog.model import ActuatorModel
    from vctlog.pipeline.runner import RunSummary
    from vctlog.recording import ChannelMap, Recording, ValidationSettings
    from vctlog.sim import Simulation
    from vctlog.viz import LogSettings

_F = TypeVar("_F", bound=Callable[..., Any])


def single_blas_thread(func: _F) -> _F:
    """Run ``func`` with BLAS limited to one thread (restored afterwards).

    Parameters
    ----------
    func : callable
        A function whose numerics are many small linear-algebra solves.

    Returns
    -------
    callable
        ``func`` wrapped in :func:`threadpoolctl.threadpool_limits` (1 thread, BLAS only).

    Examples
    --------
    >>> import numpy as np
    >>> from threadpoolctl import threadpool_info
    >>> @single_blas_thread
    ... def blas_threads():
    ...     return {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}
    >>> _ = np.linalg.solve(np.eye(2), np.ones(2))  # BLAS loaded
    >>> blas_threads()
    {1}
    """

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def _channels_path(path: str | Path) -> Path:
    """``path`` itself, or the channels file in it when it is a folder."""
    from vctlog.outputs import CHANNELS

    path = Path(path)
    return path / CHANNELS if path.is_dir() else path


def _settings(cls: type, given: Any, overrides: Mapping[str, Any]) -> Any:
    """``given`` (or the defaults of ``cls``) with the keyword ``overrides`` applied."""
    base = cls() if given is None else given
    if not isinstance(base, cls):
        raise TypeError(f"settings must be a {cls.__name__}, got {type(base).__name__}")
    return replace(base, **overrides) if overrides else base


# -- recordings -----------------------------------------------------------------------------------

def read_recording(
    path: str | Path,
    *,
    channel_map: ChannelMap | str | Path | None = None,
    validation: ValidationSettings | None = None,
    store: str | Path | None = None,
) -> Recording:
    """Read and validate a bench recording.

    Parameters
    ----------
    path : str or Path
        An ``.mf4`` file, either file of a ``.crank``/``.ctrl`` pair (CSV or Parquet), or the
        pair's stem.
    channel_map : ChannelMap, str or Path, optional
        A channel map (or the path of its TOML file) for a file in a test cell's own channel
        names; None when the file uses vctlog's names.
    validation : ValidationSettings, optional
        Limits on plausible values and dropouts (defaults when None).
    store : str or Path, optional
        A folder to keep the rasters in, on disk instead of in memory (some 27 MB an hour):
        for a long recording, which :func:`ingest_recording` then estimates and writes with
        memory that hardly grows with its length. A Parquet pair is read a column at a time
        from its files. The folder is the caller's to remove once done; ``.to_frame()`` of a
        raster brings it into memory (for :func:`write_recording`, say).

    Returns
    -------
    Recording
        The validated crank and ctrl rasters (``.crank``, ``.ctrl``: polars frames, or with
        ``store`` :class:`vctlog.recording.StoredFrame`, which read their rows from disk) and
        the header (``.meta``); short dropouts are bridged and flagged in ``bridged``.

    Raises
    ------
    vctlog.errors.BadRecording
        When the file cannot be used; the message names the file and the reason.

    Examples
    --------
    >>> import tempfile, vctlog
    >>> sim = vctlog.simulate(duration_s=10.0, seed=3, plant="simplified", actuators=("inlet",))
    >>> folder = tempfile.mkdtemp()
    >>> written = vctlog.write_recording(sim.recording, f"{folder}/bench_01", "csv")
    >>> rec = vctlog.read_recording(f"{folder}/bench_01")
    >>> rec.actuators, rec.meta.stem, round(rec.duration_s)
    (('inlet',), 'bench_01', 10)
    """
    from vctlog.recording import ChannelMap, ValidationSettings, load_channel_map
    from vctlog.recording import read_recording as _read

    if channel_map is not None and not isinstance(channel_map, ChannelMap):
        channel_map = load_channel_map(Path(channel_map))
    return _read(path, validation or ValidationSettings(), channel_map, store=store)


def recording_from_frames(
    crank: pl.DataFrame,
    ctrl: pl.DataFrame,
    *,
    name: str = "recording",
    engine_id: str | None = None,
    bench_id: str | None = None,
    started_at: datetime | None = None,
    validation: ValidationSettings | None = None,
) -> Recording:
    """Build a recording from two polars frames, validated as a file would be.

    Parameters
    ----------
    crank : polars.DataFrame
        One row per 180° crank event: ``time_s`` (s), ``crank_deg`` (cumulative, deg),
        ``engine_speed_rpm`` and the measured cam timing ``ivo_deg`` and/or ``evo_deg`` (crank
        deg, null or NaN where a reading dropped out).
    ctrl : polars.DataFrame
        One row per 10 ms controller tick: ``time_s``, ``map_kpa``, ``oil_temp_c`` and, per
        actuator, ``ivo_ref_deg``/``ivo_duty`` or ``evo_ref_deg``/``evo_duty`` (duty a
        fraction 0–1).
    name : str, default "recording"
        The recording's name, as the tables' ``recording`` column shows it.
    engine_id, bench_id : str, optional
        The ids the header would carry.
    started_at : datetime, optional
        Timezone-aware wall-clock start.
    validation : ValidationSettings, optional
        Limits on plausible values and dropouts (defaults when None).

    Returns
    -------
    Recording
        As :func:`read_recording` returns it; ``meta.sha256`` is a digest of the frames.

    Examples
    --------
    >>> import vctlog
    >>> sim = vctlog.simulate(duration_s=10.0, seed=3, plant="simplified", actuators=("inlet",))
    >>> crank = sim.recording.crank.drop("bridged")
    >>> ctrl = sim.recording.ctrl.drop("bridged")
    >>> rec = vctlog.recording_from_frames(crank, ctrl, name="bench_01", engine_id="E1")
    >>> rec.actuators, rec.meta.engine_id, rec.ctrl.height
    (('inlet',), 'E1', 1000)
    """
    import polars as pl

    from vctlog.recording import RecordingMeta, ValidationSettings
    from vctlog.recording.names import FileChannel
    from vctlog.recording.raw import Header, RawRecording
    from vctlog.recording.validate import validated

    def prepared(frame: pl.DataFrame) -> pl.DataFrame:
        frame = frame.drop("bridged", strict=False)
        return frame.with_columns(pl.col(c).cast(pl.Float64) for c in frame.columns)

    crank, ctrl = prepared(crank), prepared(ctrl)
    digest = hashlib.sha256()
    for frame in (crank, ctrl):
        buf = io.BytesIO()
        frame.write_ipc(buf)
        digest.update(buf.getvalue())
    source = Path(name)
    raw = RawRecording(
        crank=crank, ctrl=ctrl,
        crank_file=Path(f"{name} (crank frame)"), ctrl_file=Path(f"{name} (ctrl frame)"),
        header=Header(engine_id=engine_id, bench_id=bench_id, started_at=started_at),
        crank_found=tuple(FileChannel(c) for c in crank.columns),
        ctrl_found=tuple(FileChannel(c) for c in ctrl.columns),
    )
    meta = RecordingMeta(source=source, sha256=digest.hexdigest(), engine_id=engine_id,
                         bench_id=bench_id, started_at=started_at)
    return validated(raw, meta, validation or ValidationSettings())


def simulate(**config: Any) -> Simulation:
    """Simulate a bench test: the recording it logs and the truth behind it.

    Parameters
    ----------
    **config
        Fields of :class:`vctlog.sim.SimConfig`: ``scenario`` (``"steps"``: 100 s hot;
        ``"warmup"``: oil 20 → 90 °C over 900 s), ``duration_s``, ``seed``, ``rpm``, ``plant``
        (``"physics"`` or ``"simplified"``), ``actuators``, ``dropout_rate``, ``engine_id``.

    Returns
    -------
    vctlog.sim.Simulation
        ``.recording`` (a :class:`Recording`) and ``.truth`` (delays, time constants, null
        duties and static maps of the simulated actuators).

    Examples
    --------
    >>> import vctlog
    >>> sim = vctlog.simulate(duration_s=10.0, seed=1, plant="simplified", actuators=("inlet",))
    >>> sim.recording.actuators
    ('inlet',)
    >>> round(sim.truth.actuators["inlet"].transport_delay_s, 3)
    0.03
    """
    from vctlog.sim import SimConfig
    from vctlog.sim import simulate as _simulate

    if "actuators" in config:
        config["actuators"] = tuple(config["actuators"])
    return single_blas_thread(_simulate)(SimConfig(**config))


def write_recording(recording: Recording, stem: str | Path, fmt: str = "mf4") -> list[Path]:
    """Write a recording as a bench file.

    Parameters
    ----------
    recording : Recording
        What to write.
    stem : str or Path
        Output path without extension (``recordings/bench_01``).
    fmt : {"mf4", "parquet", "csv"}, default "mf4"
        An MDF4 file, or a ``.crank``/``.ctrl`` pair.

    Returns
    -------
    list of Path
        The files written.

    Examples
    --------
    >>> import tempfile, vctlog
    >>> sim = vctlog.simulate(duration_s=10.0, seed=3, plant="simplified", actuators=("inlet",))
    >>> paths = vctlog.write_recording(sim.recording, f"{tempfile.mkdtemp()}/b", "parquet")
    >>> sorted(p.name for p in paths)
    ['b.crank.parquet', 'b.ctrl.parquet', 'b.meta.json']
    """
    from vctlog.recording import write_recording as _write

    return _write(recording, Path(stem), fmt)


# -- channels ---------------------------------------------------------------------------------------

@single_blas_thread
def estimate_channels(recording: Recording, settings: KalmanSettings | None = None,
                      **kwargs: Any) -> Channels:
    """Estimate each actuator's position and velocity (Kalman filter) on the 10 ms ticks.

    Parameters
    ----------
    recording : Recording
        From :func:`read_recording` or :func:`recording_from_frames`.
    settings : KalmanSettings, optional
        The estimator's settings; defaults when None.
    **kwargs
        Fields of :class:`vctlog.estimate.KalmanSettings` to override.

    Returns
    -------
    vctlog.channels.Channels
        ``.actuators`` (``inlet``/``exhaust`` → a polars frame with ``t_s``,
        ``position_deg``, ``velocity_deg_s``, its σ, ``reference_deg``, ``duty``, ``valid``…),
        ``.engine``, ``.crank`` and ``.metadata``: what ``vctlog ingest`` writes to
        ``channels.mcap``.

    Examples
    --------
    >>> import vctlog
    >>> rec = vctlog.simulate(duration_s=10.0, seed=3, plant="simplified", actuators=("inlet",)).recording
    >>> ch = vctlog.estimate_channels(rec)
    >>> frame = ch.actuators["inlet"]
    >>> frame.height == rec.ctrl.height, "velocity_deg_s" in frame.columns
    (True, True)
    """
    from vctlog.estimate import KalmanSettings
    from vctlog.ingest import channel_frames

    return channel_frames(recording, _settings(KalmanSettings, settings, kwargs))


@single_blas_thread
def ingest_recording(recording: Recording, path: str | Path, settings: KalmanSettings | None = None, *,
                     keep: bool = False, spill: str | Path | None = None,
                     **kwargs: Any) -> Channels | SpilledChannels | None:
    """Estimate the channels (as :func:`estimate_channels`) and write them to a
    ``channels.mcap`` (as :func:`write_channels`) piece by piece, so that memory holds the
    recording and one 10-minute piece of its channels, not all of them: what ``vctlog ingest``
    and the nightly do.

    Parameters
    ----------
    recording : Recording
        From :func:`read_recording` or :func:`recording_from_frames`.
    path : str or Path
        The file to write, or a folder to write its ``channels.mcap`` into. The file appears
        complete or not at all.
    settings : KalmanSettings, optional
        The estimator's settings; defaults when None.
    keep : bool, default False
        Also keep the channels in memory, as written.
    spill : str or Path, optional
        An existing folder to spill the channels into as well (Arrow IPC files, about the
        channels file's size), which later steps go through as they would the file but without
        parsing its JSON; the folder is the caller's to delete. Not with ``keep``.
    **kwargs
        Fields of :class:`vctlog.estimate.KalmanSettings` to override.

    Returns
    -------
    vctlog.channels.Channels, vctlog.channels.SpilledChannels or None
        With ``keep``, the channels as :func:`write_channels` returns them; with ``spill``,
        the spilled channels (``.pieces()`` as :meth:`~vctlog.channels.ChannelsFile.pieces`);
        else None (go through the file with :func:`open_channels`).

    Examples
    --------
    >>> import tempfile, vctlog
    >>> rec = vctlog.simulate(duration_s=30.0, plant="simplified", actuators=("inlet",)).recording
    >>> folder = tempfile.mkdtemp()
    >>> vctlog.ingest_recording(rec, folder)
    >>> opened = vctlog.open_channels(folder)
    >>> opened.ticks == {"inlet": rec.ctrl.height}, [p.actuators["inlet"].height for p in opened.pieces(20.0)]
    (True, [2000, 1000])
    """
    from vctlog.estimate import KalmanSettings
    from vctlog.ingest import ingest_recording as _ingest

    return _ingest(recording, _channels_path(path), _settings(KalmanSettings, settings, kwargs), keep=keep,
                   spill=spill)


def read_channels(path: str | Path, *, start_s: float | None = None, end_s: float | None = None) -> Channels:
    """Read a ``channels.mcap`` that ``vctlog ingest`` or the nightly wrote, whole or a stretch.

    Parameters
    ----------
    path : str or Path
        The ``channels.mcap`` file, or the folder holding it.
    start_s, end_s : float, optional
        Only the messages with ``start_s <= t_s < end_s`` (s since the recording's start;
        None: open). Only the file's chunks that hold the stretch are read, so that memory
        follows the stretch, not the file.

    Returns
    -------
    vctlog.channels.Channels
        As :func:`estimate_channels` returns it.

    Examples
    --------
    >>> import tempfile, vctlog
    >>> from vctlog.channels import write_channels
    >>> sim = vctlog.simulate(duration_s=10.0, plant="simplified", actuators=("inlet",))
    >>> ch = vctlog.estimate_channels(sim.recording)
    >>> folder = tempfile.mkdtemp()
    >>> _ = write_channels(f"{folder}/channels.mcap", actuators=ch.actuators, engine=ch.engine,
    ...                    crank=ch.crank, metadata=ch.metadata, start_ns=ch.start_ns)
    >>> list(vctlog.read_channels(folder).actuators)
    ['inlet']
    >>> vctlog.read_channels(folder, start_s=2.0, end_s=3.0).actuators["inlet"]["t_s"].min()
    2.0
    """
    from vctlog.channels import read_channels as _read

    return _read(_channels_path(path), start_s=start_s, end_s=end_s)


def open_channels(path: str | Path) -> ChannelsFile:
    """Open a ``channels.mcap`` to go through it piece by piece, in memory that does not grow
    with the recording (what the nightly's stages do with long recordings).

    Parameters
    ----------
    path : str or Path
        The ``channels.mcap`` file, or the folder holding it.

    Returns
    -------
    vctlog.channels.ChannelsFile
        Its actuators, metadata and start at once; :meth:`~vctlog.channels.ChannelsFile.pieces`
        reads consecutive stretches of it in one pass.

    Examples
    --------
    >>> import tempfile, vctlog
    >>> sim = vctlog.simulate(duration_s=25.0, plant="simplified", actuators=("inlet",))
    >>> folder = tempfile.mkdtemp()
    >>> _ = vctlog.write_channels(vctlog.estimate_channels(sim.recording), folder)
    >>> [p.actuators["inlet"]["t_s"].min() for p in vctlog.open_channels(folder).pieces(10.0)]
    [0.0, 10.0, 20.0]
    """
    from vctlog.channels import open_channels as _open

    return _open(_channels_path(path))


def write_channels(channels: Channels, path: str | Path) -> Channels:
    """Write channels to a ``channels.mcap`` (what ``vctlog ingest`` writes).

    Parameters
    ----------
    channels : vctlog.channels.Channels
        From :func:`estimate_channels` (or :func:`read_channels`).
    path : str or Path
        The file to write, or a folder to write its ``channels.mcap`` into. The file appears
        complete or not at all.

    Returns
    -------
    vctlog.channels.Channels
        The channels as :func:`read_channels` will read them back from the file (conformed to
        its schemas: NaN in nullable fields as null, rows in the file's order), so that what
        follows can go on without reading the file.

    Examples
    --------
    >>> import tempfile, vctlog
    >>> sim = vctlog.simulate(duration_s=5.0, plant="simplified", actuators=("exhaust",))
    >>> folder = tempfile.mkdtemp()
    >>> written = vctlog.write_channels(vctlog.estimate_channels(sim.recording), folder)
    >>> back = vctlog.read_channels(folder)
    >>> list(back.actuators), back.actuators["exhaust"].equals(written.actuators["exhaust"])
    (['exhaust'], True)
    """
    from vctlog.channels import write_channels as _write

    return _write(_channels_path(path), actuators=channels.actuators,
                  engine=channels.engine, crank=channels.crank, metadata=channels.metadata,
                  start_ns=channels.start_ns)


# -- identification -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Identification:
    """The identified windows of one recording.

    Parameters
    ----------
    fits : polars.DataFrame
        The fits table: one row per actuator and window, the model's parameters (``u0``,
        ``a1``, ``a2``, ``b1``, ``b2``, ``u_lo``, ``u_hi``, ``M``, ``td_s``) and their σ, the
        fits in % of the nonlinear and of the linear model (``fit_valid_pct``,
        ``fit_valid_linear_pct``), ``status`` and the drift columns.
    models : Mapping[tuple[str, float], ActuatorModel]
        ``(actuator, t_start_s)`` → the window's model, for the windows whose status is ``ok``.
    channels : vctlog.channels.Channels, ChannelsFile or SpilledChannels
        The channels the windows were fitted on: in memory, their file opened
        (:func:`open_channels`), or spilled (:func:`ingest_recording`), to be gone through
        piece by piece.
    settings : IdentifySettings or None
        The settings used; None for a fits table read back from a file, which does not keep
        them.

    Examples
    --------
    >>> import vctlog
    >>> rec = vctlog.simulate(duration_s=30.0, seed=2, plant="simplified", actuators=("inlet",)).recording
    >>> ident = vctlog.identify_recording(rec, window_s=20.0, hop_s=10.0)
    >>> ident.fits.select("actuator", "t_start_s", "status").rows()
    [('inlet', 0.0, 'ok'), ('inlet', 10.0, 'ok')]
    >>> model = ident.model("inlet")
    >>> 0.01 < model.td_s < 0.05 and 0.0 < model.f.u0 < 1.0
    True
    """

    fits: pl.DataFrame
    models: Mapping[tuple[str, float], ActuatorModel]
    channels: ChannelSource
    settings: IdentifySettings | None

    @classmethod
    def from_fits(cls, fits: pl.DataFrame, channels: ChannelSource,
                  settings: IdentifySettings | None = None) -> Identification:
        """The identification a fits table describes, with a model per ``ok`` window.

        Parameters
        ----------
        fits : polars.DataFrame
            A fits table, e.g. ``fits.parquet`` as ``vctlog identify`` wrote it.
        channels : vctlog.channels.Channels, ChannelsFile or SpilledChannels
            The channels it was fitted on, in memory, their file opened (:func:`open_channels`)
            or spilled: :func:`replay` goes through them piece by piece.
        settings : IdentifySettings, optional
            The settings it was fitted with, when known.

        Returns
        -------
        Identification

        Raises
        ------
        vctlog.errors.UsageError
            When the table lacks a column a model needs.

        Examples
        --------
        >>> import vctlog
        >>> rec = vctlog.simulate(duration_s=30.0, seed=2, plant="simplified", actuators=("inlet",)).recording
        >>> ident = vctlog.identify_recording(rec, window_s=20.0, hop_s=10.0)
        >>> again = vctlog.Identification.from_fits(ident.fits, ident.channels)
        >>> again.model("inlet", 10.0) == ident.model("inlet", 10.0), again.settings
        (True, None)
        """
        from vctlog.control.replay import fitted_windows

        models = {(w.actuator, float(w.t_start_s)): w.model for w in fitted_windows(fits)}
        return cls(fits=fits, models=models, channels=channels, settings=settings)

    def model(self, actuator: str = "inlet", t_start_s: float | None = None) -> ActuatorModel:
        """The model of one window.

        Parameters
        ----------
        actuator : str, default "inlet"
            ``inlet`` or ``exhaust``.
        t_start_s : float, optional
            The window's start (s); None for the actuator's first identified window.

        Returns
        -------
        ActuatorModel
            Static map ``f``, time constant ``M`` (s) and delay ``td_steps`` (ticks of 10 ms).

        Raises
        ------
        KeyError
            When that window was not identified (its status is not ``ok``).

        Examples
        --------
        >>> import vctlog
        >>> rec = vctlog.simulate(duration_s=30.0, seed=2, plant="simplified", actuators=("inlet",)).recording
        >>> ident = vctlog.identify_recording(rec, window_s=20.0, hop_s=10.0)
        >>> ident.model("inlet", 0.0) is ident.model("inlet")
        True
        """
        starts = sorted(t for a, t in self.models if a == actuator)
        if t_start_s is None:
            if not starts:
                raise KeyError(f"no identified window of {actuator!r}")
            t_start_s = starts[0]
        try:
            return self.models[(actuator, float(t_start_s))]
        except KeyError:
            raise KeyError(f"no identified window of {actuator!r} starting at {t_start_s} s "
                           f"(identified: {starts})") from None


@single_blas_thread
def identify_recording(data: Recording | ChannelSource, settings: IdentifySettings | None = None, *,
                       kalman: KalmanSettings | None = None, name: str | None = None,
                       progress: Callable[[int], None] | None = None, **kwargs: Any) -> Identification:
    """Identify the simplified actuator model on sliding windows of a recording.

    Parameters
    ----------
    data : Recording, vctlog.channels.Channels, ChannelsFile or SpilledChannels
        A recording (its channels are estimated first, with ``kalman``) or channels already
        estimated, in memory, their file opened (:func:`open_channels`) or spilled: they are gone
        through once, piece by piece, each window fitted as its piece comes in, with the same
        fits either way.
    settings : IdentifySettings, optional
        The identifier's settings; defaults when None.
    kalman : KalmanSettings, optional
        The estimator's settings when ``data`` is a recording.
    name : str, optional
        The ``recording`` column of the fits table; default the recording's source file stem.
    progress : callable, optional
        Called with 1 after each window is fitted.
    **kwargs
        Fields of :class:`vctlog.identify.IdentifySettings` to override, e.g. ``window_s``,
        ``hop_s`` (s), ``method`` (``"direct"`` or ``"projection"``).

    Returns
    -------
    Identification
        The fits table and a model per identified window.

    Examples
    --------
    >>> import vctlog
    >>> from vctlog.identify import IdentifySettings
    >>> rec = vctlog.simulate(duration_s=30.0, seed=2, plant="simplified", actuators=("inlet",)).recording
    >>> ident = vctlog.identify_recording(rec, IdentifySettings(window_s=20.0), hop_s=10.0)
    >>> ident.settings.window_s, ident.settings.hop_s
    (20.0, 10.0)
    >>> row = ident.fits.row(0, named=True)
    >>> row["fit_valid_pct"] > row["fit_valid_linear_pct"]
    True
    """
    from vctlog.identify import IdentifySettings
    from vctlog.recording import Recording
    from vctlog.workflow import fits_table

    settings = _settings(IdentifySettings, settings, kwargs)
    channels = estimate_channels(data, kalman) if isinstance(data, Recording) else data
    return Identification.from_fits(fits_table(channels, settings, recording=name, progress=progress),
                                    channels, settings)


# -- controllers --------------------------------------------------------------------------------

@single_blas_thread
def design_controllers(model: ActuatorModel, settings: TuningSettings | None = None,
                       **kwargs: Any) -> dict[str, TunedController]:
    """Tune the linear PID and the NLI-PID (PID on the inverted static map) on a model.

    Each design is the fastest that meets the gain and phase margins of ``settings`` with the
    loop's delay (transport delay, hold and the age of the crank-angle readings).

    Parameters
    ----------
    model : ActuatorModel
        An identified model (:meth:`Identification.model`).
    settings : TuningSettings, optional
        Margin targets and the loop's timing; defaults when None.
    **kwargs
        Fields of :class:`vctlog.control.tuning.TuningSettings` to override.

    Returns
    -------
    dict of str to TunedController
        ``"pid"`` and ``"nli_pid"`` (those the model admits) → gains (``.gains``), margins
        (``.margins``) and ``.build()`` for a fresh controller object.

    Examples
    --------
    >>> import vctlog
    >>> rec = vctlog.simulate(duration_s=30.0, seed=2, plant="simplified", actuators=("inlet",)).recording
    >>> model = vctlog.identify_recording(rec, window_s=20.0, hop_s=10.0).model("inlet")
    >>> designs = vctlog.design_controllers(model)
    >>> sorted(designs)
    ['nli_pid', 'pid']
    >>> targets = vctlog.TuningSettings().targets
    >>> all(d.margins.meets(*targets(name)[:2]) for name, d in designs.items())
    True
    """
    from vctlog.control.tuning import CONTROLLERS, TuningSettings, tune

    settings = _settings(TuningSettings, settings, kwargs)
    designs = {}
    for controller in CONTROLLERS:
        try:
            designs[controller] = tune(controller, model, settings)
        except ValueError:  # the model admits no such design (no slope at the operating duty)
            continue
    return designs


@single_blas_thread
def step_responses(design: TunedController, settings: ReplaySettings | None = None,
                   **kwargs: Any) -> tuple[StepResponse, ...]:
    """Replay a design's step tests on its own model.

    Parameters
    ----------
    design : TunedController
        From :func:`design_controllers`.
    settings : ReplaySettings, optional
        Step sizes, hold time, travel and engine speed of the replays; defaults when None.
    **kwargs
        Fields of :class:`vctlog.control.settings.ReplaySettings` to override.

    Returns
    -------
    tuple of StepResponse
        One per signed step (+size, −size for each size): ``t_s``, ``position_deg``, ``duty``
        and ``metrics`` (rise and settling time, overshoot).

    Examples
    --------
    >>> import vctlog
    >>> rec = vctlog.simulate(duration_s=30.0, seed=2, plant="simplified", actuators=("inlet",)).recording
    >>> model = vctlog.identify_recording(rec, window_s=20.0, hop_s=10.0).model("inlet")
    >>> pid = vctlog.design_controllers(model)["pid"]
    >>> [r.step_deg for r in vctlog.step_responses(pid, steps_deg=(10.0,))]
    [10.0, -10.0]
    """
    from vctlog.control.replay import ModelPlant, ReplaySettings, replay_steps

    settings = _settings(ReplaySettings, settings, kwargs)
    plant = ModelPlant(design.model, settings.travel_deg)
    return replay_steps(design.build, plant, duty0=design.model.f.u0, settings=settings)


@single_blas_thread
def replay(identification: Identification, settings: ReplaySettings | None = None, *,
           cross: bool = False, progress: Callable[[int], None] | None = None,
           traces_path: str | Path | None = None, **kwargs: Any) -> ReplayResults:
    """The replay table of an identification: both designs per window, replayed.

    Per identified window: the PID and the NLI-PID tuned on its model and replayed on it (and
    on the physical simulator with ``physics=True``), and the bench PI's closed-loop replay
    against the window's data. This is what ``vctlog replay`` writes. The identification's
    channels are gone through once, piece by piece, each window replayed as its piece comes
    in: the results are the same for channels in memory and for their file.

    Parameters
    ----------
    identification : Identification
        From :func:`identify_recording`.
    settings : ReplaySettings, optional
        How replays run; defaults when None.
    cross : bool, default False
        Also replay every window's designs on every other window's model of the same
        actuator (rows keyed by the plant's window, the design's in ``tuned_on_*``).
    progress : callable, optional
        Called with the number of identified windows after the replays, and again after the
        cross replays.
    traces_path : str or Path, optional
        Write the traces to this Parquet file (as ``replay_traces.parquet``) as the windows are
        replayed, instead of keeping them: ``.traces`` is then None. Their memory does not grow
        with the recording; a temporary file beside it holds the windows that wait for their
        turn in the fits table's order.
    **kwargs
        Fields of :class:`vctlog.control.settings.ReplaySettings` to override.

    Returns
    -------
    vctlog.control.replay.ReplayResults
        ``.table`` (one row per window, controller, plant and step: gains, margins, rise and
        settling times, overshoot) and ``.traces`` (the time series behind the table's own
        replays, not the cross ones; None with ``traces_path``).

    Examples
    --------
    >>> import vctlog
    >>> rec = vctlog.simulate(duration_s=30.0, seed=2, plant="simplified", actuators=("inlet",)).recording
    >>> ident = vctlog.identify_recording(rec, window_s=20.0, hop_s=10.0)
    >>> table = vctlog.replay(ident).table
    >>> sorted(set(table["controller"]))
    ['bench_pi', 'nli_pid', 'pid']
    """
    import polars as pl

    from vctlog.control.replay import (
        ReplayResults,
        ReplaySettings,
        cross_replays,
        fitted_windows,
        replay_results,
        traces_file,
    )

    settings = _settings(ReplaySettings, settings, kwargs)
    tick = progress or (lambda n: None)
    windows = fitted_windows(identification.fits)
    pieces = (piece.actuators for piece in identification.channels.pieces())
    if traces_path is None:
        results = replay_results(identification.fits, pieces, settings=settings)
    else:
        with traces_file(traces_path) as sink:
            results = replay_results(identification.fits, pieces, settings=settings, traces=sink,
                                     spill_dir=Path(traces_path).parent)
    tick(len(windows))
    if not cross:
        return results
    table = pl.concat([results.table, cross_replays(windows, settings=settings)])
    tick(len(windows))
    return ReplayResults(table=table, traces=results.traces)


# -- output -----------------------------------------------------------------------------------

@single_blas_thread
def log_rerun(identification: Identification | ChannelSource, path: str | Path | None = None, *,
              replay: ReplayResults | None = None, connect: str | None = None,
              name: str | None = None, settings: LogSettings | None = None,
              channels_file: str | None = None) -> Path | str:
    """Log a recording's channels, fits and replays to an ``.rrd`` file or a running viewer.

    Parameters
    ----------
    identification : Identification, vctlog.channels.Channels, ChannelsFile or SpilledChannels
        What to log: the channels (in memory, a file opened with :func:`open_channels`, or
        spilled by :func:`ingest_recording`; gone through piece by piece either way), and the
        fits when an identification is given.
    path : str or Path, optional
        The ``.rrd`` file to write (it appears complete or not at all).
    replay : ReplayResults, optional
        From :func:`replay`: adds the replay table and the step responses (left out when its
        ``.traces`` is None; a ``polars.LazyFrame`` such as ``pl.scan_parquet`` of
        ``replay_traces.parquet`` is read in batches).
    connect : str, optional
        A viewer's URL (``rerun+http://127.0.0.1:9876/proxy``) to stream to instead of ``path``.
    name : str, optional
        Shown in the viewer; default the recording's name.
    settings : vctlog.viz.LogSettings, optional
        What is drawn and how (bands, window plots); defaults when None. Its ``train_fraction``
        is replaced by the identification's when that is known.
    channels_file : str, optional
        The name of a channels file in ``path``'s folder that holds these channels; default the
        file they were opened from (:func:`open_channels`) when it is in that folder. The
        ``.rrd`` then leaves the channels' series to that file, from which ``vctlog view`` adds
        them (about a fifth of the size), unless ``settings.channels_in_file``.

    Returns
    -------
    Path or str
        The file written, or the viewer's URL.

    Examples
    --------
    >>> import tempfile, vctlog
    >>> rec = vctlog.simulate(duration_s=10.0, seed=3, plant="simplified", actuators=("inlet",)).recording
    >>> out = vctlog.log_rerun(vctlog.estimate_channels(rec), f"{tempfile.mkdtemp()}/b.rrd")
    >>> out.name, out.stat().st_size > 0
    ('b.rrd', True)
    """
    from vctlog.channels import ChannelsFile
    from vctlog.viz import LiveViewer, LogSettings, RrdFile, log_recording

    if (path is None) == (connect is None):
        raise ValueError("give either path (an .rrd file) or connect (a viewer's URL)")
    settings = settings or LogSettings()
    if not isinstance(identification, Identification):
        channels, fits = identification, None
    else:
        channels, fits = identification.channels, identification.fits
        # The split of each window into identification and validation is the identifier's
        # (a table read back does not say it: the default split then).
        if identification.settings is not None:
            settings = replace(settings, train_fraction=identification.settings.train_fraction)
    sink = LiveViewer(connect) if connect else RrdFile(Path(path))
    if (channels_file is None and path is not None and isinstance(channels, ChannelsFile)
            and channels.path.resolve().parent == Path(path).resolve().parent):
        channels_file = channels.path.name
    log_recording(sink, channels, fits, replay.table if replay else None,
                  replay.traces if replay else None, name=name, settings=settings, channels_file=channels_file)
    return connect if connect else Path(path)


def run_nightly(inbox: str | Path, out: str | Path, *, workers: int = 1, scheduler: str | None = None,
                pipeline: str | Path | None = None, channels: str | Path | None = None,
                progress: bool = False) -> RunSummary:
    """Run every recording of a folder through the nightly pipeline (as ``vctlog nightly``).

    Stages already done with the same inputs and settings are skipped; each recording that
    fails is reported in the summary and the others go on.

    Parameters
    ----------
    inbox : str or Path
        Folder of recordings.
    out : str or Path
        Output folder, kept across nights (``OUT/<stem>/`` per recording, ``drift.parquet``,
        ``report.html``).
    workers : int, default 1
        Local worker processes.
    scheduler : str, optional
        A Dask scheduler (``tcp://HOST:PORT``) to run the recordings on instead; it then
        decides the parallelism.
    pipeline : str or Path, optional
        A pipeline file; default the shipped ``nightly.toml``.
    channels : str or Path, optional
        A channel map for every recording; default the inbox's ``channels.toml`` if it has one.
    progress : bool, default False
        Show a progress bar.

    Returns
    -------
    vctlog.pipeline.RunSummary
        ``.recordings`` (each with ``.ok``), ``.ran`` (stage → count) and ``.exit_status``.

    Raises
    ------
    vctlog.errors.UsageError
        For a bad pipeline or channel map, an inbox that is not a folder, or another run
        holding ``out``.

    Examples
    --------
    >>> import tempfile, vctlog
    >>> folder = tempfile.mkdtemp()
    >>> sim = vctlog.simulate(duration_s=10.0, seed=3, plant="simplified", actuators=("inlet",))
    >>> _ = vctlog.write_recording(sim.recording, f"{folder}/inbox/bench_01", "parquet")
    >>> summary = vctlog.run_nightly(f"{folder}/inbox", f"{folder}/out")
    >>> [r.ok for r in summary.recordings], summary.exit_status
    ([True], 0)
    """
    from vctlog.errors import UsageError
    from vctlog.pipeline import load_pipeline, run_pipeline
    from vctlog.pipeline.executors import make_executor
    from vctlog.recording import inbox_channel_map

    if workers < 1:
        raise UsageError(f"workers must be at least 1, got {workers}")
    spec = load_pipeline(Path(pipeline) if pipeline else None)
    channel_map = inbox_channel_map(Path(inbox), Path(channels) if channels else None)
    return run_pipeline(spec, Path(inbox), Path(out), make_executor(workers, scheduler),
                        progress=progress, channel_map=channel_map)
