"""The simulated cell's clock: simulated seconds that run ``time_scale`` times faster than wall time.

Every simulated device (arm, gripper, camera, world) shares one :class:`SimClock`, so a test can
run the cell 50x faster than real time and still read cycle times in simulated seconds.
"""

from __future__ import annotations

import asyncio
import time

__all__ = ["SimClock"]


class SimClock:
    """Simulated time, ``time_scale`` simulated seconds per wall second, starting at 0."""

    def __init__(self, time_scale: float = 1.0) -> None:
        if not (time_scale > 0.0 and time_scale < float("inf")):
            raise ValueError(f"time_scale must be finite and > 0, got {time_scale}")
        self.time_scale = float(time_scale)
        self._wall0 = time.monotonic()

    def now(self) -> float:
        """Simulated seconds since the clock was made."""
        return (time.monotonic() - self._wall0) * self.time_scale

    def wall_period(self, sim_period_s: float) -> float:
        """Wall seconds that ``sim_period_s`` simulated seconds take."""
        return sim_period_s / self.time_scale

    async def sleep(self, sim_s: float) -> None:
        """Sleep ``sim_s`` simulated seconds (cancellable)."""
        if sim_s > 0.0:
            await asyncio.sleep(sim_s / self.time_scale)

    async def sleep_until(self, sim_t: float) -> None:
        """Sleep until the simulated time reaches ``sim_t`` (absolute deadlines do not drift)."""
        delay = sim_t - self.now()
        if delay > 0.0:
            await asyncio.sleep(delay / self.time_scale)
