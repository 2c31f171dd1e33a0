"""The evaluation server's database: tokens stored hashed, the daily limit, publishing, and the scoring queue
(each upload scored once by concurrent workers, and once after a worker is killed mid-job). The tests taking
``store_db`` run on both backends, SQLite and PostgreSQL (conftest's throwaway cluster), through the same code."""

from __future__ import annotations

import multiprocessing
import os
import signal
import sqlite3

import pytest

from thermalbench.server.store import (
    DatabaseError,
    ForbiddenError,
    LimitError,
    NotFoundError,
    StoreError,
    open_store,
    token_digest,
)

SECOND = 10**9


def _all_text(db) -> bytes:
    """Every byte the database keeps: the SQLite file and its WAL, or every row of every PostgreSQL table."""
    if not isinstance(db, str):
        return b"".join(p.read_bytes() for p in db.parent.iterdir())
    import psycopg

    with psycopg.connect(db) as con:
        tables = [r[0] for r in con.execute("SELECT table_name FROM information_schema.tables "
                                            "WHERE table_schema = current_schema()")]
        return b"".join(repr(con.execute(f"SELECT * FROM {t}").fetchall()).encode() for t in tables)


def test_a_team_gets_a_token_that_is_stored_only_hashed(store_db):
    db = store_db
    with open_store(db) as st:
        new = st.add_team("lab-1")
        other = st.add_team("lab_2")
        assert st.team_for_token(new.token) == new.team and st.team_for_token(other.token) == other.team
        assert st.team_for_token(new.token + "x") is None and st.team_for_token("") is None
        with pytest.raises(StoreError, match=r"a team 'lab-1' exists already"):
            st.add_team("lab-1")
        for bad in ("", "a" * 65, "../x", "team one"):
            with pytest.raises(StoreError, match="1-64 characters of A-Z a-z 0-9 . _ - are allowed"):
                st.add_team(bad)
        assert [t.name for t in st.teams()] == ["lab-1", "lab_2"]
    raw = _all_text(db)
    assert token_digest(new.token).encode() in raw
    assert new.token.encode() not in raw and other.token.encode() not in raw  # the database and its WAL


def test_not_a_server_database_is_refused(tmp_path):
    other = tmp_path / "results.sqlite"
    sqlite3.connect(other).execute("CREATE TABLE submissions (id INTEGER)").connection.commit()
    with pytest.raises(StoreError, match=r"results.sqlite: an SQLite database, but not a thermalbench server "
                                         r"database \(tables: submissions\)"):
        with open_store(other):
            pass
    (tmp_path / "junk.sqlite").write_bytes(b"not a database at all, just some bytes" * 100)
    with pytest.raises(StoreError, match="junk.sqlite: not a thermalbench server database"):
        with open_store(tmp_path / "junk.sqlite"):
            pass


def test_the_daily_limit_counts_the_last_24_hours(store_db):
    with open_store(store_db) as st:
        team = st.add_team("t").team
        t0 = 1_800_000_000 * SECOND
        for k in range(3):
            st.add_upload(team, f"{k:064x}", 10, f"u/{k}.zip", "ltd-v2", daily_limit=3, now_ns=t0 + k * SECOND)
        with pytest.raises(LimitError, match=r"team 't': 3 uploads in the last 24 hours, the daily limit is 3"):
            st.add_upload(team, "f" * 64, 10, "u/x.zip", "ltd-v2", daily_limit=3, now_ns=t0 + 3600 * SECOND)
        st.add_upload(team, "e" * 64, 10, "u/y.zip", "ltd-v2", daily_limit=3, now_ns=t0 + 86_401 * SECOND)
        assert len(st.uploads(team_id=team.id)) == 4 and st.counts()["queued"] == 4


