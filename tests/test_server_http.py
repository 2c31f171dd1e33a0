"""thermalbench serve over real HTTP on localhost: 20 uploads from 5 teams at once, each scored once with the CLI's
scores; 401 / 403 / 404 / 409 / 413 / 422 / 429; publishing; a team's own page; the server killed with kill -9
mid-queue and restarted, on SQLite and on PostgreSQL; no response holds a byte of the private ground truth."""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from thermalbench.harness.score import score_submission
from thermalbench.server.app import COOKIE
from thermalbench.server.policy import PUBLIC_KEYS, public_scores
from thermalbench.server.store import open_store

from .helpers import zip_submission

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
requests = pytest.importorskip("requests")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """``thermalbench serve`` in a process group of its own; ``storage``: its upload folder (needed with a
    PostgreSQL ``db``); ``api=False``: the scoring workers alone (``--no-api``)."""

    def __init__(self, gt: Path, db: Path | str, workers: int = 2, daily_limit: int = 10, storage: Path | None = None,
                 api: bool = True, daily_refusals: int = 100, max_upload_mb: float = 1.0,
                 tmpdir: Path | None = None) -> None:
        self.gt, self.db, self.workers, self.daily_limit = gt, db, workers, daily_limit
        self.daily_refusals, self.max_upload_mb, self.tmpdir = daily_refusals, max_upload_mb, tmpdir
        self.storage, self.api = storage, api
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> Server:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "thermalbench", "-q", "serve", "--gt", str(self.gt), "--db", str(self.db), "--port",
             str(self.port), "--workers", str(self.workers), "--max-upload-mb", f"{self.max_upload_mb:g}",
             "--daily-limit", str(self.daily_limit), "--daily-refusals", str(self.daily_refusals),
             *(["--storage", str(self.storage)] if self.storage else []), *([] if self.api else ["--no-api"])],
            start_new_session=True, env=os.environ | ({"TMPDIR": str(self.tmpdir)} if self.tmpdir else {}))
        if not self.api:
            return self
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                if requests.get(self.url + "/api/leaderboard", timeout=2).status_code == 200:
                    return self
            except requests.ConnectionError:
                time.sleep(0.2)
        raise AssertionError("the server did not start")

    def kill(self) -> None:
        assert self.proc is not None
        os.killpg(self.proc.pid, signal.SIGKILL)  # the server and its scoring workers, mid-queue
        self.proc.wait(30)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(30)


def _teams(db: Path | str, n: int) -> list[str]:
    with open_store(db) as st:
        return [st.add_team(f"team{k}").token for k in range(n)]


def _auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}", "Content-Type": "application/zip"}


def _wait_scored(url: str, token: str, ids: list[int], timeout_s: float = 600) -> dict[int, dict]:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        got = {i: requests.get(f"{url}/api/submissions/{i}", headers=_auth(token), timeout=10).json() for i in ids}
        if all(g["state"] in ("scored", "failed") for g in got.values()):
            return got
        time.sleep(0.5)
    raise AssertionError("uploads were not scored in time")


