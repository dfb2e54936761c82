"""Argument types and the error convention every `emrm` subcommand shares: a bad
argument prints one line naming it and the allowed range, and exits with code 2."""

from __future__ import annotations

import argparse
import math

from emrm_drake.arm.spec import MAX_MODULES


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
    return parse


MODULES_ARG = int_in_range(1, MAX_MODULES)
SEED_ARG = int_in_range(0, 2 ** 31 - 1)  # numpy's seeds, as every command takes them


def check_out_dir(out) -> None:
    """--out may exist, but as a directory: refuse before any work is done."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out must be a directory (got the file {out})")
