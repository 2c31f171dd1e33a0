"""The evaluation server's scoring workers: each claims the next upload from the queue
(:meth:`thermalbench.server.store.Store.claim`), scores it as ``thermalbench score --gt`` does, and records the score
JSON, or the submission's error, under its lease. A worker that dies leaves its upload to the next one whose claim
finds the lease run out."""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
from dataclasses import dataclass
from pathlib import Path

from thermalbench.errors import SubmissionError
from thermalbench.server.store import Store, Upload, open_store

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorkerConfig:
    """``gt``: the private ground truth of a release; ``db``: the server's database (an SQLite file or a
    ``postgresql://`` URL); ``lease_s``: how long a job may run before another worker may take it over (longer than
    any scoring); ``idle_s``: the wait between polls of an empty queue."""

    gt: Path
    db: str | Path
    lease_s: float = 900.0
    idle_s: float = 0.25
    max_attempts: int = 3


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{threading.get_ident()}"


def score_next(store: Store, cfg: WorkerConfig, worker: str) -> Upload | None:
    """Claim, score and record one upload; None when the queue is empty. A submission's own fault (it does not
    validate or cannot be scored) fails the upload with that one-line message; anything else propagates and the
    upload's lease runs out, so another worker retries it."""
    from thermalbench.harness.score import score_submission

    job = store.claim(worker, int(cfg.lease_s * 1e9), max_attempts=cfg.max_attempts)
    if job is None:
        return None
    try:
        # no aligned track: the server's database never holds the ground truth's positions (nothing shows them)
        report = score_submission(job.path, cfg.gt, job.benchmark_config, track=False).report
    except SubmissionError as exc:
        store.finish(job.id, worker, error=str(exc))
        log.info("upload %d failed: %s", job.id, exc)
    else:
        if not store.finish(job.id, worker, score_json=json.dumps(report.to_json(), sort_keys=True)):
            log.warning("upload %d: the lease ran out while scoring it; another worker's score stands", job.id)
        else:
            log.info("upload %d scored", job.id)
    return store.upload(job.id)


def run_worker(cfg: WorkerConfig, stop: threading.Event | None = None, max_jobs: int | None = None) -> int:
    """Score uploads until ``stop`` is set (or ``max_jobs`` were done); returns the number done."""
    stop = stop or threading.Event()
    done = 0
    name = worker_name()
    with open_store(cfg.db) as store:
        while not stop.is_set() and (max_jobs is None or done < max_jobs):
            if score_next(store, cfg, name) is None:
                stop.wait(cfg.idle_s)
            else:
                done += 1
    return done


__all__ = ["WorkerConfig", "run_worker", "score_next", "worker_name"]
