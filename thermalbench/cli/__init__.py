"""The ``thermalbench`` command: one entry point, one module per verb group.

Each verb parses its arguments and calls one library function; a
:class:`~thermalbench.errors.ThermalBenchError` becomes a one-line message and exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from thermalbench import __version__
from thermalbench.cli import groundtruth as groundtruth_cli
from thermalbench.cli import harness as harness_cli
from thermalbench.cli import ingest as ingest_cli
from thermalbench.cli import methods as methods_cli
from thermalbench.cli import reproduce as reproduce_cli
from thermalbench.cli import synth as synth_cli
from thermalbench.cli import vocabulary as vocabulary_cli
from thermalbench.errors import ThermalBenchError

EXIT_USAGE = 2
VERBS = (synth_cli, ingest_cli, groundtruth_cli, vocabulary_cli, harness_cli, methods_cli, reproduce_cli)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line and exit code 2."""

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
    try:
        return int(args.run(args) or 0)
    except ThermalBenchError as exc:
        print(f"thermalbench: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("thermalbench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
