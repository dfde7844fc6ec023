"""The ``vctlog`` command line.

Exit status: 0 all done; 1 some recordings failed (each named on stderr); 2 bad usage or
configuration (argparse's own status for usage errors).
"""

from __future__ import annotations

import argparse
import logging
import sys
from contextlib import contextmanager
from pathlib import Path

from tqdm import tqdm

from vctlog import __version__
from vctlog.errors import BadRecording, UsageError, VctlogError, one_line, os_error_line, out_of_space, quiet_native_logs
from vctlog.outputs import CHANNELS, FITS, REPLAY, REPLAY_TRACES, rrd_name

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


@contextmanager
def progress_bar(total: int, desc: str, quiet: bool):
    """A progress bar on a terminal; silent when stderr is not one or with ``--quiet``."""
    bar = tqdm(total=total, desc=desc, unit="tick", disable=quiet or not sys.stderr.isatty(),
               leave=False, dynamic_ncols=True)
    try:
        yield bar.update
    finally:
        bar.close()


def _rpm(text: str) -> float | tuple[float, float]:
    """``1500`` for a constant speed, ``1000:3000`` for a sweep."""
    try:
        if ":" in text:
            a, b = text.split(":", 1)
            return float(a), float(b)
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected RPM or START:END, got {text!r}") from None


def cmd_simulate(args: argparse.Namespace) -> int:
    from vctlog.api import single_blas_thread
    from vctlog.sim import SimConfig, simulate, write_simulation

    stem = Path(args.out)
    for suffix in (".mf4", ".parquet", ".csv"):
        if stem.name.endswith(suffix):
            stem = stem.with_name(stem.name[: -len(suffix)])
    config = SimConfig(
        scenario=args.scenario,
        duration_s=args.duration,
        seed=args.seed,
        rpm=args.rpm,
        plant=args.plant,
        actuators=tuple(args.actuators.split(",")),
        dropout_rate=args.dropout_rate,
    )
    if config.duration < 5.0:
        raise UsageError(f"--duration must be at least 5 s, got {config.duration:g}")
    n_ticks = int(round(config.duration / 0.01)) * len(config.actuators)
    with progress_bar(n_ticks, f"simulate {stem.name}", args.quiet) as update:
        sim = single_blas_thread(simulate)(config, progress=update)
    written = write_simulation(sim, stem, args.format)
    if not args.quiet:
        for path in written:
            print(path)
    return EXIT_OK


def cmd_ingest(args: argparse.Namespace) -> int:
    from vctlog.api import ingest_recording, read_recording
    from vctlog.ingest import recording_store
    from vctlog.recording import load_channel_map

    channel_map = load_channel_map(args.channels) if args.channels else None
    quiet_native_logs()  # (here: the only command that writes MCAP itself; nightly's stages do it)

    out = Path(args.out) / CHANNELS
    try:
        # (the rasters on disk meanwhile: memory that hardly grows with the recording's length)
        with progress_bar(4, "ingest", args.quiet) as update, recording_store(out.parent) as store:
            rec = read_recording(args.rec, channel_map=channel_map, store=store)
            update(1)
            ingest_recording(rec, out)
            update(3)
    except VctlogError:
        raise
    except Exception as exc:
        full = out_of_space(Path(args.out), exc)
        if full is None:
            raise
        raise BadRecording(args.rec, f"ingest failed: {full}") from None
    if not args.quiet:
        print(out)
    return EXIT_OK


@contextmanager
def _unreadable_parquet(path: Path, remedy: str = "write it again"):
    """A Parquet file at ``path`` that polars cannot read (truncated, damaged) is BadRecording."""
    import polars as pl

    try:
        yield
    except pl.exceptions.PolarsError:
        raise BadRecording(path, f"not a readable Parquet file (truncated or damaged); {remedy}") from None


def _read_table(path: Path):
    """The Parquet table at ``path``; a damaged one (truncated, say) is a BadRecording."""
    import polars as pl

    with _unreadable_parquet(path):
        return pl.read_parquet(path)


def _scan_table(path: Path):
    """The Parquet table at ``path`` to read in batches (its footer read now: a damaged one is a
    BadRecording)."""
    import polars as pl

    lazy = pl.scan_parquet(path)
    with _unreadable_parquet(path):
        lazy.collect_schema()
    return lazy


def _channels_in(folder: Path):
    """The folder's channels file, opened to be gone through piece by piece."""
    from vctlog.api import open_channels

    path = folder / CHANNELS
    if not path.is_file():
        raise UsageError(f"{folder}: no {CHANNELS} here (run `vctlog ingest REC --out {folder}` first)")
    return open_channels(path)


