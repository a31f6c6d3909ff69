"""Prometheus metrics (``prometheus-client``), one registry per service, scraped at
``GET /api/v1/metrics`` (text exposition format 0.0.4).

Observed as they happen:

* ``rog_cell_picks_total{outcome}`` — pick attempts by outcome (counter);
* ``rog_cell_cycle_seconds`` — pick cycle time on the device clock (histogram);
* ``rog_cell_perception_seconds`` — segmentation + back-projection + root plane fit per pick
  (histogram, wall time);
* ``rog_cell_planning_seconds`` — ``Planner.plan_pick`` per pick (histogram, wall time);
* ``rog_cell_stop_seconds{kind}`` — from a commanded stop to the arm at standstill (for
  ``stop``, the gripper's stop too), wall time (histogram; ``hold``: Hold or Suspend, ``stop``:
  Stop, Abort, a fault, a cancelled job);
* ``rog_cell_api_request_seconds{method,route}`` — HTTP request latency by route template
  (histogram; requests that match no route are counted as ``route="unmatched"``).

Read at scrape time (:class:`_ServiceCollector`): ``rog_cell_state{state}`` (1 for the current
PackML state), ``rog_cell_packml_state`` (its PackTags number), ``rog_cell_robot_link_up``,
``rog_cell_loop_lag_seconds`` (p99 of the recent loop lag), ``rog_cell_queue_depth``,
``rog_cell_speed_override_percent``, ``rog_cell_status_clients`` and
``rog_cell_event_write_errors_total``. Counters count since the service started (Prometheus
handles resets).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from rog_cell.cell.packml import STATE_NUMBERS, State
from rog_cell.cell.records import PickOutcome, PickRecord

__all__ = ["CYCLE_BUCKETS_S", "CONTENT_TYPE", "Metrics", "MetricsMiddleware", "ServiceGauges"]

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
CYCLE_BUCKETS_S = (2.0, 4.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0, 30.0, 60.0)
"""Upper bounds of the cycle-time histogram (device seconds; the targets are 7 and 8 s)."""
COMPUTE_BUCKETS_S = (0.002, 0.005, 0.01, 0.015, 0.02, 0.03, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0)
"""Upper bounds of the perception and planning histograms, s (the targets are 15 and 5 ms)."""
STOP_BUCKETS_S = (0.01, 0.025, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 2.0)
"""Upper bounds of the stopping-time histogram, s (the FR5 brakes from full speed in a few 100 ms)."""
API_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)
"""Upper bounds of the API latency histogram, s (the job-creation target is a p99 of 20 ms)."""


class ServiceGauges:
    """What the scrape-time gauges read (callables, so the collector holds no service state)."""

    def __init__(
        self,
        *,
        state: Callable[[], State],
        robot_link_up: Callable[[], bool],
        loop_lag_p99_s: Callable[[], float],
        queue_depth: Callable[[], int],
        speed_override_pct: Callable[[], float],
        status_clients: Callable[[], int],
        event_write_errors: Callable[[], int],
    ) -> None:
        self.state = state
        self.robot_link_up = robot_link_up
        self.loop_lag_p99_s = loop_lag_p99_s
        self.queue_depth = queue_depth
        self.speed_override_pct = speed_override_pct
        self.status_clients = status_clients
        self.event_write_errors = event_write_errors


class _ServiceCollector(Collector):
    def __init__(self, gauges: ServiceGauges) -> None:
        self._g = gauges

    def collect(self) -> Iterator[Metric]:
        g = self._g
        state = g.state()
        states = GaugeMetricFamily(
            "rog_cell_state", "PackML state of the cell (1 for the current state).", labels=["state"]
        )
        for s in State:
            states.add_metric([s.value], 1.0 if s is state else 0.0)
        yield states
        yield GaugeMetricFamily(
            "rog_cell_packml_state",
            "PackTags number of the current state (ISA-TR88.00.02: Clearing 1 ... Complete 17).",
            value=STATE_NUMBERS[state],
        )
        yield GaugeMetricFamily(
            "rog_cell_robot_link_up",
            "1 while the robot driver receives the arm's state (0: link lost).",
            value=1.0 if g.robot_link_up() else 0.0,
        )
        yield GaugeMetricFamily(
            "rog_cell_loop_lag_seconds",
            "99th percentile of the event loop's recent lag (oversleep of a 50 ms probe), s.",
            value=g.loop_lag_p99_s(),
        )
        yield GaugeMetricFamily("rog_cell_queue_depth", "Jobs waiting in the queue.", value=g.queue_depth())
        yield GaugeMetricFamily(
            "rog_cell_speed_override_percent",
            "Speed override motions are planned at, % of the configured limits.",
            value=g.speed_override_pct(),
        )
        yield GaugeMetricFamily(
            "rog_cell_status_clients", "Connected status-stream clients.", value=g.status_clients()
        )
        yield CounterMetricFamily(
            "rog_cell_event_write_errors", "Events that could not be stored.", value=g.event_write_errors()
        )


class Metrics:
    """The service's Prometheus registry and the metrics observed as things happen."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.picks = Counter(
            "rog_cell_picks",
            "Pick attempts by outcome since the service started.",
            ["outcome"],
            registry=self.registry,
        )
        for outcome in PickOutcome:  # every outcome is exported from the start, at 0
            self.picks.labels(outcome.value)
        self.cycle = Histogram(
            "rog_cell_cycle_seconds",
            "Pick cycle time (device clock), s.",
            buckets=CYCLE_BUCKETS_S,
            registry=self.registry,
        )
        self.perception = Histogram(
            "rog_cell_perception_seconds",
            "Perception per pick (segmentation, back-projection, root plane fit), wall time, s.",
            buckets=COMPUTE_BUCKETS_S,
            registry=self.registry,
        )
        self.planning = Histogram(
            "rog_cell_planning_seconds",
            "Planning per pick (Planner.plan_pick: every IK, trajectory and check), wall time, s.",
            buckets=COMPUTE_BUCKETS_S,
            registry=self.registry,
        )
        self.stop = Histogram(
            "rog_cell_stop_seconds",
            "From a commanded stop to the arm at standstill, wall time, s.",
            ["kind"],
            buckets=STOP_BUCKETS_S,
            registry=self.registry,
        )
        for kind in ("hold", "stop"):
            self.stop.labels(kind)
        self.api = Histogram(
            "rog_cell_api_request_seconds",
            "HTTP request latency by method and route template, s.",
            ["method", "route"],
            buckets=API_BUCKETS_S,
            registry=self.registry,
        )

    def bind(self, gauges: ServiceGauges) -> None:
        """Register the scrape-time gauges of the running service."""
        self.registry.register(_ServiceCollector(gauges))

    def observe_pick(self, record: PickRecord) -> None:
        self.picks.labels(record.outcome.value).inc()
        if record.cycle_s is not None:
            self.cycle.observe(record.cycle_s)
        perception: dict[str, Any] = record.perception or {}
        total_ms = (perception.get("timings_ms") or {}).get("total")
        if isinstance(total_ms, int | float):
            self.perception.observe(total_ms / 1e3)
        plan_ms = perception.get("plan_ms")
        if isinstance(plan_ms, int | float):
            self.planning.observe(plan_ms / 1e3)

    def observe_stop(self, kind: str, seconds: float) -> None:
        self.stop.labels(kind).observe(seconds)

    def render(self) -> bytes:
        """The exposition text of every metric."""
        return generate_latest(self.registry)


class MetricsMiddleware:
    """ASGI middleware: the latency of every HTTP request into ``rog_cell_api_request_seconds``.

    The route label is the matched route's template (``/api/v1/jobs/{job_id}``), never the raw
    path, so the label set stays small. WebSocket sessions are not timed.
    """

    def __init__(self, app: Any, metrics: Metrics, prefix: str = "") -> None:
        self.app = app
        self.metrics = metrics
        self.prefix = prefix
        """The path the API routers are included under (their routes' templates leave it out)."""

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        try:
            await self.app(scope, receive, send)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            path = scope.get("path", "")
            if (
                template != "unmatched"
                and path.startswith(self.prefix + "/")
                and not template.startswith(self.prefix)
            ):
                template = self.prefix + template
            self.metrics.api.labels(scope.get("method", "?"), template).observe(time.perf_counter() - t0)