def test_publishing_is_for_the_owner_and_for_scored_uploads_only(store_db):
    with open_store(store_db) as st:
        a, b = st.add_team("a").team, st.add_team("b").team
        up = st.add_upload(a, "a" * 64, 1, "u/1.zip", "ltd-v2", daily_limit=5)
        with pytest.raises(StoreError, match=r"upload 1 is queued; only a scored upload can be published"):
            st.publish(a, up.id)
        job = st.claim("w", 60 * SECOND)
        assert job is not None and st.finish(job.id, "w", score_json="{}")
        with pytest.raises(ForbiddenError, match="upload 1 is another team's"):
            st.publish(b, up.id)
        with pytest.raises(ForbiddenError, match="upload 1 is another team's"):
            st.team_upload(b, up.id)
        before = st.published_key()
        assert st.publish(a, up.id).public and st.uploads(public=True) == [st.team_upload(a, up.id)]
        assert st.published_key() == ("1", 2) != before  # what a cached board depends on
        assert not st.publish(a, up.id, public=False).public and st.published_key() == before
        st.publish(a, up.id)
        with pytest.raises(NotFoundError, match="no upload 9"):
            st.publish(a, 9)
        with pytest.raises(StoreError, match="finish: give the score or the error, one of them"):
            st.finish(up.id, "w")


def _worker(db: str, name: str, out: multiprocessing.Queue) -> None:
    """Claim and finish uploads until none is left; report each one this worker recorded."""
    with open_store(db) as st:
        while (job := st.claim(name, 60 * SECOND)) is not None:
            if st.finish(job.id, name, score_json=f'{{"by": "{name}"}}'):
                out.put(job.id)
    out.put(None)


def test_20_uploads_from_5_teams_scored_once_by_4_workers(store_db):
    db = store_db
    with open_store(db) as st:
        teams = [st.add_team(f"team{k}").team for k in range(5)]
        for i in range(20):
            st.add_upload(teams[i % 5], f"{i:064x}", 100, f"u/{i}.zip", "ltd-v2", daily_limit=10)
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(str(db), f"w{k}", q)) for k in range(4)]
    for p in procs:
        p.start()
    done, ended = [], 0
    while ended < 4:
        item = q.get(timeout=120)
        ended += item is None
        if item is not None:
            done.append(item)
    for p in procs:
        p.join(60)
    assert sorted(done) == list(range(1, 21))  # each once
    with open_store(db) as st:
        assert st.counts() == {"queued": 0, "scoring": 0, "scored": 20, "failed": 0}
        assert {u.attempts for u in st.uploads()} == {1}


def _claim_and_hang(db: str, ready) -> None:
    with open_store(db) as st:
        job = st.claim("doomed", 30 * SECOND)
        ready.put(job.id if job else None)
        signal.pause()  # killed here, holding the lease


def test_a_worker_killed_mid_job_loses_its_lease_and_the_upload_is_scored_once(store_db):
    db = store_db
    with open_store(db) as st:
        team = st.add_team("t").team
        for i in range(3):
            st.add_upload(team, f"{i:064x}", 1, f"u/{i}.zip", "ltd-v2", daily_limit=10)
    ctx = multiprocessing.get_context("spawn")
    ready = ctx.Queue()
    p = ctx.Process(target=_claim_and_hang, args=(str(db), ready))
    p.start()
    taken = ready.get(timeout=120)
    os.kill(p.pid, signal.SIGKILL)
    p.join(30)
    with open_store(db) as st:  # the restarted server
        assert st.upload(taken).state == "scoring"
        now = st.upload(taken).lease_until_ns
        first = st.claim("w", 30 * SECOND, now_ns=now - 1)  # the dead worker's lease still runs: another upload
        assert first is not None and first.id != taken and st.finish(first.id, "w", score_json="{}")
        again = st.claim("w", 30 * SECOND, now_ns=now)  # its lease ran out: taken over
        assert again is not None and again.id == taken and again.attempts == 2
        assert not st.finish(taken, "doomed", score_json="{}")  # the dead worker's late result is not recorded
        assert st.finish(taken, "w", error="trajectories/traj1.tum: 3 poses")
        last = st.claim("w", 30 * SECOND, now_ns=now)
        assert last is not None and st.finish(last.id, "w", score_json="{}")
        assert st.claim("w", 30 * SECOND, now_ns=now) is None
        assert st.counts() == {"queued": 0, "scoring": 0, "scored": 2, "failed": 1}
        assert st.upload(taken).error == "trajectories/traj1.tum: 3 poses"


