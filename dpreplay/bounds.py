"""Allowed ranges of numbers (config values and command-line options): what
they accept and one phrase that says so. No heavy imports: the CLI uses it
before any command runs."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Bound:
    lo: float | None = None
    lo_open: bool = False
    hi: float | None = None
    hi_open: bool = False
    inf: bool = False  # +inf allowed ("never")
    nan: bool = False  # NaN allowed (what it means is in the unit text)
    unit: str = ""

    def ok(self, x: float) -> bool:
        if x != x:
            return self.nan
        if x == float("inf"):
            return self.inf
        if x == float("-inf"):
            return False
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        return self.hi is None or (x < self.hi if self.hi_open else x <= self.hi)

    def describe(self) -> str:
        parts = []
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"{'<' if self.hi_open else '<='} {self.hi:g}")
        text = " and ".join(["a finite number " + parts[0]] + parts[1:]) if parts else "a finite number"
        if self.inf:
            text += " or inf"
        if self.nan:
            text += " or nan"
        return text + (f" ({self.unit})" if self.unit else "")
