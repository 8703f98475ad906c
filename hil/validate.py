"""One validation mechanism for every config table, with one error shape (docs/architecture.md, "Validation").

A table is declared as a dict of key -> `Field` (type, default, range or choices, unit and meaning in `doc`);
`check_table` refuses unknown keys, checks every value and fills the defaults, `check_value` checks one value.
Every failure is a `ValidationError` whose message has one shape:

    <file>: [<section>] <key> = <value> <problem> (allowed: <allowed>); fix: <fix>
    configs/kundur_two_area.toml: [nodes.emt] wind.wt1.mean_mps = -3.0 is out of range (allowed: float in
        [0.0, 100.0]; mean wind speed [m/s]); fix: set nodes.emt.wind.wt1.mean_mps to an allowed value

`key` is the dotted path inside the section (`study_area.faults[0].bus`); `[<section>] ` is left out where a file
has no sections (a reduction config: `configs/reduce/kundur.toml: fdne.order = 0 ...`, a case file); `<file>` is
the thing checked when no file is known (`controller 'str': alpha = 1.5 ...`, `study area: ...`). A package checks
its own tables with keys relative to them; whoever knows the file and the enclosing table re-raises the error there
(`ValidationError.within`). Leaf module: the standard library only, so every package may import it.
"""
from __future__ import annotations

import difflib
import json
import math
from dataclasses import dataclass
from typing import Any, Callable


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


MISSING: Any = _Missing()    # the value of an error about a key that is not there


def toml_value(v: Any) -> str:
    """A value as written in TOML (true, "text", [1, 2], { a = 1 })."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    return repr(v)


def show(v: Any, limit: int = 120) -> str:
    """repr of a value in an error message, long ones shortened."""
    r = repr(v)
    return r if len(r) <= limit else r[:limit - 4] + " ..."


class ValidationError(ValueError):
    """A config value or key that is not allowed; `str()` is the common shape (module doc).

    Fields: `source` (file, or what was checked), `section` (TOML table, '' if none), `key` (dotted path inside it),
    `value` (MISSING for a missing key), `problem`, `allowed`, `doc` (meaning and unit), `fix` ('{key}' in it stands
    for the full dotted key). `ValidationError("text")` carries a message of another shape (cross-checks)."""

    def __init__(self, message: str = "", *, source: str = "", section: str = "", key: str = "", value: Any = MISSING,
                 problem: str = "is not allowed", allowed: str = "", doc: str = "", fix: str = ""):
        self.message, self.source, self.section, self.key, self.value = message, source, section, key, value
        self.problem, self.allowed, self.doc, self.fix = problem, allowed, doc, fix
        super().__init__(message or self._render())

    @property
    def structured(self) -> bool:
        """True: the message is the common shape, built from the fields."""
        return not self.message

    @property
    def path(self) -> str:
        """The full dotted key: section.key (what --set takes)."""
        return ".".join(p for p in (self.section, self.key) if p).replace(".[", "[")

    def _render(self) -> str:
        where = (f"{self.source}: " if self.source else "") + (f"[{self.section}] " if self.section else "")
        what = self.key + ("" if self.value is MISSING else f" = {show(self.value)}")
        inside = "; ".join(p for p in (self.allowed, self.doc) if p)
        allowed = f" (allowed: {inside})" if inside else ""
        fix = self.fix.replace("{key}", self.path) if self.fix else "see the documentation of the table"
        return f"{where}{what} {self.problem}{allowed}; fix: {fix}"

    def __str__(self) -> str:
        return self.message or self._render()

    def within(self, source: str | None = None, section: str | None = None, prefix: str = "",
               cls: type | None = None) -> "ValidationError":
        """The same error located in an enclosing table: `source` and `section` replace the error's when given,
        `prefix` (e.g. 'study_area.') goes in front of its key (after its section, if it had one). `cls`: the class
        of the error returned (a subclass of ValidationError, e.g. error_class(CaseError)); default the error's own."""
        cls = type(self) if cls is None else cls
        if not self.structured:
            return self if isinstance(self, cls) else cls(self.message)
        key = ".".join(p for p in (self.section, self.key) if p).replace(".[", "[") if section is not None \
            else self.key
        e = cls(source=self.source if source is None else source,
                section=self.section if section is None else section,
                key=prefix + key if key else prefix.rstrip("."), value=self.value,
                problem=self.problem, allowed=self.allowed, doc=self.doc, fix=self.fix)
        return e


_MIXED: dict[type, type] = {}


def error_class(base: type | None) -> type:
    """The exception class raised for `base` (a package's own ValueError subclass, e.g. CaseError): a subclass of
    both, so that `except base` and `except ValidationError` catch it."""
    if base is None or issubclass(ValidationError, base):
        return ValidationError
    if issubclass(base, ValidationError):
        return base
    if base not in _MIXED:
        _MIXED[base] = type(base.__name__, (base, ValidationError), {"__module__": base.__module__,
                                                                     "__doc__": base.__doc__})
    return _MIXED[base]


