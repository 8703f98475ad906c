"""Controller parameters: declarations (`Param`) and their validation, the common mechanism of hil/validate.py.

Unknown key / bad value -> ValidationError (a ValueError) in the common shape, e.g.
``controller 'str': alpha = 1.5 is out of range (allowed: float in (0.0, 1.0]; ...); fix: set alpha to ...``.
"""
from __future__ import annotations

from typing import Any, Callable

from hil.validate import Field, ValidationError, check_table

_KINDS = {"float": float, "int": int, "bool": bool, "choice": str, "float_or_choice": float}


def Param(default: Any, doc: str, kind: str = "float", lo: float | None = None, hi: float | None = None,
          lo_open: bool = False, hi_open: bool = False, choices: tuple = ()) -> Field:
    """One parameter: default, kind ('float', 'int', 'bool', 'choice', 'float_or_choice'), range, description.
    An 'int' also takes a float with an integral value (converted); 'float_or_choice' a number or one of choices."""
    if kind not in _KINDS:
        raise ValueError(f"Param kind {kind!r}; allowed {', '.join(_KINDS)}")
    return Field(_KINDS[kind], default, doc, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open,
                 choices=tuple(choices) or None, whole=kind == "int")


def validate(spec: dict[str, Field], params: dict | None, where: str,
             cross: Callable[[dict], None] | None = None) -> dict:
    """Return a complete, checked parameter dict (defaults filled in); errors name `where` (e.g. "controller 'str'")
    where a file would be."""
    if params is None:
        params = {}
    try:
        if not isinstance(params, dict):
            raise ValidationError(key="params", value=params, problem="is not a table", allowed="a dict of name -> "
                                  "value, names " + ", ".join(sorted(spec)), fix="give the parameters as a dict")
        checked = check_table(params, spec)
        out = {key: checked[key] for key in spec}       # declaration order
        if cross is not None:
            cross(out)
    except ValidationError as e:
        raise e.within(source=where) from None
    return out


def describe(spec: dict[str, Field]) -> list[dict]:
    """Parameter table (for docs and CLI help)."""
    return [{"name": k, "default": p.default, "allowed": p.allowed(), "doc": p.doc} for k, p in spec.items()]
