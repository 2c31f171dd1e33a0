"""``thermalbench admin``: the evaluation server's teams (its database: thermalbench.server.store)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("admin", help="the evaluation server's teams and their API tokens",
                       description="Add a team to the server's database and print its API token (shown once: "
                                   "the database keeps only its sha256), or list the teams.")
    verbs = p.add_subparsers(dest="admin_verb", required=True, metavar="add-team|rotate-token|teams",
                             help="add-team NAME: a new team and its token; rotate-token NAME: a new token, the old "
                                  "ones revoked; teams: the teams and their uploads")
    add = verbs.add_parser("add-team", help="add a team; prints its API token once")
    add.add_argument("name", help="1-64 characters of A-Z a-z 0-9 . _ -")
    add.add_argument("--db", required=True, help="the server's database: an SQLite file (created where absent) or a "
                                                 "postgresql:// URL")
    add.set_defaults(run=run_add_team)
    rot = verbs.add_parser("rotate-token", help="a new API token for a team, printed once; its old tokens stop working")
    rot.add_argument("name", help="the team")
    rot.add_argument("--db", required=True, help="the server's database: an SQLite file or a postgresql:// URL")
    rot.set_defaults(run=run_rotate_token)
    ls = verbs.add_parser("teams", help="list the teams")
    ls.add_argument("--db", required=True, help="the server's database: an SQLite file or a postgresql:// URL")
    ls.set_defaults(run=run_teams)


def run_add_team(args: argparse.Namespace) -> int:
    from thermalbench.server.store import open_store

    with open_store(args.db) as st:
        new = st.add_team(args.name)
    print(f"team {new.team.name} (id {new.team.id}); API token, shown only now: {new.token}")
    return 0


def run_rotate_token(args: argparse.Namespace) -> int:
    from thermalbench.server.store import open_store

    with open_store(args.db) as st:
        new = st.rotate_token(args.name)
    print(f"team {new.team.name} (id {new.team.id}); new API token, shown only now (the old ones no longer work): "
          f"{new.token}")
    return 0


def run_teams(args: argparse.Namespace) -> int:
    from thermalbench.server.store import open_store

    with open_store(args.db) as st:
        teams = st.teams()
        counts = {t.id: len(st.uploads(team_id=t.id)) for t in teams}
    for t in teams:
        print(f"{t.id}\t{t.name}\t{counts[t.id]} uploads")
    return 0
