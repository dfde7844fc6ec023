"""The bundled example recordings in ``fixtures/``, regenerated exactly from fixed seeds.

``make fixtures`` rewrites them; a test regenerates them into a temporary folder and checks
that they still match, so a change to the simulator that moves them cannot go unnoticed.
"""

from __future__ import annotations

import sys
from pathlib import Path

from vctlog.sim import SimConfig, simulate, write_simulation

FIXTURES: dict[str, tuple[SimConfig, str]] = {
    "steps_hot_a": (SimConfig(scenario="steps", seed=11, engine_id="SIM-ENGINE-1"), "mf4"),
    "steps_hot_b": (SimConfig(scenario="steps", seed=12, engine_id="SIM-ENGINE-2"), "csv"),
}
"""Fixture stem → (simulation, file form): one 100 s hot ``steps`` test as MDF4 and one as a
CSV pair, each with its ``.truth.json``/``.truth.parquet``."""


def regenerate(folder: Path) -> list[Path]:
    """Write every fixture into ``folder``; returns the files written."""
    written: list[Path] = []
    for stem, (config, fmt) in FIXTURES.items():
        written += write_simulation(simulate(config), folder / stem, fmt)
    return written


if __name__ == "__main__":
    for path in regenerate(Path(sys.argv[1] if len(sys.argv) > 1 else "fixtures")):
        print(path)