_NAMES = {bool: "true or false", str: "a string", dict: "a table", list: "a list", object: "any value"}
_TYPES = {bool: "bool", str: "str", dict: "table", list: "list", int: "int", float: "float"}
_WHAT = {bool: "true or false", int: "an integer", float: "a number", str: "a string", list: "a list",
         dict: "a table"}     # what a fix sets a value of that type to


@dataclass(frozen=True)
class Field:
    """One config key. type: bool, int, float, str, list, dict or object (anything); default (None and required:
    must be given); range lo..hi (closed, or open with lo_open / hi_open) or choices (with a number type: a number
    or one of them); item: the type of a list's elements; whole: an int key also takes a float with an integral value;
    nullable: None is allowed (Python callers); test: a bespoke rule, value -> None (fine) or the problem, with
    `allowed_text` the text of what it allows; eg: the example in the fix of a key without a default."""

    type: Any = float
    default: Any = None
    doc: str = ""
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    item: type | None = None
    required: bool = False
    lo_open: bool = False
    hi_open: bool = False
    whole: bool = False
    nullable: bool = False
    test: Callable[[Any], str | None] | None = None
    allowed_text: str = ""
    eg: Any = None              # the example of the fix when the default is none

    def allowed(self) -> str:
        """What the key takes, e.g. 'float in (0.0, 1.0]', 'one of 'A', 'B'', 'int in [0, inf)'."""
        if self.allowed_text:
            return self.allowed_text
        parts = []
        if self.type in (int, float):
            lo = "-inf" if self.lo is None else repr(self.lo)
            hi = "inf" if self.hi is None else repr(self.hi)
            parts.append(f"{self.type.__name__} in {'(' if self.lo_open or self.lo is None else '['}{lo}, {hi}"
                         f"{')' if self.hi_open or self.hi is None else ']'}")
        elif not self.choices:
            parts.append(_NAMES.get(self.type, getattr(self.type, "__name__", str(self.type)))
                         + (f" of {self.item.__name__}" if self.type is list and self.item is not None else ""))
        if self.choices:
            parts.append("one of " + ", ".join(repr(c) for c in self.choices))
        return " or ".join(parts)

    def fix(self, hint: str = "") -> str:
        """The default fix of a bad value ('{key}' is the full dotted key), e.g. 'set run.duration_s to a number in
        [0.0, 1000000.0], e.g. run.duration_s = 10.0'."""
        what = _WHAT.get(self.type, "an allowed value")
        if self.allowed_text or self.test is not None:
            what = self.allowed()
        elif self.choices and self.type in (int, float):
            what += self.bounds() + " or one of " + ", ".join(toml_value(c) for c in self.choices)
        elif self.choices:
            what = "one of " + ", ".join(toml_value(c) for c in self.choices)
        else:
            what += self.bounds()
        eg = self.example()
        example = f", e.g. {{key}} = {toml_value(eg)}" if eg is not None and self.type is not bool else ""
        return f"set {{key}} to {what}{example}" + (f"; {hint}" if hint else "")

    def bounds(self) -> str:
        """' in [lo, hi]', ' >= lo', ' > lo', ' <= hi', ... or ''."""
        if self.lo is not None and self.hi is not None:
            return f" in {'(' if self.lo_open else '['}{self.lo}, {self.hi}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f" {'>' if self.lo_open else '>='} {self.lo}"
        if self.hi is not None:
            return f" {'<' if self.hi_open else '<='} {self.hi}"
        return ""

    def example(self) -> Any:
        eg = self.default if self.default not in (None, "", [], {}) else self.eg if self.eg is not None else \
            (self.choices or [None])[0]
        if isinstance(eg, (int, float)) and not isinstance(eg, bool) and self.lo is not None and eg < self.lo:
            eg = self.lo
        return eg


def _type_name(v: Any) -> str:
    return _TYPES.get(type(v), type(v).__name__)


