"""What verifying the outputs by content digest costs a re-run, per hour of recorded data.

A re-run checks every output a manifest vouches for against its recorded BLAKE3 digest before
it skips the stage. This runs one recording (physical simulator, ``--minutes`` long) through
the shipped ``pipelines/nightly.toml``, then times, on the outputs it left (in the page cache,
as on a re-run soon after the last one; best of ``--repeat``):

- **verify**: what the plan does, every manifest loaded and each output's size and digest checked;
- **re-read**: the baseline, the same files' bytes read once and discarded (no hashing), in
  this process;
- **sha256**: the same files through hashlib's sha256, for the choice of hash.

Each figure is scaled to seconds per hour of recorded data (the outputs grow with the
recording's length), with the outputs' size per hour.
"""

from __future__ import annotations

import argparse
import hashlib
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from vctlog.pipeline import load_pipeline, run_pipeline
from vctlog.pipeline.cache import ManifestStore
from vctlog.sim import SimConfig, simulate, write_simulation

CHUNK = 1 << 22


def outputs(out: Path) -> list[tuple[str, str | None]]:
    """(stage, stem) of every manifest in ``out``."""
    store = ManifestStore(out)
    found = [(p.stem, None) for p in (store.root / "batch").glob("*.json")]
    for stem in store.stems():
        found += [(p.stem, stem) for p in (store.root / "recordings" / stem).glob("*.json")]
    return found


def verify(out: Path, manifests: list[tuple[str, str | None]]) -> None:
    store = ManifestStore(out)
    for stage, stem in manifests:
        manifest = store.load(stage, stem)
        if manifest is None or manifest.verdict(out).manifest is None:
            raise SystemExit(f"{stage} of {stem}: not verified")


def reread(files: list[Path]) -> None:
    for path in files:
        with open(path, "rb", buffering=0) as fh:
            while fh.read(CHUNK):
                pass


def sha256_all(files: list[Path]) -> None:
    for path in files:
        with open(path, "rb") as fh:
            hashlib.file_digest(fh, "sha256")


def best(fn: Callable[[], None], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="recording length (default 10)")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    duration_s = 60.0 * args.minutes
    with tempfile.TemporaryDirectory() as tmp:
        inbox, out = Path(tmp) / "inbox", Path(tmp) / "out"
        inbox.mkdir()
        write_simulation(simulate(SimConfig(duration_s=duration_s, seed=1)), inbox / "rec", "mf4")
        summary = run_pipeline(load_pipeline(), inbox, out)
        if summary.exit_status != 0:
            raise SystemExit("benchmark run failed: " + "; ".join(r.error_line for r in summary.recordings))
        manifests = outputs(out)
        store = ManifestStore(out)
        files = [out / rel for stage, stem in manifests for rel in store.load(stage, stem).outputs]
        size = sum(p.stat().st_size for p in files)
        reread(files)  # into the page cache
        per_hour = 3600.0 / duration_s
        print(f"{len(files)} outputs of a {args.minutes:g} min recording: {size / 1e6:.1f} MB "
              f"({size * per_hour / 1e6:.0f} MB per recorded hour)")
        timings = {
            "verify (BLAKE3, manifests)": best(lambda: verify(out, manifests), args.repeat),
            "re-read (baseline)": best(lambda: reread(files), args.repeat),
            "sha256 (for comparison)": best(lambda: sha256_all(files), args.repeat),
        }
        base = timings["re-read (baseline)"]
        for name, seconds in timings.items():
            print(f"{name:28s} {seconds * per_hour * 1e3:8.1f} ms per recorded hour "
                  f"({size / seconds / 1e9:5.2f} GB/s, {seconds / base:4.1f}x the re-read)")


if __name__ == "__main__":
    main()