def test_admin_add_team_prints_the_token_once(store_db, capsys):
    from thermalbench.cli import main

    db = store_db
    assert main(["admin", "add-team", "lab-1", "--db", str(db)]) == 0
    out = capsys.readouterr().out
    token = out.rsplit(" ", 1)[1].strip()
    assert out.startswith("team lab-1 (id 1); API token, shown only now: ") and len(token) >= 40
    with open_store(db) as st:
        assert st.team_for_token(token).name == "lab-1"
    assert main(["admin", "add-team", "lab-1", "--db", str(db)]) == 2
    err = capsys.readouterr().err
    assert "a team 'lab-1' exists already" in err and len(err.splitlines()) == 1
    assert main(["admin", "teams", "--db", str(db)]) == 0
    assert capsys.readouterr().out == "1\tlab-1\t0 uploads\n"
    # a leaked token: a new one, and the old one stops working
    assert main(["admin", "rotate-token", "lab-1", "--db", str(db)]) == 0
    out = capsys.readouterr().out
    fresh = out.rsplit(" ", 1)[1].strip()
    assert out.startswith("team lab-1 (id 1); new API token, shown only now (the old ones no longer work): ")
    with open_store(db) as st:
        assert st.team_for_token(token) is None and st.team_for_token(fresh).name == "lab-1"
    assert main(["admin", "rotate-token", "lab-9", "--db", str(db)]) == 2
    assert "no team 'lab-9'" in capsys.readouterr().err


def test_an_upload_whose_scoring_keeps_dying_is_failed_after_three_tries(store_db):
    with open_store(store_db) as st:
        team = st.add_team("t").team
        up = st.add_upload(team, "a" * 64, 1, "u/1.zip", "ltd-v2", daily_limit=5, now_ns=0)
        for k in range(3):  # each claim's worker dies: the next claim comes after the lease ran out
            job = st.claim(f"w{k}", SECOND, now_ns=k * 2 * SECOND)
            assert job is not None and job.id == up.id and job.attempts == k + 1
        assert st.claim("w3", SECOND, now_ns=6 * SECOND) is None
        failed = st.upload(up.id)
        assert failed.state == "failed" and failed.error == "its scoring was interrupted 3 times"


def test_recover_requeues_what_dead_workers_of_this_host_held(store_db):
    import socket

    host = socket.gethostname()
    with open_store(store_db) as st:
        team = st.add_team("t").team
        for i in range(3):
            st.add_upload(team, f"{i:064x}", 1, f"u/{i}.zip", "ltd-v2", daily_limit=5)
        dead = multiprocessing.get_context("spawn").Process(target=int)
        dead.start()
        dead.join()
        st.claim(f"{host}:{dead.pid}:1", 3600 * SECOND)  # a worker that is gone
        st.claim(f"{host}:{os.getpid()}:1", 3600 * SECOND)  # this process: alive
        st.claim(f"elsewhere:{dead.pid}:1", 3600 * SECOND)  # another host's: not ours to judge
        assert st.recover(host) == [1]
        assert [u.state for u in st.uploads()] == ["queued", "scoring", "scoring"]
        assert st.upload(1).attempts == 1 and st.claim("w", SECOND).id == 1


def test_a_postgresql_database_that_is_not_a_server_database_is_refused(pg_cluster):
    import psycopg

    url = pg_cluster()
    with psycopg.connect(url, autocommit=True) as con:
        con.execute("CREATE TABLE submissions (id INTEGER)")
    with pytest.raises(StoreError, match=r"postgresql://tb@/tb\d+_\d+: a PostgreSQL database, but not a "
                                         r"thermalbench server database \(tables: submissions\)"):
        with open_store(url):
            pass


def test_a_store_of_another_version_is_refused_and_left_as_it_is(store_db):
    with open_store(store_db) as st:
        st.add_team("t")
        with st._write() as con:
            con.execute("UPDATE store_meta SET value = '9' WHERE key = 'store_version'")
    with pytest.raises(StoreError, match=r"server database version 9; this thermalbench reads 2"):
        with open_store(store_db):
            pass