def check_value(f: Field, value: Any, key: str, hint: str = "") -> Any:
    """Check one value against its Field; return it (an int given for a float as float, an integral float for a
    `whole` int as int). ValidationError with `key` (relative: the caller places it)."""
    def bad(problem: str, k: str = "", v: Any = MISSING, fix: str = ""):     # value: as read so far (an int as float)
        return ValidationError(key=k or key, value=value if v is MISSING else v, problem=problem,
                               allowed=f.allowed(), doc=f.doc, fix=fix or f.fix(hint))

    if value is None and f.nullable:
        return value
    if f.test is not None:
        problem = f.test(value)
        if problem:
            raise bad(problem)
        return value
    t = f.type
    if t is object:
        return value
    if f.choices and isinstance(value, str):
        if value in f.choices:
            return value
        raise bad("is not allowed")
    if t in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad(f"has type {_type_name(value)}, expected {t.__name__}")
        if t is float and isinstance(value, int):
            try:
                value = float(value)        # shown as the float it is read as
            except OverflowError:
                raise bad("is not finite") from None
        try:
            finite = math.isfinite(value)
        except OverflowError:
            finite = False
        if not finite:
            raise bad("is not finite")
        if t is int and isinstance(value, float):
            if not f.whole:
                raise bad("has type float, expected int")
            if value != int(value):
                raise bad("is not an integer")
            value = int(value)
        elif t is float:
            value = float(value)
        if f.lo is not None and (value < f.lo or (f.lo_open and value == f.lo)) or \
                f.hi is not None and (value > f.hi or (f.hi_open and value == f.hi)):
            raise bad("is out of range")
        return value
    if not isinstance(value, t):
        raise bad(f"has type {_type_name(value)}, expected {_TYPES.get(t, getattr(t, '__name__', t))}")
    if t is list and f.item is not None:
        for i, v in enumerate(value):
            if not isinstance(v, f.item) or (f.item in (int, float) and isinstance(v, bool)):
                what = _WHAT.get(f.item, f"a {_TYPES.get(f.item, f.item.__name__)}")    # the item's, not the list's
                raise bad(f"has type {_type_name(v)}, expected {_TYPES.get(f.item, f.item.__name__)}",
                          k=f"{key}[{i}]", v=v, fix=f"set {{key}} to {what}" + (f"; {hint}" if hint else ""))
    return value


def plural(word: str) -> str:
    """The plural of an English noun as the messages use them: boundary -> boundaries, bus -> buses, key -> keys."""
    if len(word) > 1 and word[-1] == "y" and word[-2] not in "aeiou":
        return word[:-1] + "ies"
    if word.endswith(("s", "x", "z", "ch", "sh")):
        return word + "es"
    return word + "s"


def unknown_key(key: str, value: Any, allowed: Any, prefix: str = "", what: str = "key") -> ValidationError:
    """The error of a key a table does not have, with the closest known one."""
    allowed = sorted(allowed)
    close = difflib.get_close_matches(key, allowed, n=1)
    did = f". Did you mean {close[0]!r}?" if close else ""
    return ValidationError(key=prefix + key, value=value, problem=f"is an unknown {what}",
                           allowed=f"{plural(what)} " + ", ".join(allowed) if allowed else f"no {plural(what)}",
                           fix=f"remove {{key}} or correct its spelling{did}")


def not_a_table(key: str, value: Any, fields: dict | None = None, fix: str = "") -> ValidationError:
    keys = f" of {', '.join(sorted(fields))}" if fields else ""
    return ValidationError(key=key, value=value, problem="is not a table", allowed=f"a table{keys}",
                           fix=fix or "write it as a table: [{key}] or { key = value, ... }")


def missing(key: str, f: Field, section: str = "") -> ValidationError:
    eg = f.example()
    return ValidationError(key=key, problem="is missing", allowed=f.allowed(), doc=f.doc,
                           fix="add " + (f"{{key}} = {toml_value(eg)}" if eg is not None else "{key} = ...")
                               + (f" to [{section}]" if section else ""))


def check_table(table: Any, fields: dict[str, Field], prefix: str = "", fill: bool = True, unknown: bool = True,
                hints: dict[str, str] | None = None, extra: Callable[[str], bool] | None = None) -> dict:
    """Check a table against its declaration: unknown keys fail with a suggestion (unless `unknown` is False, or
    `extra(key)` says the key is someone else's), every value is checked, missing required keys fail and, with
    `fill`, the others take their defaults. Keys in errors are prefix + key; the table itself is prefix[:-1].
    Returns the checked (and filled) table, a new dict."""
    if not isinstance(table, dict):
        raise not_a_table(prefix[:-1] if prefix.endswith(".") else prefix, table, fields)
    out = {}
    for key, value in table.items():
        f = fields.get(key)
        if f is None:
            if unknown and not (extra is not None and extra(key)):
                raise unknown_key(key, value, fields, prefix)
            out[key] = value
            continue
        out[key] = check_value(f, value, prefix + key, (hints or {}).get(key, ""))
    for key, f in fields.items():
        if key not in out:
            if f.required:
                raise missing(prefix + key, f)
            if fill:
                out[key] = _copy(f.default)
    return out


def _copy(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _copy(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_copy(x) for x in v]
    return v


def check_items(items: Any, fields: dict[str, Field], key: str, **kw) -> list[dict]:
    """A list of tables, each checked by check_table (keys `key[i].name`)."""
    if not isinstance(items, list):
        raise ValidationError(key=key, value=items, problem="is not a list of tables", allowed="a list of tables of "
                              + ", ".join(sorted(fields)), fix="write it as [{ name = ..., ... }, ...]")
    return [check_table(x, fields, f"{key}[{i}].", **kw) for i, x in enumerate(items)]
