"""Turbine-governor models of the TSA engine, one class per model (hil/grid/devices.py: parameters with units,
defaults and per-unit bases, states, packing, initialisation); their equations are the compiled functions
`kernels.tgov1_f` and `kernels.ieeeg1_f`.

Per-unit bases: a governor's power-like parameters are on its turbine rating `tn_mva` (default: the machine's
`mbase_mva`), as in PSS/E and ANDES (`Tn`). `setup` converts them to the machine base the kernel works on with
scale = tn_mva / mbase_mva: power quantities (limits, rates, gains K, damping Dt) times scale, droops R divided by it.
Time constants in s. The speed deviation is omega - 1 (pu), Pm is taken as the mechanical torque (omega ~ 1).

No numba import here (hil.grid.case reads the key sets); kernel columns are named by kernels.PAR_NAMES entries.
"""
from __future__ import annotations

from .devices import Device, GovernorModel, Param, model_class, registry_of

COMMON = frozenset({"model", "tn_mva", "in_service", "note"})


class Governor(Device):
    """Common to the governor models: turbine-rating conversion, reference Pref = tm0, strict keys (unknown keys of
    the model are an error)."""
    kind = "governor"
    type_col = "gov"
    common = COMMON
    strict_keys = True
    derived = ("pref_pu",)
    needs = ("mech_power",)

    @classmethod
    def setup(cls, d: dict, row, x, o: int, act: list, op, K):
        """Fill the kernel parameter row (on the machine base) and the initial states (steady state at the machine's
        mechanical power op.tm0), append the active state slots to act."""
        v = cls.values(d, op.where)
        tn = float(d.get("tn_mva") or op.mbase_mva)
        if tn <= 0:
            cls._fail(op.where, f"tn_mva = {tn}: must be > 0")
        cls.pack(v, row, K, tn / op.mbase_mva)
        row[K.P_PREF] = op.tm0
        cls.init(row, x, o, act, op, K)

    @classmethod
    def gain(cls, v: dict) -> float:
        """Steady-state droop gain 1/R on the turbine base from the parameter values `v`."""
        raise NotImplementedError


class Tgov1(Governor):
    """TGOV1 (IEEE PES TR-1 2013; PSS/E TGOV1): steam turbine with droop R, valve lag T1 and limits, reheat lead-lag
    (1 + s T2)/(1 + s T3), turbine damping Dt. Pm = LL(valve) - Dt dw, valve' = (Pref - dw/R - valve)/T1."""
    model = "tgov1"
    code = GovernorModel.TGOV1
    params = (
        Param("r_pu", "pu (turbine base)", None, "permanent droop R", "r_pu", "ipower", 0.0, True),
        Param("t1_s", "s", None, "valve time constant T1", "t1_s", "", 0.0, True),
        Param("t2_s", "s", None, "lead time constant T2", "t2_s", "", 0.0),
        Param("t3_s", "s", None, "lag time constant T3", "t3_s", "", 0.0, True),
        Param("v_max_pu", "pu (turbine base)", 99.0, "valve upper limit VMAX", "v_max_pu", "power"),
        Param("v_min_pu", "pu (turbine base)", -99.0, "valve lower limit VMIN", "v_min_pu", "power"),
        Param("dt_pu", "pu (turbine base)", 0.0, "turbine damping Dt", "dt_pu", "power", 0.0),
    )
    states = ("gov_valve_pu", "gov_ll_pu")

    @classmethod
    def gain(cls, v):
        return 1.0 / v["r_pu"]

    @classmethod
    def init(cls, row, x, o, act, op, K):
        tm0, where = op.tm0, op.where
        if not (row[K.P_VMIN] - 1e-9 <= tm0 <= row[K.P_VMAX] + 1e-9):
            raise ValueError(f"{where}: governor tgov1: initial valve position {tm0:.4f} pu (machine base) outside "
                             f"[{row[K.P_VMIN]:.4f}, {row[K.P_VMAX]:.4f}]; fix: v_min_pu / v_max_pu or tn_mva")
        x[o + K.S_G0] = tm0
        x[o + K.S_G1] = tm0
        act += [o + K.S_G0, o + K.S_G1]


