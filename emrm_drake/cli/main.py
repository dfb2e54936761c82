"""The `emrm` command line (also `python -m emrm_drake`).

Each subcommand family lives in its own module of this package and registers itself
through a `register(subparsers)` function; this file holds only the parser and `main`,
which turns a `UsageError` (or an `OSError`: a full disk, a size limit) into one line on
stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import functools
import logging
import sys

from emrm_drake.cli import (analysis, arm, batch, case, design_study, link, live, planning,
                            report)
from emrm_drake.cli.args import HelpFormatter, UsageError
from emrm_drake.experiments.scenario import ScenarioError
from emrm_drake.runtime.drake_log import drake_log_level
from emrm_drake.runtime.files import OutputError, os_error_text

MAX_ERROR_CHARACTERS = 280  # an error is one line a person reads


def _one_line(e: Exception) -> str:
    text = " ".join(str(e).split())
    return text if len(text) <= MAX_ERROR_CHARACTERS else text[:MAX_ERROR_CHARACTERS - 3] + "..."

SUBCOMMAND_MODULES = (arm, case, live, analysis, link, batch, design_study, planning, report)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of argparse's usage dump
        raise UsageError(message)


def _version() -> str:
    """The installed distribution's version (pyproject.toml's, the one source)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("emrm-drake")
    except PackageNotFoundError:
        return "(not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="emrm", description=__doc__.splitlines()[0],
                     formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"emrm {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND",
                                parser_class=functools.partial(_Parser,
                                                               formatter_class=HelpFormatter))
    sub.required = True
    for module in SUBCOMMAND_MODULES:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        parser = build_parser()  # imports pydrake, which sets up its logger
        args = parser.parse_args(argv)
        args.emrm = main  # a command that runs others (emrm report) calls them so
        # Drake's INFO lines (e.g. "Meshcat listening...") are noise in a headless run.
        with drake_log_level(logging.WARNING):
            return int(args.run(args) or 0)
    except (UsageError, ScenarioError, OutputError) as e:
        print(f"emrm: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `emrm info | head`
        return 0
    except OSError as e:  # the outside world: a full disk, a size limit, a permission
        print(f"emrm: error: {_one_line(os_error_text(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("emrm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
