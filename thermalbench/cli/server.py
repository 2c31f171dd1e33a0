"""``thermalbench serve``: the evaluation server (thermalbench.server; docs/server.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

SERVED_CONFIG = "ltd-v3"  # the first config with a server policy


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("serve", help="the evaluation server: uploads over HTTP, scoring workers, the leaderboard",
                       description="Serve the upload API and the leaderboard, and score uploads in worker processes "
                                   "against a release's private ground truth. See docs/server.md.")
    p.add_argument("--gt", required=True, help="the private ground truth (thermalbench release --private)")
    p.add_argument("--db", required=True, help="the server's database: an SQLite file, or a postgresql:// URL (then "
                                               "--storage is needed); teams: thermalbench admin add-team")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.add_argument("--workers", type=int, default=1, help="scoring worker processes (default 1; 0: the API alone, "
                                                          "its uploads scored by a --no-api server elsewhere)")
    p.add_argument("--no-api", action="store_true", help="run the scoring workers only, no HTTP (another host's, "
                                                         "sharing the database and the upload folder)")
    p.add_argument("--storage", help="where uploads are kept (default: uploads/ beside an SQLite database)")
    p.add_argument("--max-upload-mb", type=float, default=512.0, help="the largest archive accepted (default 512)")
    p.add_argument("--daily-limit", type=int, default=5, help="uploads per team per 24 hours (default 5)")
    p.add_argument("--daily-refusals", type=int, default=10, help="refused uploads per team per 24 hours (default "
                                                                   "10): a refusal costs the server its checks too")
    p.add_argument("--config", default=SERVED_CONFIG, help=f"benchmark config scored with, one with a server policy "
                                                          f"(default {SERVED_CONFIG})")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from thermalbench.errors import ConfigError
    from thermalbench.server.app import ServerConfig, serve

    if args.workers < 0 or args.daily_limit < 1 or args.daily_refusals < 1 or not args.max_upload_mb > 0:
        raise ConfigError("serve: --workers must be >= 0, --daily-limit and --daily-refusals >= 1 and "
                          "--max-upload-mb > 0")
    try:
        import fastapi  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"serve needs the server extra: pip install 'thermalbench[server]' ({exc.name} is "
                          "missing)") from exc
    from thermalbench.server.sql import is_postgres

    db = args.db if is_postgres(args.db) else Path(args.db)
    cfg = ServerConfig(Path(args.gt), db, Path(args.storage) if args.storage else None, args.max_upload_mb,
                       args.daily_limit, args.config, args.daily_refusals)
    serve(cfg, args.host, args.port, args.workers, api=not args.no_api)
    return 0
