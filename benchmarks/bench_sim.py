"""Simulator speed: a 100 s and a 1 h two-actuator physical recording on one core.

Targets (issue Foundation): 100 s in a few seconds, 1 h in under a minute. The truth (static
maps, nulls, step fit) is a fixed cost per recording and printed separately.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from vctlog.sim import SimConfig, simulate  # noqa: E402


def timed(config: SimConfig) -> float:
    t0 = time.perf_counter()
    simulate(config)
    return time.perf_counter() - t0


def main() -> None:
    simulate(SimConfig(duration_s=5.0))  # load the compiled kernels
    for duration in (100.0, 3600.0):
        s = timed(SimConfig(duration_s=duration, seed=1))
        print(f"physics, two actuators, {duration:6.0f} s recording: {s:6.2f} s "
              f"(real-time factor {duration / s:6.1f}x)")
    s = timed(SimConfig(duration_s=3600.0, seed=1, plant="simplified"))
    print(f"simplified model, 3600 s (the bench loop without the physics): {s:6.2f} s")


if __name__ == "__main__":
    main()
