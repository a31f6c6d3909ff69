"""The cell's job queue over SQLite, with idempotency keys, listing and restart recovery.

:class:`SqliteJobQueue` satisfies :class:`~rog_cell.cell.jobs.JobQueue`, so the controller stores its
progress straight into the database. The queue hands out the highest priority first, then the
oldest (``rank`` is the insertion order).

Idempotency (``POST /jobs`` with an ``Idempotency-Key``): the key and a hash of the request body are
stored on the job row in the same insert (:meth:`SqliteJobQueue.idempotent`), so a retry finds the
job it created, and the same key with another body is a :class:`IdempotencyConflict`.
"""

from __future__ import annotations

import sqlite3
import time
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace

from rog_cell.cell.errors import CellError
from rog_cell.cell.jobs import TERMINAL_STATUSES, Job, JobNotFound, JobSpec, JobStateError, JobStatus

from .database import Database

__all__ = ["IdempotencyConflict", "JobPage", "SqliteJobQueue"]


class IdempotencyConflict(CellError):
    """The ``Idempotency-Key`` was already used for a request with another body."""

    def __init__(self, key: str, job_id: str) -> None:
        self.key = key
        self.job_id = job_id
        super().__init__(f"Idempotency-Key {key!r} was used for another request (job {job_id})")


@dataclass(frozen=True)
class JobPage:
    """One page of a job listing: ``jobs`` (newest first) and ``count`` matching in all."""

    jobs: list[Job]
    count: int


_COLUMNS = (
    "id, produce, holder, count, priority, external_ref, status, created_at, started_at, "
    "finished_at, attempts, succeeded, reason"
)


def _row_to_job(row: sqlite3.Row) -> Job:
    return Job(
        id=row["id"],
        spec=JobSpec(
            produce=row["produce"],
            holder=row["holder"],
            count=int(row["count"]),
            priority=int(row["priority"]),
            external_ref=row["external_ref"],
        ),
        status=JobStatus(row["status"]),
        created_at=float(row["created_at"]),
        started_at=row["started_at"],
        finished_at=row["finished_at"],
        attempts=int(row["attempts"]),
        succeeded=int(row["succeeded"]),
        reason=row["reason"],
    )


