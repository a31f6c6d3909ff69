"""Progress lines and end-of-step summaries shared by the dataset steps."""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = ["ProgressFn", "stderr_progress", "no_progress", "StepSummary"]

ProgressFn = Callable[[int, int | None, str], None]
"""``progress(done, total_or_None, what)``: called as a long step advances."""


def no_progress(done: int, total: int | None, what: str) -> None:
    """A progress callback that prints nothing."""


def stderr_progress(step: str, *, min_interval_s: float = 0.5) -> ProgressFn:
    """A progress callback printing ``<step>: <done>/<total> <what>`` on stderr, at most every
    ``min_interval_s`` seconds (and always for the last item)."""
    last = [0.0]

    def report(done: int, total: int | None, what: str) -> None:
        now = time.monotonic()
        final = total is not None and done >= total
        if not final and now - last[0] < min_interval_s:
            return
        last[0] = now
        of = f"/{total}" if total is not None else ""
        print(f"{step}: {done}{of} {what}", file=sys.stderr, flush=True)

    return report


@dataclass(slots=True)
class StepSummary:
    """Counts of one dataset step, printed at its end.

    Attributes:
        step: the step name (``extract``, ``automask``, …).
        counts: named counts in print order (frames, masks, roots, …).
        skipped: reason → number of items skipped for it.
        notes: further one-line remarks (e.g. frames with a body but no root).
    """

    step: str
    counts: dict[str, int] = field(default_factory=dict)
    skipped: Counter[str] = field(default_factory=Counter)
    notes: list[str] = field(default_factory=list)

    def add(self, name: str, n: int = 1) -> None:
        self.counts[name] = self.counts.get(name, 0) + n

    def skip(self, reason: str, n: int = 1) -> None:
        self.skipped[reason] += n

    def lines(self) -> list[str]:
        """The summary as printable lines."""
        counts = ", ".join(f"{k} {v}" for k, v in self.counts.items())
        n_skip = sum(self.skipped.values())
        why = ", ".join(f"{r} {n}" for r, n in sorted(self.skipped.items()))
        out = [f"{self.step}: {counts}; skipped {n_skip}" + (f" ({why})" if why else "")]
        out += [f"{self.step}: {note}" for note in self.notes]
        return out

    def to_json(self) -> dict[str, object]:
        return {"step": self.step, **self.counts, "skipped": dict(self.skipped), "notes": list(self.notes)}
