"""Shared fixtures: small synthetic drives written by the library itself."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

from thermalbench.synth import SynthConfig, synthesize

from .helpers import LAP, REPO, SLOW_FIXTURES, SMALL, dense_depth, fast_ingest, oracle_submission, release_source

# the checksum cache of scoring's ground-truth checks: one per test run, not the user's, removed when the run ends
# (they were left behind, one per run, before 2026-12-17)
if "THERMALBENCH_CACHE" not in os.environ:
    os.environ["THERMALBENCH_CACHE"] = tempfile.mkdtemp(prefix="tb-cache-")
    atexit.register(shutil.rmtree, os.environ["THERMALBENCH_CACHE"], True)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The fast tier stays fast: a test that is not marked ``slow`` but reaches a fixture of ``SLOW_FIXTURES``
    (directly or through another fixture) is a collection error that names both."""
    bad = []
    for item in items:
        if item.get_closest_marker("slow") is not None:
            continue
        reached = sorted(SLOW_FIXTURES.intersection(getattr(item, "fixturenames", ())))
        if reached:
            bad.append(f"{item.nodeid} (uses {', '.join(reached)})")
    if bad:
        raise pytest.UsageError("tests not marked slow use a slow fixture (mark them @pytest.mark.slow, or give them a "
                                "fast fixture): " + "; ".join(bad))


@pytest.fixture(scope="session")
def small_drives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """One small drive per format, written once per test session."""
    out = {}
    for fmt in ("ros1", "ros2", "mcap"):
        d = tmp_path_factory.mktemp(f"synth_{fmt}")
        out[fmt] = synthesize(d, SynthConfig(format=fmt, **SMALL))
    return out


@pytest.fixture(scope="session")
def warp_drive(tmp_path_factory: pytest.TempPathFactory):
    """A 2.5 s drive at 320x240 for the photometric consistency and depth checks."""
    d = tmp_path_factory.mktemp("synth_warp")
    return synthesize(d, SynthConfig(format="ros1", duration_s=2.5, width=320, height=240, seed=5,
                                     thermal_drop_prob=0.0, duplicate_prob=0.0, truth_depth_every=5))


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """A dataset of one 3 s synthetic sequence ``s`` (no RGB, no depth ground truth): (root, sequence)."""
    from thermalbench.ingest import ingest

    src = tmp_path_factory.mktemp("tiny_src")
    synthesize(src, SynthConfig(duration_s=3.0, width=96, height=64, seed=2))
    root = tmp_path_factory.mktemp("tiny_ds")
    ingest([src / "recording.bag"], src / "calib.yaml", root, "s", fast_ingest(write_rgb=False, depth_gt=False))
    return root, "s"


@pytest.fixture(scope="session")
def ray_cluster():
    """A local Ray cluster of 2 CPUs, started for the tests that use it (skipped without the ray package)."""
    import os
    import shutil
    import socket
    import subprocess
    import sys
    import tempfile

    pytest.importorskip("ray", reason="the ray extra is not installed (pip install -e '.[ray]')")
    ray_bin = Path(sys.executable).parent / "ray"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    import secrets

    tmp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Ray's socket paths must stay under 108 bytes
    # Ray 2.61 asks every cluster for a token: one for this cluster, given to this process's driver too
    saved = {k: os.environ.get(k) for k in ("RAY_AUTH_TOKEN", "PYTHONPATH")}
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PYTHONPATH": str(REPO)}  # the workers import tests.*
    subprocess.run([str(ray_bin), "start", "--head", "--num-cpus", "2", "--port", str(port), "--temp-dir", str(tmp),
                    "--include-dashboard", "false", "--disable-usage-stats"], check=True, env=env,
                   capture_output=True, timeout=180)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([str(ray_bin), "stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(tmp, ignore_errors=True)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _pg_bindir() -> Path | None:
    """Where PostgreSQL's initdb and pg_ctl are (Debian keeps them under /usr/lib/postgresql/N/bin), or None."""
    for cand in sorted(Path("/usr/lib/postgresql").glob("*/bin"), reverse=True):
        if (cand / "initdb").exists() and (cand / "pg_ctl").exists():
            return cand
    found = shutil.which("initdb")
    return Path(found).parent if found and shutil.which("pg_ctl") else None


@pytest.fixture(scope="session")
def pg_cluster():
    """A throwaway PostgreSQL server for the tests of the server's PostgreSQL option: a cluster made by initdb in a
    private folder, listening on a Unix socket only, stopped and removed at the end. Root runs it as the
    ``postgres`` user (PostgreSQL refuses root). Skipped without PostgreSQL's binaries or psycopg. Yields a
    function giving the URL of a new empty database."""
    import itertools
    import subprocess

    pytest.importorskip("psycopg", reason="psycopg is not installed (the server extra: pip install -e '.[server]')")
    bindir = _pg_bindir()
    if bindir is None:
        pytest.skip("PostgreSQL's initdb/pg_ctl are not installed (Debian: apt-get install postgresql; make "
                    "install does it as root)")
    as_user: list[str] = []
    tmp = Path(tempfile.mkdtemp(prefix="tbpg", dir="/tmp"))  # short: the socket path must stay under 108 bytes
    if os.geteuid() == 0:
        import pwd

        try:
            pw = pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no postgres user to run PostgreSQL as")
        os.chown(tmp, pw.pw_uid, pw.pw_gid)
        as_user = ["runuser", "-u", "postgres", "--"]
    data = tmp / "data"
    subprocess.run([*as_user, str(bindir / "initdb"), "-D", str(data), "-A", "trust", "-U", "tb", "-E", "UTF8",
                    "--no-sync"], check=True, capture_output=True, timeout=120)
    opts = f"-k {tmp} -c listen_addresses='' -p 5432 -c fsync=off -c max_connections=100"
    subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-o", opts, "-l", str(tmp / "log"), "-w",
                    "start"], check=True, capture_output=True, timeout=120)
    import psycopg

    admin = f"postgresql://tb@/postgres?host={tmp}&port=5432"
    counter = itertools.count()

    def new_database() -> str:
        name = f"tb{os.getpid()}_{next(counter)}"
        with psycopg.connect(admin, autocommit=True) as con:
            con.execute(f"CREATE DATABASE {name}")
        return f"postgresql://tb@/{name}?host={tmp}&port=5432"

    try:
        yield new_database
    finally:
        subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop"],
                       capture_output=True, timeout=120)
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture(params=["sqlite", "postgresql"])
def store_db(request, tmp_path):
    """The server database of a test, once per backend: an SQLite file in ``tmp_path``, then a new PostgreSQL
    database (:func:`pg_cluster`; skipped where PostgreSQL is absent)."""
    if request.param == "sqlite":
        return tmp_path / "server.sqlite"
    return request.getfixturevalue("pg_cluster")()


@pytest.fixture(scope="session")
def served(tmp_path_factory):
    """(private ground truth, a good submission archive, one with a trajectory of a sequence the test split lacks)."""
    from thermalbench.release import release

    root = tmp_path_factory.mktemp("served")
    src = release_source(root / "src")
    release(src, root / "public", root / "gt")
    sub = oracle_submission(src, root / "s")
    (sub / "trajectories" / "train1.tum").unlink()
    dense_depth(sub, "traj1", 2 * LAP)  # the server scores a sequence's depth only where it covers 90 % of it
    good = shutil.make_archive(str(root / "good"), "zip", sub)
    shutil.copy(sub / "trajectories" / "traj2.tum", sub / "trajectories" / "train7.tum")
    bad = shutil.make_archive(str(root / "bad"), "zip", sub)
    return root / "gt", good, bad
