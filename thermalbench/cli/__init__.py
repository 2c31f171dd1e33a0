"""The ``thermalbench`` command: one entry point, one module per verb group.

Each verb parses its arguments and calls one library function; a
:class:`~thermalbench.errors.ThermalBenchError` becomes a one-line message and exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence

from thermalbench import __version__
from thermalbench.cli import admin as admin_cli
from thermalbench.cli import groundtruth as groundtruth_cli
from thermalbench.cli import harness as harness_cli
from thermalbench.cli import ingest as ingest_cli
from thermalbench.cli import methods as methods_cli
from thermalbench.cli import release as release_cli
from thermalbench.cli import reproduce as reproduce_cli
from thermalbench.cli import server as server_cli
from thermalbench.cli import synth as synth_cli
from thermalbench.cli import vocabulary as vocabulary_cli
from thermalbench.errors import ThermalBenchError
from thermalbench.progress import attach_cli_handler

EXIT_USAGE = 2
VERBS = (synth_cli, ingest_cli, groundtruth_cli, vocabulary_cli, harness_cli, release_cli, admin_cli, server_cli, methods_cli,
         reproduce_cli)


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help that shows every option's default (when it has one worth showing) and keeps descriptions as written."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("default" in text.lower() or action.default in (None, False, argparse.SUPPRESS)
                or isinstance(action.default, list)):
            return text
        if not action.option_strings and action.nargs not in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line and exit code 2, and whose help shows the defaults."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="thermalbench", description="Dataset toolkit and benchmark for monocular thermal SLAM.")
    parser.add_argument("--version", action="version", version=f"thermalbench {__version__}")
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="only errors; no progress bars")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    for module in VERBS:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verb is None:
        parser.print_help()
        return EXIT_USAGE
    level = logging.ERROR if args.quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    attach_cli_handler(args.quiet)  # progress lines of long verbs (train, run), unless --quiet
    # SIGTERM (a batch scheduler's, a kill) unwinds like Ctrl-C, so every temporary folder and partial file
    # is removed on the way out (kill -9 cannot be caught: stale work folders are removed on the next start)
    previous = signal.signal(signal.SIGTERM, _terminate) if threading.current_thread() is threading.main_thread() else None
    try:
        return int(args.run(args) or 0)
    except ThermalBenchError as exc:
        print(f"thermalbench: error: {' '.join(str(exc).splitlines())}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("thermalbench: interrupted", file=sys.stderr)
        return 130
    except _Terminated:
        print("thermalbench: terminated", file=sys.stderr)
        return 143
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so ``finally`` blocks and context managers clean up."""


def _terminate(signum: int, frame: object) -> None:
    raise _Terminated()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
