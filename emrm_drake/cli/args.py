"""Argument types and the error convention every `emrm` subcommand shares: a bad
argument prints one line naming it and the allowed range, and exits with code 2."""

from __future__ import annotations

import argparse
import functools
import math
import os
import sys
from pathlib import Path

from emrm_drake.arm.spec import MAX_MODULES
from emrm_drake.experiments.scenario import MAX_SEED
from emrm_drake.runtime.files import OutputError, check_run_directory, run_directory


class UsageError(Exception):
    """A bad argument or input file: reported in one line, exit code 2."""


# argparse prefixes these types' messages with "argument NAME: ".
def int_in_range(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be an integer in {lo}..{hi} (got {text!r})") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in {lo}..{hi} (got {value})")
        return value
    parse.describe = f"{lo}..{hi}"
    return parse


def float_in_range(lo: float, hi: float = math.inf, unit: str = ""):
    hi_text = "inf" if hi == math.inf else f"{hi:g}"
    allowed = f"a number in [{lo:g}, {hi_text}]{(' ' + unit) if unit else ''}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {allowed} (got {text!r})") from None
        if not (math.isfinite(value) and lo <= value <= hi):
            raise argparse.ArgumentTypeError(f"must be {allowed} (got {text})")
        return value
    parse.describe = f"[{lo:g}, {hi_text}]{(' ' + unit) if unit else ''}"
    return parse


def set_overrides(pairs) -> dict:
    """--set FIELD=VALUE pairs as scenario overrides (the fields and spelling of
    `emrm sweep --vary`, one value each)."""
    from emrm_drake.batch.sweep.grid import SweepError, parse_vary

    try:
        grid = parse_vary(pairs or [])
    except SweepError as e:
        raise UsageError(str(e).replace("--vary", "--set").replace("--seeds", "--seed")) from None
    for name, values in grid.items():
        if len(values) != 1:
            raise UsageError(f"--set {name}: one value (got {len(values)}; emrm sweep varies)")
    return {name: values[0] for name, values in grid.items()}


def add_set_arg(p, example: str) -> None:
    """--set FIELD=VALUE, repeatable (`set_overrides`)."""
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help=f"set a scenario field, e.g. {example} (repeatable; the fields of "
                        "sweep --vary)")


def add_include_arg(p, what: str) -> None:
    """--include GAINS.yaml: a file or a committed snippet (`include_overrides`)."""
    p.add_argument("--include", default=None, metavar="GAINS.yaml",
                   help=f"scenario fields {what}: a YAML file (e.g. emrm tune's "
                        "best_gains.yaml) or a committed snippet (belbic_as_printed: eq. "
                        "65-68 as printed; default: none)")


def include_overrides(name_or_path) -> dict:
    """The scenario fields of an --include file (or committed snippet), flattened."""
    from emrm_drake.batch.sweep.grid import flatten_overrides
    from emrm_drake.experiments.scenario import (ScenarioError, parse_yaml_mapping,
                                                 read_scenario_text, snippet_path)

    if name_or_path is None:
        return {}
    try:
        return flatten_overrides(parse_yaml_mapping(read_scenario_text(
            snippet_path(name_or_path))))
    except ScenarioError as e:
        raise UsageError(f"--include {name_or_path}: {e}") from None


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its range (from its type) and its default."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.help is argparse.SUPPRESS or not action.option_strings:
            return text
        extra = []
        describe = getattr(action.type, "describe", None)
        if describe and describe not in text:
            extra.append(f"in {describe}")
        if "default" not in text and not action.required and not isinstance(
                action, (argparse._StoreTrueAction, argparse._StoreFalseAction,
                         argparse._HelpAction, argparse._VersionAction)) \
                and action.default is not argparse.SUPPRESS:
            extra.append("default: none" if action.default is None
                         else "default: %(default)s")
        return f"{text} ({'; '.join(extra)})" if extra else text


MODULES_ARG = int_in_range(1, MAX_MODULES)
SEED_ARG = int_in_range(0, MAX_SEED)  # numpy's seeds, as every command takes them


class DeprecatedOption(argparse.Action):
    """An old spelling of an option (`--K1`): still accepted, with one line on stderr
    that names the new one (`new`)."""

    def __init__(self, option_strings, dest, new: str, **kwargs):
        self.new = new
        super().__init__(option_strings, dest, help=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"emrm: warning: {option_string} is deprecated, use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_seed_arg(parser, default=0, what: str = "the random draws") -> None:
    shown = "the scenario's" if default is None else default
    parser.add_argument("--seed", type=SEED_ARG, default=default, metavar="SEED",
                        help=f"seed of {what}, an integer in 0..{MAX_SEED} (default {shown})")


def add_out_arg(parser, default: str | None, required: bool = False) -> None:
    parser.add_argument("--out", type=Path, default=None if default is None else Path(default),
                        required=required, metavar="DIR",
                        help="output directory, replaced whole by the run's files"
                             + ("" if default is None else f" (default {default})"))


def check_out_dir(out, kind: str = "run") -> None:
    """Refuse an --out a run (or output of another `kind`: runtime.files.MARKERS) could
    not write or must not replace, before any work."""
    try:
        check_run_directory(out, kind)
    except OutputError as e:
        raise UsageError(f"--out: {e}") from None


def check_out_file(path, flag: str, suffixes: tuple[str, ...]) -> Path:
    """Refuse, before any work, an output file flag's `path` without one of `suffixes`
    (its format) or not a file this user can write in an existing directory."""
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise UsageError(f"{flag} must name a {' or '.join(suffixes)} file (got "
                         f"{str(path)[:120]})")
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir() or not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag}: {str(path)[:120]} is not a file this user can write "
                         "in an existing directory")
    return path


def writes_run_directory(command):
    """A command whose outputs form one unit: it writes into `args.work`, a temporary
    directory that becomes --out whole when the command succeeds (nothing of it otherwise;
    runtime.files.run_directory)."""
    @functools.wraps(command)
    def run(args):
        check_out_dir(args.out)
        with run_directory(args.out) as work:
            args.work = work
            return command(args)
    return run
