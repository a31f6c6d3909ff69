"""Prometheus text metrics: picks by outcome, the cycle-time histogram, the cell state, the queue.

Counters count since the service started (Prometheus handles resets); the gauges are read at
scrape time.
"""

from __future__ import annotations

from collections import Counter

from rog_cell.cell.packml import State
from rog_cell.cell.records import PickRecord

__all__ = ["Metrics", "CYCLE_BUCKETS_S"]

CYCLE_BUCKETS_S = (2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 15.0, 20.0, 30.0, 60.0)
"""Upper bounds of the cycle-time histogram (device seconds)."""


class Metrics:
    """Accumulates pick outcomes and cycle times; renders the exposition text."""

    def __init__(self) -> None:
        self.picks = Counter[str]()
        self.cycle_buckets = [0] * len(CYCLE_BUCKETS_S)
        self.cycle_count = 0
        self.cycle_sum_s = 0.0

    def observe_pick(self, record: PickRecord) -> None:
        self.picks[record.outcome.value] += 1
        if record.cycle_s is not None:
            self.cycle_count += 1
            self.cycle_sum_s += record.cycle_s
            for i, bound in enumerate(CYCLE_BUCKETS_S):
                if record.cycle_s <= bound:
                    self.cycle_buckets[i] += 1

    def render(self, *, state: State, queue_length: int, status_clients: int, event_write_errors: int) -> str:
        lines = [
            "# HELP rog_cell_picks_total Pick attempts by outcome since the service started.",
            "# TYPE rog_cell_picks_total counter",
        ]
        for outcome, n in sorted(self.picks.items()):
            lines.append(f'rog_cell_picks_total{{outcome="{outcome}"}} {n}')
        lines += [
            "# HELP rog_cell_cycle_seconds Pick cycle time (device clock).",
            "# TYPE rog_cell_cycle_seconds histogram",
        ]
        for bound, n in zip(CYCLE_BUCKETS_S, self.cycle_buckets, strict=True):
            lines.append(f'rog_cell_cycle_seconds_bucket{{le="{bound:g}"}} {n}')
        lines.append(f'rog_cell_cycle_seconds_bucket{{le="+Inf"}} {self.cycle_count}')
        lines.append(f"rog_cell_cycle_seconds_sum {self.cycle_sum_s:.6f}")
        lines.append(f"rog_cell_cycle_seconds_count {self.cycle_count}")
        lines += [
            "# HELP rog_cell_state PackML state of the cell (1 for the current state).",
            "# TYPE rog_cell_state gauge",
        ]
        for s in State:
            lines.append(f'rog_cell_state{{state="{s.value}"}} {1 if s is state else 0}')
        lines += [
            "# HELP rog_cell_queue_length Jobs waiting in the queue.",
            "# TYPE rog_cell_queue_length gauge",
            f"rog_cell_queue_length {queue_length}",
            "# HELP rog_cell_status_clients Connected status-stream clients.",
            "# TYPE rog_cell_status_clients gauge",
            f"rog_cell_status_clients {status_clients}",
            "# HELP rog_cell_event_write_errors_total Events that could not be stored.",
            "# TYPE rog_cell_event_write_errors_total counter",
            f"rog_cell_event_write_errors_total {event_write_errors}",
        ]
        return "\n".join(lines) + "\n"