def test_an_unreachable_postgresql_database_is_named_without_its_password(tmp_path):
    pytest.importorskip("psycopg", reason="psycopg is not installed (the server extra)")
    url = f"postgresql://tb:s3cret@/nowhere?host={tmp_path}&port=5999"  # no server listens on that socket
    with pytest.raises(DatabaseError, match=r"postgresql://tb@/nowhere: cannot open the server database") as exc:
        with open_store(url, timeout_s=2):
            pass
    assert "s3cret" not in str(exc.value)


def test_opening_a_current_store_writes_nothing_so_readers_never_wait_for_a_writer(tmp_path):
    db = tmp_path / "s.sqlite"
    with open_store(db) as st:
        st.add_team("t")
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")  # a worker mid-write holds the lock
    try:
        with open_store(db, timeout_s=0.2) as st:  # before: the schema's write transaction waited here
            assert [t.name for t in st.teams()] == ["t"]
    finally:
        holder.rollback()
        holder.close()


def test_server_settings_that_cannot_work_are_refused_before_anything_starts(tmp_path):
    from thermalbench.errors import ConfigError
    from thermalbench.server.app import ServerConfig, serve

    with pytest.raises(ConfigError, match=r"uploads need a folder \(--storage DIR\) when its database is PostgreSQL"):
        ServerConfig(tmp_path / "gt", "postgresql://tb@/x")
    assert ServerConfig(tmp_path / "gt", tmp_path / "s.sqlite").uploads == tmp_path / "uploads"
    with pytest.raises(ConfigError, match=r"without the API \(--no-api\) at least one scoring worker is needed"):
        serve(ServerConfig(tmp_path / "gt", tmp_path / "s.sqlite"), workers=0, api=False)
    assert not (tmp_path / "s.sqlite").exists()


def test_a_version_1_store_gains_the_refusals_table_and_keeps_its_uploads(store_db):
    with open_store(store_db) as st:
        team = st.add_team("t").team
        st.add_upload(team, "a" * 64, 1, "u/1.zip", "ltd-v2", daily_limit=5)
        with st._write() as con:  # the store as version 1 left it
            con.execute("DROP TABLE refusals")
            con.execute("UPDATE store_meta SET value = '1' WHERE key = 'store_version'")
    with open_store(store_db) as st:
        assert [u.sha256 for u in st.uploads()] == ["a" * 64]
        st.refuse(team, 10, "a reason")
        with pytest.raises(LimitError, match=r"team 't': 1 refused uploads in the last 24 hours, the daily limit is 1"):
            st.check_limits(team, daily_limit=5, daily_refusals=1)


def test_refusals_and_uploads_have_their_own_daily_limits(store_db):
    t0 = 1_700_000_000 * SECOND
    with open_store(store_db) as st:
        team = st.add_team("t").team
        for k in range(3):
            st.refuse(team, 10, f"refused {k}", now_ns=t0 + k * SECOND)
        st.check_limits(team, daily_limit=1, daily_refusals=4, now_ns=t0 + 10 * SECOND)  # 3 of 4, no upload yet
        with pytest.raises(LimitError, match=r"3 refused uploads in the last 24 hours, the daily limit is 3"):
            st.check_limits(team, daily_limit=1, daily_refusals=3, now_ns=t0 + 10 * SECOND)
        st.check_limits(team, daily_limit=1, daily_refusals=3, now_ns=t0 + 86_401 * SECOND)  # a day later
        st.add_upload(team, "a" * 64, 1, "u/1.zip", "ltd-v3", daily_limit=5, now_ns=t0)
        with pytest.raises(LimitError, match=r"1 uploads in the last 24 hours, the daily limit is 1"):
            st.check_limits(team, daily_limit=1, daily_refusals=10, now_ns=t0 + 10 * SECOND)


@pytest.mark.parametrize("upload_id", [0, -1, 2**63, 10**30])
def test_an_id_no_upload_can_have_is_not_found(store_db, upload_id):
    with open_store(store_db) as st:
        team = st.add_team("t").team
        with pytest.raises(NotFoundError, match=r"^no upload -?\d+$"):
            st.upload(upload_id)
        with pytest.raises(NotFoundError, match=r"^no upload"):
            st.publish(team, upload_id)