def test_uploads_from_5_teams_over_http_are_scored_once_and_only_their_team_sees_them(served, tmp_path,  # noqa: F811
                                                                                      store_db):
    """On both databases: SQLite, and PostgreSQL through the same code."""
    gt, good, bad = served
    db = store_db
    tokens = _teams(db, 5)
    srv = Server(gt, db, storage=tmp_path / "uploads").start()
    try:
        body = Path(good).read_bytes()
        assert requests.post(srv.url + "/api/submissions", data=body, timeout=10).status_code == 401
        r = requests.post(srv.url + "/api/submissions", data=body, headers=_auth("not-a-token"), timeout=10)
        assert r.status_code == 401 and r.json()["detail"] == "unknown API token"
        r = requests.post(srv.url + "/api/submissions", data=b"x" * (2 * 2**20), headers=_auth(tokens[0]), timeout=10)
        assert r.status_code == 413 and "larger than the server's limit of 1 MB" in r.json()["detail"]
        evil = io.BytesIO()
        with zipfile.ZipFile(evil, "w") as z:
            z.writestr("../../escape.tum", "1 0 0 0 0 0 0 1\n")
        r = requests.post(srv.url + "/api/submissions", data=evil.getvalue(), headers=_auth(tokens[0]), timeout=10)
        assert r.status_code == 422 and "escape.tum" in r.json()["detail"]
        assert not (tmp_path.parent / "escape.tum").exists()
        r = requests.post(srv.url + "/api/submissions", data=Path(bad).read_bytes(), headers=_auth(tokens[0]),
                          timeout=10)
        assert r.status_code == 422 and "unknown sequence(s) train7" in r.json()["detail"]

        def send(k: int) -> tuple[int, int]:
            r = requests.post(srv.url + "/api/submissions", data=body, headers=_auth(tokens[k % 5]), timeout=60)
            assert r.status_code == 202, r.text
            return k % 5, r.json()["id"]

        with ThreadPoolExecutor(20) as pool:
            sent = list(pool.map(send, range(20)))
        by_team: dict[int, list[int]] = {}
        for team, uid in sent:
            by_team.setdefault(team, []).append(uid)
        cli = public_scores(score_submission(good, gt, "ltd-v3").report.to_json())  # as served: the public metrics
        for team, ids in by_team.items():
            got = _wait_scored(srv.url, tokens[team], ids)
            assert all(g["state"] == "scored" and g["attempts"] == 1 for g in got.values())
            assert all({k: g["scores"][k] for k in ("trajectory", "depth", "loops", "average")} ==
                       {k: cli[k] for k in ("trajectory", "depth", "loops", "average")} for g in got.values())
            mine = requests.get(srv.url + "/api/submissions", headers=_auth(tokens[team]), timeout=10).json()
            assert sorted(m["id"] for m in mine) == sorted(ids) and all("path" not in m for m in mine)
        r = requests.get(f"{srv.url}/api/submissions/{by_team[1][0]}", headers=_auth(tokens[0]), timeout=10)
        assert r.status_code == 403 and r.json()["detail"] == f"upload {by_team[1][0]} is another team's"
        assert requests.get(f"{srv.url}/api/submissions/999", headers=_auth(tokens[0]), timeout=10).status_code == 404
        for bad_id in ("..%2F..%2Fgt", "-1x", "1;DROP"):
            assert requests.get(f"{srv.url}/api/submissions/{bad_id}", headers=_auth(tokens[0]),
                                timeout=10).status_code in (404, 422)
        # the daily limit: team 0 has 4 today, the limit is 10 per team; 6 more pass, the 7th is refused
        with open_store(db) as st:
            assert st.counts()["scored"] == 20
        assert requests.get(srv.url + "/api/leaderboard", timeout=10).json() == []  # nothing published yet
        r = requests.post(f"{srv.url}/api/submissions/{by_team[2][0]}/publish", headers=_auth(tokens[2]), timeout=10)
        assert r.status_code == 200 and r.json()["public"]
        assert requests.post(f"{srv.url}/api/submissions/{by_team[2][0]}/publish", headers=_auth(tokens[3]),
                             timeout=10).status_code == 403
        board = requests.get(srv.url + "/api/leaderboard", timeout=10).json()
        assert [b["id"] for b in board] == [by_team[2][0]] and board[0]["team"] == "team2"
        page = requests.get(srv.url + "/", timeout=10)
        assert page.status_code == 200 and "(team2)" in page.text and "<table" in page.text
        # the aligned track that the harness's score JSON keeps for plots is not served (its alignment places the
        # estimate on the ground truth), nor are the counts that depend on which frames have ground truth
        served = board + [requests.get(f"{srv.url}/api/submissions/{i}", headers=_auth(tokens[t]), timeout=10).json()
                          for t, ids in by_team.items() for i in ids]
        assert all(set(m) <= PUBLIC_KEYS[task] for b in served for task in ("trajectory", "depth", "loops")
                   for m in b["scores"][task].values())  # no track, no matched poses or completeness
        assert b"ground truth</text>" not in page.content
        # every route, every method: no byte of the private ground truth's files
        secret = [(gt / s / "poses.tum").read_bytes()[:120] for s in ("traj1", "traj2")]
        for s in ("traj1", "traj2"):  # and a pose from the middle of each sequence, without its stamp
            lines = (gt / s / "poses.tum").read_bytes().splitlines()
            secret.append(lines[len(lines) // 2].split(b" ", 1)[1])
        for png in sorted((gt / "traj1" / "depth").glob("*.png"))[:3]:  # the depth ground truth's pixel data
            data = png.read_bytes()
            secret.append(data[len(data) // 2: len(data) // 2 + 64])
        for path in ("/", "/api/leaderboard", "/api/submissions", f"/api/submissions/{by_team[0][0]}",
                     f"/api/submissions/{by_team[0][0]}/publish", "/api/submissions/1/../../gt/traj1/poses.tum",
                     "/gt/traj1/poses.tum", "/uploads/1", "/team", "/login", "/logout"):
            for method in ("GET", "POST", "PUT", "DELETE", "PATCH"):
                r = requests.request(method, srv.url + path, headers=_auth(tokens[0]), timeout=10)
                assert not any(s in r.content for s in secret), (method, path)
    finally:
        srv.stop()


def test_the_daily_limit_over_http_and_a_refused_upload_leaves_no_file(served, tmp_path):  # noqa: F811
    gt, good, _ = served
    db = tmp_path / "server.sqlite"
    (token,) = _teams(db, 1)
    srv = Server(gt, db, workers=1, daily_limit=2).start()
    try:
        body = Path(good).read_bytes()
        codes = [requests.post(srv.url + "/api/submissions", data=body, headers=_auth(token), timeout=30).status_code
                 for _ in range(3)]
        assert codes == [202, 202, 429]
        with zipfile.ZipFile(good) as z, zipfile.ZipFile(tmp_path / "other.zip", "w") as out:
            for item in z.infolist():
                out.writestr(item, z.read(item))
            out.writestr("run.json", "{}")  # another archive, another sha256
        r = requests.post(srv.url + "/api/submissions", data=(tmp_path / "other.zip").read_bytes(),
                          headers=_auth(token), timeout=30)
        assert r.status_code == 429 and "the daily limit is 2" in r.json()["detail"]
        # one file: the kept uploads' (the same archive twice); neither refused upload left one
        assert len(list((tmp_path / "uploads").rglob("*.zip"))) == 1
    finally:
        srv.stop()


def test_the_server_killed_mid_queue_loses_nothing_and_scores_nothing_twice(served, tmp_path, store_db):  # noqa: F811
    """On both databases: SQLite, and PostgreSQL through the same code."""
    gt, good, _ = served
    db = store_db
    tokens = _teams(db, 2)
    srv = Server(gt, db, workers=1, storage=tmp_path / "uploads").start()
    body = Path(good).read_bytes()
    ids = [requests.post(srv.url + "/api/submissions", data=body, headers=_auth(tokens[k % 2]), timeout=60).json()["id"]
           for k in range(8)]
    srv.kill()
    with open_store(db) as st:
        before = st.counts()
    assert before["queued"] + before["scoring"] > 0 and sum(before.values()) == 8  # killed mid-queue, nothing lost
    srv2 = Server(gt, db, workers=2, storage=tmp_path / "uploads").start()
    try:
        for k in range(2):
            _wait_scored(srv2.url, tokens[k], ids[k::2])
        with open_store(db) as st:
            ups = st.uploads()
        assert [u.id for u in ups] == ids and all(u.state == "scored" for u in ups)
        assert all(json.loads(u.score_json)["trajectory"] for u in ups)
    finally:
        srv2.stop()


def test_a_browser_sorts_the_leaderboard_and_opens_a_methods_plots(served, tmp_path):  # noqa: F811
    """Headless Chromium (Playwright) on the served page: a column sorts both ways on a click, and a method's
    plots open from its name."""
    import shutil

    sync_api = pytest.importorskip("playwright.sync_api")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no Chromium on this machine (make install puts Debian's chromium there)")
    gt, good, _ = served
    worse = tmp_path / "worse"
    with zipfile.ZipFile(good) as z:
        z.extractall(worse)
    for name in ("traj1", "traj2"):  # another team's estimate, 2 m off sideways on every other pose
        path = worse / "trajectories" / f"{name}.tum"
        rows = [ln.split() for ln in path.read_text().splitlines()]
        path.write_text("".join(" ".join([r[0], str(float(r[1]) + 2.0 * (k % 2)), *r[2:]]) + "\n"
                                for k, r in enumerate(rows)))
    worse_zip = shutil.make_archive(str(tmp_path / "worse"), "zip", worse)
    db = tmp_path / "server.sqlite"
    tokens = _teams(db, 2)
    srv = Server(gt, db, workers=1).start()
    try:
        ids = [requests.post(srv.url + "/api/submissions", data=Path(p).read_bytes(), headers=_auth(t),
                             timeout=60).json()["id"] for p, t in ((good, tokens[0]), (worse_zip, tokens[1]))]
        for uid, token in zip(ids, tokens):
            _wait_scored(srv.url, token, [uid])
            assert requests.post(f"{srv.url}/api/submissions/{uid}/publish", headers=_auth(token),
                                 timeout=10).status_code == 200
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
            page = browser.new_page()
            page.goto(srv.url + "/")
            table = page.locator("table.board").first
            names = table.locator("tbody tr td:first-child")
            header = table.locator("th[data-col='1']")  # the first figure column (ATE of the first sequence)
            header.click()
            up = names.all_inner_texts()
            header.click()
            down = names.all_inner_texts()
            assert sorted(up) == ["oracle 1 (team0)", "oracle 1 (team1)"] and down == up[::-1]
            details = page.locator("details.method").first
            assert not details.evaluate("d => d.open") and not details.locator("svg").first.is_visible()
            details.locator("summary").click()
            plot = details.locator("svg").first
            assert details.evaluate("d => d.open") and plot.is_visible() and plot.bounding_box()["width"] > 100
            browser.close()
    finally:
        srv.stop()


def _replaced(archive: str | Path, out: Path, name: str, body: bytes) -> Path:
    """``archive`` with its entry ``name`` holding ``body`` instead."""
    with zipfile.ZipFile(archive) as z, zipfile.ZipFile(out, "w") as w:
        for item in z.infolist():
            w.writestr(item, body if item.filename == name else z.read(item))
        assert name in z.namelist(), name
    return out


def test_the_hostile_archives_of_validate_are_refused_with_its_messages(served, tmp_path):  # noqa: F811
    """The archive attacks of tests/test_harness.py, posted: each is 422 with validate's message, and nothing is kept
    (no file in the server's storage, no row in its database)."""

    gt, good, _ = served
    cases = [(zip_submission(tmp_path / "a.zip", [("../evil.txt", b"x")]), "points outside the submission"),
             (zip_submission(tmp_path / "b.zip", [("/abs/evil.txt", b"x")]), "points outside the submission"),
             (zip_submission(tmp_path / "c.zip", [], symlink="trajectories/traj1.tum"), "is a symlink"),
             (zip_submission(tmp_path / "d.zip", [("trajectories/traj1.tum", b"\0" * 20_000_000)]), "zip bomb")]
    data = Path(good).read_bytes()
    (tmp_path / "trunc.zip").write_bytes(data[: len(data) // 2])
    cases.append((tmp_path / "trunc.zip", "not a zip archive or a folder"))
    # well-formed archives of malformed files: validate's message names the file and line
    for k, (name, body, message) in enumerate([
            ("trajectories/traj1.tum", b"1 2 3\n", "the archive:trajectories/traj1.tum:1: expected 8 columns"),
            ("trajectories/traj1.tum", b"1 0 0 0 0 0 0 1\n\xff\xfe\n", "trajectories/traj1.tum: not UTF-8 text"),
            ("trajectories/traj1.tum", b"1 nan 0 0 0 0 0 1\n", "trajectories/traj1.tum:1: non-finite value"),
            ("meta.yaml", b"a: &a [1]\nb: *a\n", "meta.yaml: not valid YAML: alias *a is not allowed"),
            ("depth/traj1/000000.npy", b"garbage", "depth/traj1/000000.npy: not a readable .npy array"),
            ("loops/traj1.csv", b"x,y\n1\n", "loops/traj1.csv:1: the header must be query,match,score")]):
        cases.append((_replaced(good, tmp_path / f"m{k}.zip", name, body), message))
    db = tmp_path / "server.sqlite"
    (token,) = _teams(db, 1)
    srv = Server(gt, db, workers=1).start()
    try:
        for archive, message in cases:
            r = requests.post(srv.url + "/api/submissions", data=archive.read_bytes(), headers=_auth(token), timeout=30)
            assert r.status_code == 422 and message in r.json()["detail"], (archive.name, r.text)
            assert str(tmp_path) not in r.json()["detail"]  # the server's own paths are not shown
    finally:
        srv.stop()
    assert not [p for p in (tmp_path / "uploads").rglob("*") if p.is_file()]
    with open_store(db) as st:
        assert st.uploads() == []
    assert not (tmp_path / "evil.txt").exists() and not Path("/abs/evil.txt").exists()


def test_a_teams_page_and_publishing_an_unscored_upload(served, tmp_path):  # noqa: F811
    """The API alone (``--workers 0``) keeps an upload queued: publishing it is 409. A team's page (``/team``)
    shows its own uploads only, from the token in the header or in the cookie ``/login`` sets; the cookie never
    authorises an API call. A scoring-only server (``--no-api``) then scores the queue, and the page shows the
    harness's tables of the team's unpublished result."""
    gt, good, _ = served
    db = tmp_path / "server.sqlite"
    tokens = _teams(db, 2)
    srv = Server(gt, db, workers=0).start()
    scorer = None
    try:
        body = Path(good).read_bytes()
        mine = requests.post(srv.url + "/api/submissions", data=body, headers=_auth(tokens[0]), timeout=30).json()
        theirs = requests.post(srv.url + "/api/submissions", data=body, headers=_auth(tokens[1]), timeout=30).json()
        r = requests.post(f"{srv.url}/api/submissions/{mine['id']}/publish", headers=_auth(tokens[0]), timeout=10)
        assert r.status_code == 409 and r.json()["detail"] == (f"upload {mine['id']} is queued; only a scored upload "
                                                               "can be published")
        r = requests.get(srv.url + "/team", allow_redirects=False, timeout=10)
        assert r.status_code == 303 and r.headers["location"] == "/login"
        r = requests.get(srv.url + "/team", headers=_auth("nope"), timeout=10)
        assert r.status_code == 401
        page = requests.get(srv.url + "/team", headers=_auth(tokens[0]), timeout=10)
        assert page.status_code == 200 and "team team0" in page.text and "queued" in page.text
        assert f"<td>{mine['id']}</td>" in page.text and f"<td>{theirs['id']}</td>" not in page.text
        assert page.headers["cache-control"] == "private, no-store"
        with requests.Session() as browser:
            assert "name='token'" in browser.get(srv.url + "/login", timeout=10).text
            r = browser.post(srv.url + "/login", data={"token": "wrong"}, timeout=10)
            assert r.status_code == 401 and "Unknown API token." in r.text and not browser.cookies
            r = browser.post(srv.url + "/login", data={"token": tokens[1]}, allow_redirects=False, timeout=10)
            assert r.status_code == 303 and r.headers["location"] == "/team"
            cookie = r.headers["set-cookie"]
            assert "HttpOnly" in cookie and "SameSite=strict" in cookie and tokens[1] in cookie
            page = browser.get(srv.url + "/team", timeout=10)
            assert "team team1" in page.text and f"<td>{theirs['id']}</td>" in page.text
            # the cookie shows pages; it never authorises the API (another site's form cannot act for the team)
            assert browser.get(srv.url + "/api/submissions", timeout=10).status_code == 401
            assert browser.post(f"{srv.url}/api/submissions/{theirs['id']}/publish", timeout=10).status_code == 401
            assert browser.post(srv.url + "/api/submissions", data=body, timeout=10).status_code == 401
            assert browser.post(srv.url + "/logout", allow_redirects=False, timeout=10).status_code == 303
            assert not browser.cookies and browser.get(srv.url + "/team", allow_redirects=False,
                                                       timeout=10).status_code == 303
            browser.cookies.set(COOKIE, "a-token-that-was-revoked", domain="127.0.0.1")
            r = browser.get(srv.url + "/team", allow_redirects=False, timeout=10)
            assert r.status_code == 303 and r.headers["location"] == "/login" and not browser.cookies
        scorer = Server(gt, db, workers=1, storage=tmp_path / "uploads", api=False).start()
        _wait_scored(srv.url, tokens[0], [mine["id"]])
        page = requests.get(srv.url + "/team", headers=_auth(tokens[0]), timeout=10)
        assert "<table class='board'" in page.text and f"oracle 1 (upload {mine['id']})" in page.text
        assert requests.get(srv.url + "/api/leaderboard", timeout=10).json() == []  # unpublished: the team's only
        assert b"ground truth</text>" not in page.content
    finally:
        srv.stop()
        if scorer is not None:
            scorer.stop()


def test_a_database_that_cannot_be_read_is_503_and_its_reason_is_logged_not_served(served, tmp_path):  # noqa: F811
    gt, _, _ = served
    db = tmp_path / "server.sqlite"
    (token,) = _teams(db, 1)
    srv = Server(gt, db, workers=0).start()
    try:
        for p in tmp_path.glob("server.sqlite*"):  # the disk under the server goes bad
            p.write_bytes(b"this is no longer a database" * 200)
        r = requests.get(srv.url + "/api/submissions", headers=_auth(token), timeout=10)
        assert r.status_code == 503 and r.json()["detail"] == ("the server's database cannot be read at the moment; "
                                                               "try again later")
        assert str(tmp_path) not in r.text  # the reason, with the server's paths, goes to the server's log
    finally:
        srv.stop()


def _three_pose_archive(path: Path, gt: Path, frames: dict[str, list[int]]) -> Path:
    """The attack's upload: for each sequence, 3 poses at ``frames``, anywhere (here: far from everything), identity
    rotations. Scored, their Sim(3) alignment would put their centroid on the ground truth's of those frames."""
    from thermalbench.dataset import Dataset

    ds = Dataset(gt)
    entries = []
    for seq, idx in frames.items():
        stamps = ds.sequence(seq).stamps_ns[idx]
        rows = [f"{st // 10**9}.{st % 10**9:09d} {5000.0 + 7 * k} {-3000.0 + k * k} 0 0 0 0 1" for k, st in enumerate(stamps)]
        entries.append((f"trajectories/{seq}.tum", ("\n".join(rows) + "\n").encode()))
    return zip_submission(path, entries)


def _guess(scores: dict | None, seq: str):
    """What the attack reads off a score: the centroid of the aligned estimate, where the score has one."""
    import numpy as np

    track = ((scores or {}).get("trajectory", {}).get(seq) or {}).get("track") or {}
    return np.mean(track["est"], 0) if track.get("est") else None


def test_the_3_pose_inference_attack_over_http_recovers_no_ground_truth_position(served, tmp_path):  # noqa: F811
    """4 uploads of 3 poses per test sequence: against the harness's own score JSON (what the server served before
    ltd-v3's policy) the aligned centroid lands within centimetres of the ground truth's; the server refuses each
    (coverage), so nothing is recovered, and a scored full upload shows aggregates only: no position at all."""
    import numpy as np

    from thermalbench.dataset import Dataset

    gt, good, _ = served
    ds = Dataset(gt)
    db = tmp_path / "server.sqlite"
    (token,) = _teams(db, 1)
    attacks = [{"traj1": [10 + 90 * k, 40 + 90 * k, 70 + 90 * k], "traj2": [10 + 40 * k, 20 + 40 * k, 30 + 40 * k]}
               for k in range(4)]
    archives = [_three_pose_archive(tmp_path / f"attack{k}.zip", gt, a) for k, a in enumerate(attacks)]
    truth = {}
    for k, a in enumerate(attacks):
        for seq, idx in a.items():
            frames = ds.sequence(seq).frames
            valid = np.flatnonzero(frames["pose_valid"])
            truth[k, seq] = ds.sequence(seq).poses().positions[np.searchsorted(valid, idx)].mean(0)
    # the attack is real: on the unredacted score JSON it recovers each ground-truth centroid to within 1 cm
    doc = score_submission(archives[0], gt, "ltd-v3").report.to_json()
    assert all(np.linalg.norm(_guess(doc, s) - truth[0, s]) < 0.01 for s in ("traj1", "traj2"))
    srv = Server(gt, db, workers=1).start()
    try:
        for k, archive in enumerate(archives):
            r = requests.post(srv.url + "/api/submissions", data=archive.read_bytes(), headers=_auth(token), timeout=30)
            assert r.status_code == 422 and "3 poses cover 0.5 % of the sequence's 600 frames" in r.json()["detail"]
            assert "matched" not in r.json()["detail"]  # the refusal counts frames, not ground-truth poses
            for seq in ("traj1", "traj2"):
                got = _guess(r.json().get("scores"), seq)
                assert got is None or np.linalg.norm(got - truth[k, seq]) > 10.0
        r = requests.post(srv.url + "/api/submissions", data=Path(good).read_bytes(), headers=_auth(token), timeout=30)
        assert r.status_code == 202, r.text
        (scored,) = _wait_scored(srv.url, token, [r.json()["id"]]).values()
        text = json.dumps(scored)
        assert scored["state"] == "scored" and "track" not in text and "matched_poses" not in text
        assert all(_guess(scored["scores"], s) is None for s in ("traj1", "traj2"))
        numbers = [float(x) for x in __import__("re").findall(r"-?\d+\.\d+", text)]
        near = [truth[0, s] for s in ("traj1", "traj2")]  # no served number is a ground-truth coordinate
        assert not any(abs(v - c) < 1e-3 for v in numbers for p in near for c in p[:2] if abs(c) > 1.0)
    finally:
        srv.stop()
    with open_store(db) as st:
        assert len(st.uploads()) == 1


def _bomb(path: Path, entries: int = 100, size: int = 5_000_000) -> Path:
    """An archive of about 3 MB that unpacks to 500 MB, each entry under the CLI's 200x ratio, of a sequence the
    test split lacks (the probe's case: refused only after unpacking it all)."""
    import numpy as np

    rng = np.random.default_rng(0)
    a = np.zeros(size, np.uint8)
    idx = rng.integers(0, size, size // 900)
    a[idx] = rng.integers(1, 256, len(idx))
    block = a.tobytes()
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("meta.yaml", b"method: x\nversion: '1'\n")
        for k in range(entries):
            z.writestr(f"trajectories/train7_{k:03d}.tum", block)
    return path


def _written(pid: int) -> int:
    """Bytes the process has passed to write() so far (``wchar``: files, sockets, whatever the disk)."""
    for line in Path(f"/proc/{pid}/io").read_text().splitlines():
        if line.startswith("wchar:"):
            return int(line.split()[1])
    raise AssertionError("no wchar in /proc/PID/io")


def test_a_refused_3_mb_archive_that_unpacks_to_500_mb_writes_a_few_mb_and_counts_as_a_refusal(served, tmp_path):  # noqa: F811
    gt, good, _ = served
    bomb = _bomb(tmp_path / "bomb.zip")
    with zipfile.ZipFile(bomb) as z:
        unpacked = sum(i.file_size for i in z.infolist())
    assert bomb.stat().st_size < 3.5 * 2**20 and unpacked >= 500_000_000
    db = tmp_path / "server.sqlite"
    (token,) = _teams(db, 1)
    (tmp_path / "tmp").mkdir()
    srv = Server(gt, db, workers=0, daily_refusals=2, max_upload_mb=8, tmpdir=tmp_path / "tmp").start()
    try:
        assert srv.proc is not None
        before = _written(srv.proc.pid)
        r = requests.post(srv.url + "/api/submissions", data=bomb.read_bytes(), headers=_auth(token), timeout=60)
        written = _written(srv.proc.pid) - before
        assert r.status_code == 422 and "unknown sequence(s) train7_000" in r.json()["detail"]
        # its body (a temporary file of the upload folder), the refusal's row: nothing unpacked
        assert written < bomb.stat().st_size + 2 * 2**20, written
        print(f"refused a {bomb.stat().st_size} B archive of {unpacked} B: the server wrote {written} B")
        assert not list((tmp_path / "tmp").iterdir()) and not list((tmp_path / "uploads").rglob("*.zip*"))
        r = requests.post(srv.url + "/api/submissions", data=bomb.read_bytes(), headers=_auth(token), timeout=60)
        assert r.status_code == 422
        # two refusals today, the limit is 2: the next upload, good or not, is 429 before its body is read
        before = _written(srv.proc.pid)
        r = requests.post(srv.url + "/api/submissions", data=Path(good).read_bytes(), headers=_auth(token), timeout=60)
        assert r.status_code == 429 and r.json()["detail"] == ("team 'team0': 2 refused uploads in the last 24 hours, "
                                                               "the daily limit is 2")
        assert _written(srv.proc.pid) - before < 64 * 1024
    finally:
        srv.stop()
    with open_store(db) as st:
        assert st.uploads() == []


def test_the_probes_requests_are_4xx_with_one_line(served, tmp_path):  # noqa: F811
    """Each was HTTP 500 before: an upload id beyond int64, a 5000-digit TUM stamp, a zip whose top folder holds a
    folder of its own name."""
    gt, good, _ = served
    db = tmp_path / "server.sqlite"
    (token,) = _teams(db, 1)
    with zipfile.ZipFile(good) as z:
        tum = z.read("trajectories/traj2.tum").decode().splitlines()
    tum[3] = " ".join(["9" * 5000 + ".0", *tum[3].split()[1:]])
    big_stamp = _replaced(good, tmp_path / "big.zip", "trajectories/traj2.tum", ("\n".join(tum) + "\n").encode())
    nested = tmp_path / "nested.zip"
    with zipfile.ZipFile(good) as z, zipfile.ZipFile(nested, "w") as out:
        for item in z.infolist():
            if not item.is_dir():
                out.writestr("trajectories/" + item.filename, z.read(item))
    srv = Server(gt, db, workers=0).start()
    try:
        for path in (f"/api/submissions/{2**63}", f"/api/submissions/{10**30}"):
            r = requests.get(srv.url + path, headers=_auth(token), timeout=10)
            assert r.status_code == 404 and r.json()["detail"].startswith("no upload ") and "\n" not in r.text
        r = requests.post(f"{srv.url}/api/submissions/{10**30}/publish", headers=_auth(token), timeout=10)
        assert r.status_code == 404
        r = requests.post(srv.url + "/api/submissions", data=big_stamp.read_bytes(), headers=_auth(token), timeout=30)
        assert r.status_code == 422 and "traj2.tum:4" in r.json()["detail"] and len(r.json()["detail"]) < 400
        r = requests.post(srv.url + "/api/submissions", data=nested.read_bytes(), headers=_auth(token), timeout=30)
        assert r.status_code == 202, r.text  # the archive of a folder named trajectories: its own submission
    finally:
        srv.stop()
