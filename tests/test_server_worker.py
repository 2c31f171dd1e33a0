"""The evaluation server's scoring workers against a release's private ground truth: 20 uploads from 5 teams
scored once each by two worker processes, with the CLI's scores; a submission's validation error recorded; a worker killed
with kill -9 mid-queue, and the queue finished by a restarted one."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import time

from thermalbench.harness.score import score_submission
from thermalbench.server.store import open_store
from thermalbench.server.worker import WorkerConfig, score_next

from .helpers import served_scores


def _queue(db, served, n: int, teams: int = 5, bad_every: int = 0) -> None:
    _, good, bad = served
    with open_store(db) as st:
        ts = [st.add_team(f"team{k}").team for k in range(teams)]
        for i in range(n):
            path = bad if bad_every and i % bad_every == bad_every - 1 else good
            st.add_upload(ts[i % teams], f"{i:064x}", os.path.getsize(path), path, "ltd-v2", daily_limit=100)


def _drain(gt: str, db: str, lease_s: float) -> None:
    """A worker process: score until the queue is empty."""
    cfg = WorkerConfig(gt, db, lease_s=lease_s)
    with open_store(db) as st:
        while score_next(st, cfg, f"w{os.getpid()}") is not None:
            pass


def test_20_uploads_from_5_teams_are_scored_once_with_the_clis_scores(served, tmp_path):
    gt, good, bad = served
    db = tmp_path / "server.sqlite"
    _queue(db, served, 20, bad_every=5)
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_drain, args=(str(gt), str(db), 600.0)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(600)
        assert p.exitcode == 0
    cli = served_scores(score_submission(good, gt, track=False).report.to_json())  # as the workers score
    with open_store(db) as st:
        ups = st.uploads()
        assert st.counts() == {"queued": 0, "scoring": 0, "scored": 16, "failed": 4}
    assert {u.attempts for u in ups} == {1}
    for u in ups:
        if u.path == good:
            assert served_scores(json.loads(u.score_json)) == cli and u.error is None
        else:
            assert u.score_json is None and "unknown sequence(s) train7" in u.error


def _drain_slowly(gt: str, db: str) -> None:
    """A worker that takes 30 s over each upload before scoring it: it is killed in the middle."""
    import thermalbench.harness.score as score

    real = score.score_submission

    def slow(*args, **kwargs):
        time.sleep(30)
        return real(*args, **kwargs)

    score.score_submission = slow
    _drain(gt, db, lease_s=1.0)


def test_a_worker_killed_mid_queue_loses_nothing_and_scores_nothing_twice(served, tmp_path):
    gt, good, _ = served
    db = tmp_path / "server.sqlite"
    _queue(db, served, 4, teams=2)
    p = multiprocessing.get_context("spawn").Process(target=_drain_slowly, args=(str(gt), str(db)))
    p.start()
    deadline = time.time() + 120
    while time.time() < deadline:
        with open_store(db) as st:
            if st.counts()["scoring"]:
                break
        time.sleep(0.05)
    os.kill(p.pid, signal.SIGKILL)  # mid-job: it holds upload 1's lease
    p.join(30)
    with open_store(db) as st:
        assert st.counts() == {"queued": 3, "scoring": 1, "scored": 0, "failed": 0}
    time.sleep(1.1)  # the dead worker's lease runs out
    _drain(str(gt), str(db), 600.0)  # the restarted server's worker
    cli = served_scores(score_submission(good, gt, track=False).report.to_json())  # as the workers score
    with open_store(db) as st:
        ups = st.uploads()
        assert st.counts() == {"queued": 0, "scoring": 0, "scored": 4, "failed": 0}
    assert [u.attempts for u in ups] == [2, 1, 1, 1]
    assert all(served_scores(json.loads(u.score_json)) == cli for u in ups)
