"""Declared ranges for numeric input: every field a user can set has one, so each
accepted value has a bounded cost and cannot overflow, divide by zero or turn into NaN
downstream. A refusal is a one-line ValueError naming the field and the range."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

MAX_NAME_LENGTH = 64
NAME_PATTERN = re.compile(rf"[A-Za-z0-9_.-]{{1,{MAX_NAME_LENGTH}}}")
MAX_TEXT_LENGTH = 500  # a description


def short(value, limit: int = 80) -> str:
    """repr(value), cut to `limit` characters (for one-line errors)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def is_number(v) -> bool:
    """A finite int or float, not a bool."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Range:
    """lo <= x <= hi (or lo < x with `open_lo`), in `unit`; `integer` for a count."""

    lo: float
    hi: float
    unit: str = ""
    open_lo: bool = False
    integer: bool = False

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if self.integer:
            return f"an integer in {int(self.lo)}..{int(self.hi)}{unit}"
        return f"a number in {'(' if self.open_lo else '['}{self.lo:g}, {self.hi:g}]{unit}"

    def contains(self, v) -> bool:
        if not is_number(v) or (self.integer and not isinstance(v, int)):
            return False
        return (v > self.lo if self.open_lo else v >= self.lo) and v <= self.hi

    def check(self, name: str, value) -> None:
        if not self.contains(value):
            raise ValueError(f"{name} must be {self.describe()} (got {short(value)})")

    def check_list(self, name: str, values, lengths=None) -> None:
        """A list of numbers in range; `lengths`, the allowed lengths (e.g. (0, 1, n))."""
        if not isinstance(values, (list, tuple)):
            raise ValueError(f"{name} must be a list (got {short(values)})")
        if lengths is not None and len(values) not in lengths:
            allowed = " or ".join(str(k) for k in lengths)
            raise ValueError(f"{name} must hold {allowed} values (got {len(values)})")
        for k, v in enumerate(values):
            self.check(f"{name}[{k}]", v)


def check_ranges(obj, ranges: dict[str, Range], where: str) -> None:
    """Every field of `obj` that `ranges` names, in its range (`where.field` in errors)."""
    for name, allowed in ranges.items():
        allowed.check(f"{where}.{name}", getattr(obj, name))


def check_name(name: str, value) -> None:
    """1-64 characters of A-Z a-z 0-9 _ . - (names label files, geometry and tables)."""
    if not (isinstance(value, str) and NAME_PATTERN.fullmatch(value)
            and value not in (".", "..")):
        raise ValueError(f"{name} must be 1-{MAX_NAME_LENGTH} characters of A-Z a-z 0-9 _ . - "
                         f"(got {short(value)})")
