"""The trial harness (``rog_cell.trials``) counts every trial it runs: no job is lost between two."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any

from rog_cell import trials
from rog_cell.cell.jobs import JobSpec, JobStatus
from rog_cell.cell.packml import Command, State


@dataclass
class _Job:
    id: str
    spec: JobSpec
    status: JobStatus = JobStatus.QUEUED
    reason: str | None = None


@dataclass
class _Controller:
    """A cell that, like the real one with ``complete_when_idle``, is still Completing when the
    previous job has already ended, and runs a job only once started."""

    state: State = State.COMPLETING
    reason: str = "queue empty"
    records: list[Any] = field(default_factory=list)
    jobs: dict[str, _Job] = field(default_factory=dict)
    commands: list[Command] = field(default_factory=list)

    async def command(self, command: Command) -> None:
        self.commands.append(command)
        if command is Command.RESET and self.state in (State.COMPLETE, State.STOPPED):
            self.state = State.IDLE
        elif command is Command.START and self.state is State.IDLE:
            self.state = State.EXECUTE
            asyncio.get_running_loop().call_later(0.05, self._finish)

    async def submit(self, spec: JobSpec) -> _Job:
        job = _Job(f"j{len(self.jobs) + 1}", spec)
        self.jobs[job.id] = job
        return job

    async def cancel_job(self, job_id: str, reason: str) -> None:
        self.jobs[job_id].status, self.jobs[job_id].reason = JobStatus.CANCELLED, reason

    def _finish(self) -> None:
        for job in self.jobs.values():
            if job.status is JobStatus.QUEUED:
                job.status = JobStatus.SUCCEEDED
                self.records.append(f"record of {job.id}")
        self.state, self.reason = State.COMPLETE, "queue empty"


@dataclass
class _Jobs:
    controller: _Controller

    def get(self, job_id: str) -> _Job:
        return self.controller.jobs[job_id]


@dataclass
class _Cell:
    controller: _Controller
    jobs: _Jobs


def test_a_job_submitted_while_the_previous_one_completes_is_run() -> None:
    async def scenario() -> tuple[list[Any], str | None, _Controller]:
        ctl = _Controller()
        cell = _Cell(ctl, _Jobs(ctl))

        async def complete_later() -> None:
            await asyncio.sleep(0.1)  # Completing → Complete a moment after the trial began
            ctl.state = State.COMPLETE

        finishing = asyncio.create_task(complete_later())
        records, why = await trials._run_job(cell, "tomato", "h1", 1)  # type: ignore[arg-type]
        await finishing
        return records, why, ctl

    records, why, ctl = asyncio.run(scenario())
    assert ctl.commands == [Command.RESET, Command.START]
    assert ctl.jobs["j1"].status is JobStatus.SUCCEEDED
    assert records == ["record of j1"]
    assert why is None