def cmd_identify(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from vctlog.api import identify_recording
    from vctlog.atomic import atomic_path
    from vctlog.identify import FitStatus, IdentifySettings
    from vctlog.pipeline.spec import checked_setting
    from vctlog.workflow import window_count

    folder = Path(args.dir)
    channels = _channels_in(folder)
    options = {"window_s": ("--window", args.window), "hop_s": ("--hop", args.hop), "method": ("--method", args.method)}
    # (checked as a pipeline file's settings are: `--hop 0` is refused, not taken for the default)
    settings = replace(IdentifySettings(), **{name: checked_setting(IdentifySettings, name, value, option)
                                              for name, (option, value) in options.items() if value is not None})
    with progress_bar(window_count(channels, settings), "identify", args.quiet) as update:
        fits = identify_recording(channels, settings, progress=update).fits
    out = folder / FITS
    with atomic_path(out) as tmp:
        fits.write_parquet(tmp)
    if not args.quiet:
        ok = int((fits["status"] == FitStatus.OK).sum())
        print(f"{out}: {fits.height} windows, {ok} ok, {int(fits['drift_alarm'].sum())} drift alarms")
    return EXIT_OK


def cmd_replay(args: argparse.Namespace) -> int:
    from vctlog.api import Identification, replay
    from vctlog.atomic import atomic_path

    folder = Path(args.dir)
    channels = _channels_in(folder)
    fits_path = folder / FITS
    if not fits_path.is_file():
        raise UsageError(f"{folder}: no {FITS} here (run `vctlog identify {folder}` first)")
    ident = Identification.from_fits(_read_table(fits_path), channels)
    out = folder / REPLAY
    # The time series behind the table's own replays (not the cross ones), for `vctlog rerun`,
    # written as they are made.
    with (atomic_path(folder / REPLAY_TRACES) as traces,
          progress_bar(len(ident.models) * (2 if args.cross else 1), "replay", args.quiet) as update):
        results = replay(ident, physics=args.physics, cross=args.cross, progress=update, traces_path=traces)
    with atomic_path(out) as tmp:
        results.table.write_parquet(tmp)
    if not args.quiet:
        print(f"{out}: {results.table.height} replays")
    return EXIT_OK


def cmd_nightly(args: argparse.Namespace) -> int:
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.workers > 1 and not args.scheduler and Path(args.inbox).is_dir():
        # (an INBOX that is not a folder is refused below: no point importing the stages)
        from vctlog.forkserver import forkserver_context

        forkserver_context(args.workers)  # importing the stages there while this process imports them too
    from vctlog.pipeline import run_nightly

    return run_nightly(Path(args.inbox), Path(args.out), workers=args.workers, scheduler=args.scheduler,
                       pipeline=Path(args.pipeline) if args.pipeline else None, quiet=args.quiet,
                       channels=Path(args.channels) if args.channels else None)


def _reading_traces(folder: Path, read, *args, **kwargs):
    """``read(*args, **kwargs)``, which reads the replay traces in batches: a data page of them
    that cannot be read (only their footer was checked up front) is BadRecording naming them."""
    with _unreadable_parquet(folder / REPLAY_TRACES, f"run `vctlog replay {folder}` again"):
        return read(*args, **kwargs)


def cmd_rerun(args: argparse.Namespace) -> int:
    from vctlog.api import Identification, log_rerun
    from vctlog.control.replay import ReplayResults
    from vctlog.viz import LogSettings
    from vctlog.viz.inputs import traces_match
    from vctlog.workflow import recording_name

    folder = Path(args.dir)
    channels = _channels_in(folder)
    name = recording_name(channels)
    tables = {n: _read_table(folder / n) if (folder / n).is_file() else None for n in (FITS, REPLAY)}
    # the traces are read in batches as they are drawn
    traces = _scan_table(folder / REPLAY_TRACES) if (folder / REPLAY_TRACES).is_file() else None
    if traces is not None and (tables[REPLAY] is None
                               or not _reading_traces(folder, traces_match, traces, tables[REPLAY])):
        # `vctlog replay` writes the two files one after the other: one run's traces beside
        # another run's table (or none) would put the wrong responses under its figures
        print(f"vctlog: {folder / REPLAY_TRACES}: not the replays of {REPLAY} "
              f"(run `vctlog replay {folder}` again); the .rrd leaves the step responses out", file=sys.stderr)
        traces = None
    fits, table = tables[FITS], tables[REPLAY]
    target = _reading_traces(folder, log_rerun,
                             channels if fits is None else Identification.from_fits(fits, channels),
                             None if args.connect else folder / rrd_name(name), connect=args.connect, name=name,
                             replay=None if table is None else ReplayResults(table=table, traces=traces),
                             settings=LogSettings(channels_in_file=args.with_channels))
    if not args.quiet:
        print(target)
    return EXIT_OK


def cmd_view(args: argparse.Namespace) -> int:
    from vctlog.viz import view

    return view(Path(args.path), serve=args.serve, host=args.host, port=args.port)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vctlog", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"vctlog {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="write a simulated bench recording and its truth")
    p.add_argument("out", help="output stem, e.g. recordings/steps_001 (an extension is dropped)")
    p.add_argument("--scenario", choices=("steps", "warmup"), default="steps")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds (default: 100 for steps, 900 for warmup)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--format", choices=("mf4", "parquet", "csv"), default="mf4")
    p.add_argument("--plant", choices=("physics", "simplified"), default="physics",
                   help="the physical phaser (1)-(6) or the simplified model (7)-(9) exactly")
    p.add_argument("--rpm", type=_rpm, default=1500.0, help="RPM, or START:END for a sweep")
    p.add_argument("--actuators", default="inlet,exhaust", help="comma-separated: inlet,exhaust")
    p.add_argument("--dropout-rate", type=float, default=0.0,
                   help="fraction of crank events the logger loses")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("ingest", help="recording -> DIR/channels.mcap (Kalman position and velocity at 10 ms)")
    p.add_argument("rec", help="a recording: .mf4, either file of a pair, or a pair's stem")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--channels", default=None, metavar="MAP",
                   help="channel map (TOML) for a file in a test cell's own channel names")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_ingest)

    p = sub.add_parser("identify", help="DIR/channels.mcap -> DIR/fits.parquet (model (7)-(9) per window)")
    p.add_argument("dir", help="a folder written by `vctlog ingest`")
    p.add_argument("--window", type=float, default=None, help="window length, s (default 100)")
    p.add_argument("--hop", type=float, default=None, help="hop between windows, s (default 50)")
    p.add_argument("--method", choices=("direct", "projection"), default=None,
                   help="closed-loop method (default: the paper's direct output error)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("replay", help="DIR/fits.parquet -> DIR/replay.parquet (PID and NLI-PID replays)")
    p.add_argument("dir", help="a folder written by `vctlog identify`")
    p.add_argument("--physics", action="store_true",
                   help="also replay on the physical simulator (for simulated recordings)")
    p.add_argument("--cross", action="store_true",
                   help="also replay every window's controllers on every other window's model")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("nightly", help="every recording in INBOX through pipelines/nightly.toml")
    p.add_argument("inbox", help="folder of recordings (a symbolic link in it is followed only when it "
                                 "resolves inside the folder; others are refused, one line each)")
    p.add_argument("--out", required=True, help="output folder (kept across nights)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--scheduler", default=None,
                   help="a Dask scheduler, tcp://HOST:PORT or tls://HOST:PORT (TLS set up in Dask's configuration)")
    p.add_argument("--pipeline", default=None, help="another pipeline file")
    p.add_argument("--channels", default=None, metavar="MAP",
                   help="channel map (TOML) for every recording (default: INBOX/channels.toml if there)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_nightly)

    p = sub.add_parser("rerun", help="DIR's channels, fits and replays -> DIR/<stem>.rrd, or to a viewer")
    p.add_argument("dir", help="a folder written by ingest (and identify, replay)")
    p.add_argument("--connect", default=None, metavar="URL",
                   help="stream to a running viewer instead, e.g. rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--with-channels", action="store_true",
                   help="write the channels into the .rrd too (a self-contained file, about five times "
                        "larger); without, `vctlog view` adds them from DIR/channels.mcap")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_rerun)

    p = sub.add_parser("view", help="open a recording's .rrd in the Rerun viewer")
    p.add_argument("path", help="an .rrd file")
    p.add_argument("--serve", action="store_true", help="serve the web viewer instead (on --host)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, help="port of the web viewer with --serve (default 9090), else of the viewer (9876)")
    p.set_defaults(func=cmd_view)
    return parser


def main(argv: list[str] | None = None) -> int:
    # asammdf logs its own tracebacks on damaged files; vctlog reports one line per file instead.
    logging.getLogger("asammdf").setLevel(logging.CRITICAL)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as exc:
        print(f"vctlog: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_USAGE
    except VctlogError as exc:
        print(f"vctlog: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as exc:  # the file system refused: a read-only or full disk, permissions
        print(f"vctlog: {one_line(os_error_line(exc))}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
