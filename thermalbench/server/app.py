"""The evaluation server's HTTP API (FastAPI), over the server's database (:mod:`thermalbench.server.store`).

Routes (``Authorization: Bearer TOKEN`` where marked *team*)::

    POST /api/submissions              team  body: the submission archive (.zip); 202 {id, sha256, state}; 422 with
                                             the reason where refused (that counts toward --daily-refusals)
    GET  /api/submissions              team  the team's uploads
    GET  /api/submissions/{id}         team  one of them: state, error, scores (403: another team's)
    POST /api/submissions/{id}/publish team  show a scored upload on the leaderboard (?public=false hides it)
    GET  /api/leaderboard                    the published scores (JSON)
    GET  /                                   the leaderboard page (the harness's HTML), per benchmark config
    GET  /team                         team  the team's own results page: every upload, published or not (the
                                             token from the header, or the cookie /login sets)
    GET  /login, POST /login, POST /logout   a form that keeps a token in an HttpOnly cookie, for /team only

An upload is stored (under its sha256) only after the checks of the benchmark config's server policy
(:mod:`thermalbench.server.policy`: its zip's central directory before anything is unpacked, then its coverage of
each sequence) and the archive checks of ``thermalbench validate`` pass against the private ground truth's frame
tables; its scoring happens in the worker processes (:mod:`thermalbench.server.worker`), never on the request path.
No route reads a file of the ground truth or another team's archive, and a score is shown only as the policy's public
aggregates (:func:`thermalbench.server.policy.public_scores`): no aligned track, no per-frame counts.
"""

# no ``from __future__ import annotations``: FastAPI reads the routes' annotations (Request, which is imported where
# the app is made, so that thermalbench imports without the server extra) as objects
import hashlib
import json
import logging
import os
import tempfile
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from thermalbench.errors import ConfigError
from thermalbench.harness.leaderboard import Row
from thermalbench.server.policy import public_metrics, public_scores
from thermalbench.server.sql import is_postgres
from thermalbench.server.store import (
    DatabaseError,
    ForbiddenError,
    LimitError,
    NotFoundError,
    StoreError,
    Team,
    Upload,
    open_store,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServerConfig:
    """``gt``: the private ground truth (thermalbench release --private); ``db``: the server's database, an SQLite
    file or a ``postgresql://`` URL; ``storage``: where uploads are kept (default: ``uploads/`` beside an SQLite
    database; required with PostgreSQL); ``max_upload_mb``: the largest archive accepted; ``daily_limit``: uploads
    per team per 24 hours; ``daily_refusals``: refused uploads per team per 24 hours (a team at either limit is
    refused before its request's body is read); ``concurrent_checks``: uploads unpacked and validated at
    once (the others wait); ``benchmark_config``: the config scored with, one with a ``server``
    policy (ltd-v3 and later)."""

    gt: Path
    db: str | Path
    storage: Path | None = None
    max_upload_mb: float = 512.0
    daily_limit: int = 5
    benchmark_config: str = "ltd-v3"
    daily_refusals: int = 10
    concurrent_checks: int = 2

    def __post_init__(self) -> None:
        if self.storage is None and is_postgres(self.db):
            raise ConfigError("the server's uploads need a folder (--storage DIR) when its database is PostgreSQL")

    @property
    def uploads(self) -> Path:
        return self.storage or Path(self.db).parent / "uploads"


def _public_view(up: Upload, team_name: str | None = None) -> dict[str, Any]:
    """What a team may see of its upload: never the server-side path."""
    d = {k: v for k, v in asdict(up).items() if k not in ("path", "lease_owner", "lease_until_ns", "score_json")}
    d["scores"] = _scores(up)
    if team_name is not None:
        d["team"] = team_name
    return d


def _scores(up: Upload) -> dict[str, Any] | None:
    return None if up.score_json is None else public_scores(json.loads(up.score_json))


def public_row(up: Upload, shown_as: str) -> Row:
    """The leaderboard row of a scored upload as the server shows it, labelled ``method version (shown_as)``: the
    public metrics only (no track, so its plots are the loop PR curves alone)."""
    from thermalbench.harness.leaderboard import row_of
    from thermalbench.harness.report import ScoreReport

    rep = ScoreReport.from_json(json.loads(up.score_json or "{}"), f"upload {up.id}")
    row = row_of(rep, label=f"{rep.meta.method} {rep.meta.version} ({shown_as})")
    for task in ("trajectory", "depth", "loops"):
        setattr(row, task, {s: public_metrics(task, m) for s, m in getattr(row, task).items()})
    return row


COOKIE = "thermalbench_token"
_PAGE_CSS = ("body{font-family:system-ui,sans-serif;margin:2em;max-width:70em}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:.2em .5em;text-align:left}.failed{color:#a00}")


def _login_html(message: str) -> str:
    import html

    note = f"<p class='failed'>{html.escape(message)}</p>" if message else ""
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>thermalbench: sign in</title>"
            f"<style>{_PAGE_CSS}</style></head><body><h1>Your team's results</h1>{note}"
            "<form method='post' action='/login'><label>API token (from the benchmark's admin) "
            "<input type='password' name='token' autocomplete='off' size='50'></label> "
            "<button type='submit'>Show our results</button></form><p><a href='/'>The leaderboard</a></p>"
            "</body></html>")