class SqliteJobQueue:
    """A :class:`~rog_cell.cell.jobs.JobQueue` stored in the ``jobs`` table."""

    def __init__(self, db: Database) -> None:
        self._db = db
        self._pending_key: tuple[str, str] | None = None

    # -- JobQueue protocol -------------------------------------------------------------------

    def submit(self, spec: JobSpec) -> Job:
        """Insert a queued job (with the pending idempotency key, see :meth:`idempotent`).

        Raises:
            IdempotencyConflict: the pending key is already stored (a concurrent request).
        """
        job = Job(id=uuid.uuid4().hex, spec=spec)
        key, digest = self._pending_key or (None, None)
        try:
            with self._db.transaction() as conn:
                rank = conn.execute("SELECT COALESCE(MAX(rank), 0) + 1 FROM jobs").fetchone()[0]
                conn.execute(
                    "INSERT INTO jobs (id, rank, produce, holder, count, priority, external_ref, status, "
                    "created_at, attempts, succeeded, idempotency_key, request_hash) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, 0, 0, ?, ?)",
                    (
                        job.id,
                        rank,
                        spec.produce,
                        spec.holder,
                        spec.count,
                        spec.priority,
                        spec.external_ref,
                        job.status.value,
                        job.created_at,
                        key,
                        digest,
                    ),
                )
        except sqlite3.IntegrityError:
            if key is None:
                raise
            found = self.find_by_key(key)
            raise IdempotencyConflict(key, found[0].id if found else "?") from None
        return job

    def get(self, job_id: str) -> Job:
        row = self._db.conn.execute(f"SELECT {_COLUMNS} FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            raise JobNotFound(job_id)
        return _row_to_job(row)

    def next_queued(self) -> Job | None:
        row = self._db.conn.execute(
            f"SELECT {_COLUMNS} FROM jobs WHERE status = ? ORDER BY priority DESC, rank LIMIT 1",
            (JobStatus.QUEUED.value,),
        ).fetchone()
        return None if row is None else _row_to_job(row)

    def update(self, job: Job) -> Job:
        cur = self._db.conn.execute(
            "UPDATE jobs SET status = ?, started_at = ?, finished_at = ?, attempts = ?, succeeded = ?, "
            "reason = ? WHERE id = ?",
            (
                job.status.value,
                job.started_at,
                job.finished_at,
                job.attempts,
                job.succeeded,
                job.reason,
                job.id,
            ),
        )
        if cur.rowcount == 0:
            raise JobNotFound(job.id)
        return job

    def cancel(self, job_id: str, reason: str = "cancelled") -> Job:
        job = self.get(job_id)
        if job.status in TERMINAL_STATUSES:
            raise JobStateError(f"job {job_id} has already ended ({job.status.value})")
        return self.update(replace(job, status=JobStatus.CANCELLED, finished_at=time.time(), reason=reason))

    # -- service extras ----------------------------------------------------------------------

    @contextmanager
    def idempotent(self, key: str, request_hash: str) -> Iterator[None]:
        """Within this block, :meth:`submit` stores ``key`` and ``request_hash`` on the new job."""
        self._pending_key = (key, request_hash)
        try:
            yield
        finally:
            self._pending_key = None

    def find_by_key(self, key: str) -> tuple[Job, str] | None:
        """The job created with ``key`` and the hash of the body it was created with."""
        row = self._db.conn.execute(
            f"SELECT {_COLUMNS}, request_hash FROM jobs WHERE idempotency_key = ?", (key,)
        ).fetchone()
        return None if row is None else (_row_to_job(row), row["request_hash"])

    def list(
        self,
        *,
        statuses: Sequence[JobStatus] = (),
        produce: str | None = None,
        holder: str | None = None,
        external_ref: str | None = None,
        offset: int = 0,
        limit: int = 50,
    ) -> JobPage:
        """Jobs matching every given filter, newest first, one page of ``limit`` from ``offset``."""
        where: list[str] = []
        args: list[object] = []
        if statuses:
            where.append(f"status IN ({', '.join('?' * len(statuses))})")
            args.extend(s.value for s in statuses)
        for column, value in (("produce", produce), ("holder", holder), ("external_ref", external_ref)):
            if value is not None:
                where.append(f"{column} = ?")
                args.append(value)
        clause = f" WHERE {' AND '.join(where)}" if where else ""
        conn = self._db.conn
        count = int(conn.execute(f"SELECT COUNT(*) FROM jobs{clause}", args).fetchone()[0])
        rows = conn.execute(
            f"SELECT {_COLUMNS} FROM jobs{clause} ORDER BY rank DESC LIMIT ? OFFSET ?", [*args, limit, offset]
        ).fetchall()
        return JobPage(jobs=[_row_to_job(r) for r in rows], count=count)

    def queued_count(self) -> int:
        return int(
            self._db.conn.execute(
                "SELECT COUNT(*) FROM jobs WHERE status = ?", (JobStatus.QUEUED.value,)
            ).fetchone()[0]
        )

    def uses_holder(self, holder: str) -> list[str]:
        """Ids of queued or running jobs that place into ``holder``."""
        rows = self._db.conn.execute(
            "SELECT id FROM jobs WHERE holder = ? AND status IN (?, ?)",
            (holder, JobStatus.QUEUED.value, JobStatus.RUNNING.value),
        ).fetchall()
        return [r["id"] for r in rows]

    def recover(self, reason: str = "service restarted while the job was running") -> list[str]:
        """After a restart: every job still ``running`` becomes ``interrupted`` (queued jobs stay).

        Returns:
            The ids of the interrupted jobs.
        """
        with self._db.transaction() as conn:
            rows = conn.execute("SELECT id FROM jobs WHERE status = ?", (JobStatus.RUNNING.value,)).fetchall()
            conn.execute(
                "UPDATE jobs SET status = ?, finished_at = ?, reason = ? WHERE status = ?",
                (JobStatus.INTERRUPTED.value, time.time(), reason, JobStatus.RUNNING.value),
            )
        return [r["id"] for r in rows]
