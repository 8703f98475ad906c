"""Validation of plain-dict controller parameters: unknown key / bad value -> ValueError naming key, range and fix."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class Param:
    """One parameter: default, kind ('float', 'int', 'bool', 'choice', 'float_or_choice'), range, description."""

    default: Any
    doc: str
    kind: str = "float"
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()

    def allowed(self) -> str:
        parts = []
        if self.kind in ("float", "int", "float_or_choice"):
            lo = "-inf" if self.lo is None else repr(self.lo)
            hi = "inf" if self.hi is None else repr(self.hi)
            parts.append(f"{self.kind if self.kind != 'float_or_choice' else 'float'} in "
                         f"{'(' if self.lo_open or self.lo is None else '['}{lo}, {hi}"
                         f"{')' if self.hi_open or self.hi is None else ']'}")
        if self.choices:
            parts.append("one of " + ", ".join(repr(c) for c in self.choices))
        if self.kind == "bool":
            parts.append("true or false")
        return " or ".join(parts)

    def check(self, where: str, key: str, value: Any) -> Any:
        def bad(why: str):
            return ValueError(f"{where}: parameter {key!r} = {value!r} {why}; allowed: {self.allowed()} "
                              f"({self.doc}). Fix: set {key} to an allowed value or remove it "
                              f"(default {self.default!r}).")

        if self.kind == "bool":
            if not isinstance(value, bool):
                raise bad("is not a boolean")
            return value
        if self.choices and isinstance(value, str):
            if value in self.choices:
                return value
            raise bad("is not a known choice")
        if self.kind == "choice":
            raise bad("is not a known choice")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("is not a number")
        if self.kind == "int":
            if int(value) != value:
                raise bad("is not an integer")
            value = int(value)
        else:
            value = float(value)
        if not math.isfinite(value):
            raise bad("is not finite")
        if self.lo is not None and (value < self.lo or (self.lo_open and value == self.lo)):
            raise bad("is below the allowed range")
        if self.hi is not None and (value > self.hi or (self.hi_open and value == self.hi)):
            raise bad("is above the allowed range")
        return value


def validate(spec: dict[str, Param], params: dict | None, where: str,
             cross: Callable[[dict], None] | None = None) -> dict:
    """Return a complete, checked parameter dict (defaults filled in)."""
    if params is None:
        params = {}
    if not isinstance(params, dict):
        raise ValueError(f"{where}: parameters must be a dict of name -> value, got {type(params).__name__}")
    unknown = sorted(set(params) - set(spec))
    if unknown:
        raise ValueError(f"{where}: unknown parameter(s) {', '.join(map(repr, unknown))}; known: "
                         f"{', '.join(sorted(spec))}. Fix: check the spelling or remove the key.")
    out = {}
    for key, p in spec.items():
        out[key] = p.check(where, key, params[key]) if key in params else p.default
    if cross is not None:
        cross(out)
    return out


def describe(spec: dict[str, Param]) -> list[dict]:
    """Parameter table (for docs and CLI help)."""
    return [{"name": k, "default": p.default, "allowed": p.allowed(), "doc": p.doc} for k, p in spec.items()]
