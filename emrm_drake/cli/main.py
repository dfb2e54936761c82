"""The `emrm` command line (also `python -m emrm_drake`).

Each subcommand family lives in its own module of this package and registers itself
through a `register(subparsers)` function; this file holds only the parser and `main`,
which turns a `UsageError` into one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import sys

from emrm_drake.cli import analysis, arm, batch, case, link
from emrm_drake.cli.args import UsageError

SUBCOMMAND_MODULES = (arm, case, analysis, link, batch)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of argparse's usage dump
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="emrm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for module in SUBCOMMAND_MODULES:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        parser = build_parser()  # imports pydrake, which sets up its logger
        # Drake's INFO lines (e.g. "Meshcat listening...") are noise in a headless run.
        logging.getLogger("drake").setLevel(logging.WARNING)
        args = parser.parse_args(argv)
        return int(args.run(args) or 0)
    except UsageError as e:
        print(f"emrm: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `emrm info | head`
        return 0
    except KeyboardInterrupt:
        print("emrm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