class Ieeeg1(Governor):
    """IEEEG1 (IEEE Committee Report 1973, "Dynamic models for steam and hydro turbines"; PSS/E IEEEG1): speed relay
    K (1 + s T2)/(1 + s T1), valve servo 1/T3 with opening/closing rates UO/UC, gate position limits PMIN/PMAX,
    four cascaded stages 1/(1 + s T4..T7) (steam chest, reheater, crossover, second reheat) tapped with fractions
    K1..K8 (HP: odd, LP: even). One shaft: Pm = HP + LP. The fractions must sum to 1 (checked, then normalised)."""
    model = "ieeeg1"
    code = GovernorModel.IEEEG1
    params = (
        Param("k_pu", "pu (turbine base)", None, "gain K = 1/R", "gk_pu", "power", 0.0, True),
        Param("t1_s", "s", 0.0, "speed-relay lag T1 (0: no lead-lag)", "t1_s", "", 0.0),
        Param("t2_s", "s", 0.0, "speed-relay lead T2", "t2_s", "", 0.0),
        Param("t3_s", "s", None, "valve servo time constant T3", "t3_s", "", 0.0, True),
        Param("uo_pu_s", "pu/s (turbine base)", 99.0, "maximum opening rate UO", "uo_pu_s", "power", 0.0, True),
        Param("uc_pu_s", "pu/s (turbine base)", -99.0, "maximum closing rate UC (negative)", "uc_pu_s", "power"),
        Param("p_max_pu", "pu (turbine base)", 99.0, "gate upper limit PMAX", "v_max_pu", "power"),
        Param("p_min_pu", "pu (turbine base)", 0.0, "gate lower limit PMIN", "v_min_pu", "power"),
        Param("t4_s", "s", 0.0, "steam chest T4 (0: none)", "t4_s", "", 0.0),
        Param("t5_s", "s", 0.0, "reheater T5 (0: none)", "t5_s", "", 0.0),
        Param("t6_s", "s", 0.0, "crossover T6 (0: none)", "t6_s", "", 0.0),
        Param("t7_s", "s", 0.0, "second reheater T7 (0: none)", "t7_s", "", 0.0),
        Param("k1", "", 1.0, "HP fraction after T4", "gk1", "", 0.0),
        Param("k2", "", 0.0, "LP fraction after T4", "gk2", "", 0.0),
        Param("k3", "", 0.0, "HP fraction after T5", "gk3", "", 0.0),
        Param("k4", "", 0.0, "LP fraction after T5", "gk4", "", 0.0),
        Param("k5", "", 0.0, "HP fraction after T6", "gk5", "", 0.0),
        Param("k6", "", 0.0, "LP fraction after T6", "gk6", "", 0.0),
        Param("k7", "", 0.0, "HP fraction after T7", "gk7", "", 0.0),
        Param("k8", "", 0.0, "LP fraction after T7", "gk8", "", 0.0),
    )
    states = ("gov_valve_pu", "gov_ll_pu", "gov_l4_pu", "gov_l5_pu", "gov_l6_pu", "gov_l7_pu")

    @classmethod
    def gain(cls, v):
        return v["k_pu"]

    @classmethod
    def init(cls, row, x, o, act, op, K):
        tm0, where = op.tm0, op.where
        ks = [K.P_GK1, K.P_GK2, K.P_GK3, K.P_GK4, K.P_GK5, K.P_GK6, K.P_GK7, K.P_GK8]
        tot = float(sum(row[c] for c in ks))
        if abs(tot - 1.0) > 1e-3:
            raise ValueError(f"{where}: governor ieeeg1: k1 + ... + k8 = {tot:.4f}: must be 1 (fractions of the "
                             f"turbine power); fix the fractions")
        for c in ks:
            row[c] /= tot
        if row[K.P_UC] > 0:
            raise ValueError(f"{where}: governor ieeeg1: uc_pu_s = {row[K.P_UC]}: the closing rate must be <= 0")
        if row[K.P_T1] == 0 and row[K.P_T2] > 0:
            raise ValueError(f"{where}: governor ieeeg1: t2_s > 0 needs t1_s > 0 (a pure lead is not proper)")
        if not (row[K.P_VMIN] - 1e-9 <= tm0 <= row[K.P_VMAX] + 1e-9):
            raise ValueError(f"{where}: governor ieeeg1: initial gate position {tm0:.4f} pu (machine base) outside "
                             f"[{row[K.P_VMIN]:.4f}, {row[K.P_VMAX]:.4f}]; fix: p_min_pu / p_max_pu or tn_mva")
        x[o + K.S_G0] = tm0
        act.append(o + K.S_G0)
        if row[K.P_T1] > 0:
            x[o + K.S_G1] = 0.0
            act.append(o + K.S_G1)
        for slot, col in ((K.S_G2, K.P_T4), (K.S_G3, K.P_T5), (K.S_G4, K.P_T6), (K.S_G5, K.P_T7)):
            x[o + slot] = tm0
            if row[col] > 0:
                act.append(o + slot)


MODELS = registry_of(Tgov1, Ieeeg1)
DEFAULT = "tgov1"


def governor_class(gv: dict, where: str):
    return model_class(MODELS, "governor", DEFAULT, gv, where)


def gain_pu(gv: dict) -> float:
    """Steady-state droop gain 1/R of a governor on its turbine base (tgov1: 1/r_pu, ieeeg1: k_pu)."""
    cls = governor_class(gv, "governor")
    return cls.gain(cls.values(gv, "governor"))
