"""How a parameter is declared: unit, meaning, allowed range, array length.

The leaf every configuration section imports, the stack's own (:mod:`uam_control.config`) and
a controller plugin's (:mod:`uam_control.registry`): a parameter is a field of a frozen
dataclass made with :func:`param`, and :func:`uam_control.config.from_dict` validates a value
against it with one message naming the parameter, the value and the range.
"""
from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field
from typing import Any, Sequence


class ConfigError(ValueError):
    """An invalid or missing configuration value (an ordinary user mistake)."""


@dataclass(frozen=True)
class Range:
    """An interval of allowed values: ``lo``/``hi`` (None: unbounded), each closed unless
    ``lo_open``/``hi_open``; ``integer``: whole numbers only."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def __post_init__(self):
        for v in (self.lo, self.hi):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v)):
                raise TypeError(f"Range bound {v!r} must be a number or None")
        if self.lo is not None and self.hi is not None and self.hi < self.lo:
            raise TypeError(f"Range({self.lo}, {self.hi}): hi must be >= lo")

    def __call__(self, v: float) -> bool:
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        if self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi):
            return False
        return True

    @property
    def text(self) -> str:
        kind = "an integer" if self.integer else ""
        if self.lo is None and self.hi is None:
            return (kind or "finite")
        if self.hi is None:
            return f"{kind + ' ' if kind else ''}{'>' if self.lo_open else '>='} {self.lo:g}"
        if self.lo is None:
            return f"{kind + ' ' if kind else ''}{'<' if self.hi_open else '<='} {self.hi:g}"
        return (f"{kind + ' ' if kind else ''}in {'(' if self.lo_open else '['}{self.lo:g}, "
                f"{self.hi:g}{')' if self.hi_open else ']'}")


#: The ranges the stack's own sections name (``check="pos"``).
CHECKS = {
    "pos": Range(0, None, lo_open=True),
    "nonneg": Range(0, None),
    "unit_open": Range(0, 1, lo_open=True, hi_open=True),
    "any": Range(),
    "int_pos": Range(1, None, integer=True),
    "int_nonneg": Range(0, None, integer=True),
    "unit_interval": Range(0, 1, hi_open=True),
}
# the words the messages have always used for these
_TEXT = {"pos": "> 0", "nonneg": ">= 0", "unit_open": "in the open interval (0, 1)", "any": "finite",
         "int_pos": "an integer >= 1", "int_nonneg": "an integer >= 0", "unit_interval": "in [0, 1)"}


def check_text(check: str | Range | None) -> str:
    """The allowed range in words, as the error messages give it."""
    if check is None:
        return "any"
    if isinstance(check, Range):
        return check.text
    return _TEXT[check]


def resolve_check(check: str | Range | None) -> Range | None:
    if check is None or isinstance(check, Range):
        return check
    return CHECKS[check]


def param(unit: str, desc: str, *, check: str | Range | None = None, length: int | None = None,
          choices: Sequence[str] | None = None, default: Any = MISSING):
    """A parameter field: its unit, meaning, range (``check``: a :class:`Range` or one of
    :data:`CHECKS`' names), array length, or the strings it may take (``choices``).

    ``default`` only for a plugin's own parameters (the stack's defaults live in
    config/uam.yaml, nowhere else); a list default is stored as a tuple.
    """
    md = {"unit": unit, "desc": desc, "check": check, "length": length,
          "choices": tuple(choices) if choices else None}
    if default is MISSING:
        return field(metadata=md)
    if isinstance(default, list):
        default = tuple(default)
    return field(default=default, metadata=md)
