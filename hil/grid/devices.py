"""Device classes of the TSA engine: the common base of the machine, exciter, PSS and governor models.

One class per device model (in the style of ANDES): its case-data name (`model`, the dict key "model"), its
parameters (`Param`: key, unit, default, description, kernel column, per-unit base), the kernel state slots it uses
(`states`, names of kernels.STATE_NAMES), how it packs its parameters into its machine's row of the kernel parameter
matrix (`pack`) and how it initialises its states at the operating point (`init`). The models are in
hil/grid/machines.py (Classical, TwoAxis, Genrou), exciters.py (St1a, Dc1a), pss.py (LeadLagPss) and governors.py
(Tgov1, Ieeeg1); hil/grid/registry.py maps the case-data model names to the classes; tsa.TransientSimulator's
`_build_params` runs `setup` of each machine's devices in the order machine, exciter, PSS, governor.

Model types are the IntEnums below, written as floats into the kind's type column (kernels.P_MODEL, P_EXC, P_PSS,
P_GOV). kernels.py holds the same values as float literals (numba compiles module globals into its cached code and
watches only kernels.py for changes) and checks them against these enums at import.

No numba import here (hil.grid.case reads the governors' key sets): kernel slots and columns are named by
kernels.STATE_NAMES / PAR_NAMES entries and the methods get the kernels module as the argument `K`.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class MachineModel(IntEnum):
    """kernels.P_MODEL: the model order (number of machine states)."""
    CLASSICAL = 2
    TWO_AXIS = 4
    GENROU = 6


class ExciterModel(IntEnum):
    """kernels.P_EXC (NONE: constant field voltage)."""
    NONE = 0
    ST1A = 1
    DC1A = 2


class PssModel(IntEnum):
    """kernels.P_PSS."""
    NONE = 0
    LEAD_LAG = 1


class GovernorModel(IntEnum):
    """kernels.P_GOV (NONE: constant mechanical power)."""
    NONE = 0
    TGOV1 = 1
    IEEEG1 = 2


@dataclass(frozen=True)
class Param:
    """key in the case's device dict, unit, default (None = required; a str = the value of that earlier parameter,
    or an entry of the `defaults` given to Device.values, e.g. "base_mva"), description, kernel column name
    (kernels.PAR_NAMES; None = packed by the class), base conversion ("power": times tn/mbase, "ipower": divided by
    it, "": none; governors), lower bound, strict (> lo)."""
    key: str
    unit: str
    default: float | str | None
    info: str
    col: str | None
    base: str = ""
    lo: float | None = None
    strict: bool = False


@dataclass
class OperatingPoint:
    """What a machine's devices are initialised at. Given: `where` (error-message prefix), system base, terminal
    voltage `vt` (complex, system pu) and machine complex power `s_pu` (system pu). The machine's `init` sets its
    rating `mbase_mva`, the field voltage `efd` and the electrical torque `tm0` (machine base) for the controls."""
    where: str
    base_mva: float
    vt: complex
    s_pu: complex
    mbase_mva: float = 0.0
    efd: float = 0.0
    tm0: float = 0.0


class Device:
    """A device model. Subclasses set the class attributes and `init`; `setup` is the generic build step."""
    kind = ""                 # "machine", "exciter", "pss", "governor"
    model = ""                # case-data name (the dict's "model"; the registry's key)
    aliases: tuple = ()       # further case-data names of the same model
    code: IntEnum = None      # model type, written to `type_col`
    type_col = ""             # kernel column of the model type (kernels.PAR_NAMES)
    params: tuple = ()        # Param entries
    derived: tuple = ()       # kernel columns the class computes besides its parameters' (initial values, bases)
    states: tuple = ()        # kernel state slots the model uses (kernels.STATE_NAMES): integrated (active) ones, with
    #                           full data, and `constant_states`
    constant_states: tuple = ()   # slots of `states` the kernels read but never integrate
    common: frozenset = frozenset({"model", "in_service", "note"})   # accepted keys besides the parameters
    strict_keys = False       # unknown keys are an error (governors; machines, exciters and PSS accept the union of
    #                           their kind's keys, which hil.grid.case checks)
    needs: tuple = ()         # what must be present on the machine ("field_voltage": an exciter; "exciter": a PSS)
    provides: tuple = ()      # what this device gives the others

    @classmethod
    def names(cls) -> tuple:
        return (cls.model,) + tuple(cls.aliases)

    @classmethod
    def keys(cls) -> set:
        return set(cls.common) | {p.key for p in cls.params}

    @classmethod
    def _fail(cls, where: str, msg: str):
        raise ValueError(f"{where}: {cls.kind} {cls.model}: {msg}")

    @classmethod
    def values(cls, d: dict, where: str, defaults: dict | None = None) -> dict:
        """Validated parameter values (their own bases, floats) with defaults filled in."""
        if cls.strict_keys:
            bad = sorted(set(d) - cls.keys())
            if bad:
                cls._fail(where, f"unknown key(s) {bad}; allowed {sorted(cls.keys())}")
        out = {}
        for p in cls.params:
            dflt = p.default
            if isinstance(dflt, str):
                dflt = out[dflt] if dflt in out else (defaults or {})[dflt]
            v = d.get(p.key, dflt)
            if v is None:
                cls._fail(where, f"missing parameter {p.key!r} ({p.info}, {p.unit})")
            v = float(v)
            if p.lo is not None and (v <= p.lo if p.strict else v < p.lo):
                cls._fail(where, f"{p.key} = {v}: must be {'>' if p.strict else '>='} {p.lo} ({p.info})")
            out[p.key] = v
        return out

    @classmethod
    def pack(cls, v: dict, row, K, scale: float = 1.0):
        """Write the model type and the parameter values `v` into the kernel parameter row (power-like parameters
        converted with `scale`, see Param.base), then the class's derived columns (`pack_derived`)."""
        row[K.PAR_NAMES.index(cls.type_col)] = float(cls.code)
        for p in cls.params:
            if p.col is not None:
                row[K.PAR_NAMES.index(p.col)] = v[p.key] * (scale if p.base == "power" else
                                                            1.0 / scale if p.base == "ipower" else 1.0)
        cls.pack_derived(v, row, K)

    @classmethod
    def pack_derived(cls, v: dict, row, K):
        pass

    @classmethod
    def setup(cls, d: dict, row, x, o: int, act: list, op: OperatingPoint, K):
        """Validate and pack the device dict `d` into `row`, initialise its states in x[o:o + NS] at `op` and append
        its active (integrated) slots to `act`."""
        cls.pack(cls.values(d, op.where), row, K)
        cls.init(row, x, o, act, op, K)

    @classmethod
    def init(cls, row, x, o: int, act: list, op: OperatingPoint, K):
        raise NotImplementedError


def model_class(models: dict, kind: str, default: str, d: dict, where: str):
    """The class of device dict `d` (its "model", else `default`) in `models` (case-data name -> class)."""
    name = d.get("model", default)
    if name not in models:
        raise ValueError(f"{where}: {kind} model {name!r} not one of {sorted(models)}")
    return models[name]


def registry_of(*classes) -> dict:
    """Case-data name (and aliases) -> class."""
    return {n: c for c in classes for n in c.names()}