def _utc(ns: int | None) -> str:
    import datetime as dt

    if ns is None:
        return ""
    return dt.datetime.fromtimestamp(ns / 1e9, dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def team_html(team: Team, uploads: list[Upload]) -> str:
    """A team's own results page: a table of every upload (state, error, published or not), then the harness's
    tables and plots of the scored ones (without the ground-truth track, as everywhere on the server)."""
    import html

    from thermalbench.harness.leaderboard import build_tables, render_tables

    cells = []
    rows = []
    for u in uploads:
        label = ""
        if u.score_json is not None:
            rows.append(public_row(u, f"upload {u.id}"))
            label = rows[-1].method
        cls = " class='failed'" if u.state == "failed" else ""
        cells.append(f"<tr{cls}><td>{u.id}</td><td>{html.escape(_utc(u.uploaded_ns))}</td><td>{u.state}</td>"
                     f"<td>{'yes' if u.public else 'no'}</td><td>{html.escape(label)}</td>"
                     f"<td>{html.escape(u.error or '')}</td><td><code>{u.sha256[:16]}</code></td></tr>")
    table = ("<table class='uploads'><thead><tr><th>upload</th><th>uploaded</th><th>state</th><th>published</th>"
             "<th>method</th><th>error</th><th>sha256</th></tr></thead><tbody>" + "".join(cells) + "</tbody></table>"
             if cells else "<p>No uploads yet.</p>")
    preamble = (f"<p>Every upload of team <b>{html.escape(team.name)}</b>, published or not; only you see the "
                "unpublished ones. Publish one with <code>POST /api/submissions/ID/publish</code>.</p>" + table +
                "<form method='post' action='/logout'><button type='submit'>Sign out</button></form>")
    title = f"thermalbench: team {team.name}"
    return render_tables(build_tables(rows) if rows else [], "html", [], rows, title=title, preamble=preamble)


def create_app(cfg: ServerConfig) -> Any:
    """The FastAPI application (``uvicorn`` serves it: :func:`serve`)."""
    from fastapi import FastAPI, HTTPException, Request
    from fastapi.concurrency import run_in_threadpool
    from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response

    from thermalbench.dataset import Dataset
    from thermalbench.errors import ThermalBenchError
    from thermalbench.harness.config import load_benchmark_config
    from thermalbench.harness.submission import open_submission, validate_submission
    from thermalbench.server.policy import check_coverage, entry_budget

    bench = load_benchmark_config(cfg.benchmark_config)
    if bench.server is None:
        raise ConfigError(f"benchmark config {bench.name} has no server policy (its 'server' section); the evaluation "
                          "server serves ltd-v3 or later")
    policy = bench.server
    gt = Dataset(cfg.gt)
    budget = entry_budget(gt, policy)  # from the frame tables and calibrations: no ground-truth file is read
    app = FastAPI(title="thermalbench evaluation server", docs_url=None, redoc_url=None, openapi_url=None)
    limit = int(cfg.max_upload_mb * 2**20)
    cfg.uploads.mkdir(parents=True, exist_ok=True)
    # uploads being checked at once (each unpacks at most a full submission): the others wait their turn
    checking = threading.BoundedSemaphore(cfg.concurrent_checks)
    with open_store(cfg.db):  # created with its schema before the first request
        pass

    def team_of(request: Request, cookie: bool = False) -> Team:
        """The team of the request's API token: the ``Authorization`` header's, or (``cookie``: the read-only pages
        only, never a route that changes anything, so no other site can act with it) the login cookie's."""
        auth = request.headers.get("authorization", "")
        scheme, _, token = auth.partition(" ")
        if not auth and cookie:
            scheme, token = "bearer", request.cookies.get(COOKIE, "")
        if scheme.lower() != "bearer" or not token.strip():
            raise HTTPException(401, "an API token is needed: Authorization: Bearer TOKEN",
                                headers={"WWW-Authenticate": "Bearer"})
        with open_store(cfg.db) as st:
            team = st.team_for_token(token.strip())
        if team is None:
            raise HTTPException(401, "unknown API token", headers={"WWW-Authenticate": "Bearer"})
        return team

    @app.exception_handler(StoreError)
    async def store_error(request: Request, exc: StoreError) -> JSONResponse:
        if isinstance(exc, DatabaseError):  # the operator's to fix: the reason goes to the log, not to the client
            log.error("%s %s: %s", request.method, request.url.path, exc)
            return JSONResponse({"detail": "the server's database cannot be read at the moment; try again later"},
                                status_code=503)
        code = 403 if isinstance(exc, ForbiddenError) else 429 if isinstance(exc, LimitError) else \
            404 if isinstance(exc, NotFoundError) else 409
        return JSONResponse({"detail": str(exc)}, status_code=code)

    def keep(tmp: Path, team: Team, digest: str, size: int) -> Upload:
        """Check the streamed archive ``tmp`` against the server policy (its central directory first, so a refusal
        unpacks nothing), validate it as ``thermalbench validate`` does, check its coverage (422 with the message,
        recorded as a refusal), then store it as ``TEAM/SHA256.zip`` and queue it; an upload refused by the daily
        limit leaves no file."""
        try:
            with checking, open_submission(tmp, bench.submission, budget) as root:
                sub = validate_submission(root, gt, bench.submission)
                check_coverage(sub, gt, policy, bench.name)
        except ThermalBenchError as exc:
            reason = str(exc).replace(str(tmp), "the archive")
            with open_store(cfg.db) as st:
                st.refuse(team, size, reason)
            raise HTTPException(422, reason) from exc
        final = cfg.uploads / str(team.id) / f"{digest}.zip"
        final.parent.mkdir(parents=True, exist_ok=True)
        existed = final.exists()  # the same archive uploaded before by this team: one file for both
        os.replace(tmp, final)
        try:
            with open_store(cfg.db) as st:
                return st.add_upload(team, digest, size, str(final), cfg.benchmark_config, cfg.daily_limit)
        except StoreError:
            if not existed:
                final.unlink(missing_ok=True)
            raise

    @app.post("/api/submissions", status_code=202)
    async def upload(request: Request) -> dict[str, Any]:
        team = await run_in_threadpool(team_of, request)  # a database read: off the event loop
        declared = request.headers.get("content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            raise HTTPException(413, f"the archive is larger than the server's limit of {cfg.max_upload_mb:g} MB")

        def limits() -> None:
            with open_store(cfg.db) as st:
                st.check_limits(team, cfg.daily_limit, cfg.daily_refusals)

        await run_in_threadpool(limits)  # a team at a limit is refused before its body is read
        fd, tmp_name = tempfile.mkstemp(prefix=".upload.", suffix=".zip.partial", dir=cfg.uploads)
        tmp = Path(tmp_name)
        h, size = hashlib.sha256(), 0
        try:
            with os.fdopen(fd, "wb") as f:
                async for chunk in request.stream():
                    size += len(chunk)
                    if size > limit:
                        raise HTTPException(413, f"the archive is larger than the server's limit of "
                                                 f"{cfg.max_upload_mb:g} MB")
                    h.update(chunk)
                    f.write(chunk)
            if size == 0:
                raise HTTPException(400, "the request body is empty; send the submission archive (.zip)")
            # validating and scoring-queue writes block: off the event loop, so other requests go on meanwhile
            up = await run_in_threadpool(keep, tmp, team, h.hexdigest(), size)
            return {"id": up.id, "sha256": up.sha256, "size": size, "state": up.state}
        finally:
            tmp.unlink(missing_ok=True)

    # plain ``def`` routes: FastAPI runs them in its thread pool, so their database calls never block the event loop
    @app.get("/api/submissions")
    def mine(request: Request) -> list[dict[str, Any]]:
        team = team_of(request)
        with open_store(cfg.db) as st:
            return [_public_view(u) for u in st.uploads(team_id=team.id)]

    @app.get("/api/submissions/{upload_id}")
    def status(upload_id: int, request: Request) -> dict[str, Any]:
        team = team_of(request)
        with open_store(cfg.db) as st:
            return _public_view(st.team_upload(team, upload_id))

    @app.post("/api/submissions/{upload_id}/publish")
    def publish(upload_id: int, request: Request, public: bool = True) -> dict[str, Any]:
        team = team_of(request)
        with open_store(cfg.db) as st:
            return _public_view(st.publish(team, upload_id, public))

    @app.get("/team", response_class=HTMLResponse)
    def team_page(request: Request) -> Response:
        if not request.headers.get("authorization"):
            try:
                team = team_of(request, cookie=True)
            except HTTPException:  # no cookie, or one whose token is gone: sign in again
                resp = RedirectResponse("/login", status_code=303)
                resp.delete_cookie(COOKIE)
                return resp
        else:
            team = team_of(request)
        with open_store(cfg.db) as st:
            ups = st.uploads(team_id=team.id)
        return HTMLResponse(team_html(team, ups), headers={"Cache-Control": "private, no-store"})

    @app.get("/login", response_class=HTMLResponse)
    def login_form() -> HTMLResponse:
        return HTMLResponse(_login_html(""))

    @app.post("/login")
    async def login(request: Request) -> Response:
        from urllib.parse import parse_qs

        body = b""
        async for chunk in request.stream():  # a token is 43 characters: a form of a few hundred bytes at most
            body += chunk
            if len(body) > 4096:
                raise HTTPException(413, "the login form is larger than 4 KB")
        token = (parse_qs(body.decode("utf-8", "replace")).get("token") or [""])[0].strip()

        def lookup() -> Team | None:
            with open_store(cfg.db) as st:
                return st.team_for_token(token) if token else None

        if await run_in_threadpool(lookup) is None:
            return HTMLResponse(_login_html("Unknown API token."), status_code=401)
        resp = RedirectResponse("/team", status_code=303)
        resp.set_cookie(COOKIE, token, httponly=True, samesite="strict", secure=request.url.scheme == "https",
                        max_age=7 * 86_400)
        return resp

    @app.post("/logout")
    def logout() -> Response:
        resp = RedirectResponse("/", status_code=303)
        resp.delete_cookie(COOKIE)
        return resp

    def published() -> list[tuple[Upload, str]]:
        with open_store(cfg.db) as st:
            names = {t.id: t.name for t in st.teams()}
            return [(u, names[u.team_id]) for u in st.uploads(state="scored", public=True)]

    def board_json_body() -> bytes:
        return json.dumps([_public_view(u, team) for u, team in published()], separators=(",", ":")).encode()

    def board_html_body() -> bytes:
        from thermalbench.harness.leaderboard import build_tables, render_tables

        rows = []
        for u, team in published():
            rows.append(public_row(u, team))
        if not rows:
            return b"<!doctype html><title>thermalbench leaderboard</title><p>No published results yet.</p>"
        return render_tables(build_tables(rows), "html", [], rows).encode()

    cache: dict[str, tuple[tuple[str, int], bytes]] = {}

    def cached(name: str, build: Any) -> bytes:
        """The board ``name``, rebuilt only when what it shows changed (a score published or hidden, a team
        added): one query decides, so a page of 1,000 results is not rebuilt on every request."""
        with open_store(cfg.db) as st:
            key = st.published_key()
        hit = cache.get(name)
        if hit is None or hit[0] != key:
            hit = (key, build())
            cache[name] = hit
        return hit[1]

    @app.get("/api/leaderboard")
    async def board_json() -> Response:  # a rebuild takes up to seconds: off the event loop
        return Response(await run_in_threadpool(cached, "json", board_json_body), media_type="application/json")

    @app.get("/", response_class=HTMLResponse)
    async def board_html() -> Response:
        return HTMLResponse(await run_in_threadpool(cached, "html", board_html_body))

    return app


def serve(cfg: ServerConfig, host: str = "127.0.0.1", port: int = 8000, workers: int = 1, api: bool = True) -> None:
    """Serve the API with uvicorn and score uploads in ``workers`` processes beside it, until interrupted.
    ``workers=0`` serves the API alone; ``api=False`` runs the scoring workers alone (another host's, sharing the
    PostgreSQL database and the upload folder).

    Raises:
        ConfigError: neither the API nor a worker to run.
    """
    import multiprocessing
    import socket

    from thermalbench.server.worker import WorkerConfig, run_worker

    if not api and workers < 1:
        raise ConfigError("serve: without the API (--no-api) at least one scoring worker is needed (--workers N)")
    app = create_app(cfg) if api else None
    with open_store(cfg.db) as st:  # what this host's killed workers held goes back in the queue
        back = st.recover(socket.gethostname())
    if back:
        log.warning("%d upload(s) left mid-scoring by a previous run are queued again: %s", len(back),
                    ", ".join(map(str, back)))
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=run_worker, args=(WorkerConfig(cfg.gt, cfg.db),), daemon=True, name=f"scorer-{k}")
             for k in range(workers)]
    for p in procs:
        p.start()
    try:
        if app is not None:
            import uvicorn

            uvicorn.run(app, host=host, port=port, log_level="warning")
        else:
            for p in procs:
                p.join()
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.join(10)


__all__ = ["COOKIE", "ServerConfig", "create_app", "public_row", "serve", "team_html"]
