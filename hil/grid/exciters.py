"""Exciter models of the TSA engine, one class per model (hil/grid/devices.py): parameters with units and defaults
(pu on the machine's field-voltage base), states, packing and initialisation at the machine's field voltage. Their
equations are in kernels.eval_machines (exciter block) and kernels.field_voltage; the post-step limits in
kernels.clip_states.

Common to both: voltage transducer 1/(1 + s TR) (TR = 0: none), lead-lag (1 + s TC)/(1 + s TB) (TB = 0: none),
regulator gain KA, reference Vref set at the initial point, PSS output added to the error. An exciter needs a machine
with a field-voltage input (not the classical model).

* `St1a` (st1a): static exciter, KA / (1 + s TA) (TA = 0: algebraic, output clipped to the ceiling; TA > 0: a
  state with non-windup limits [efd_min_pu, efd_max_pu]); fixed ceiling, no KC or input limiter.
* `Dc1a` (dc1a): IEEE 421.5 DC1A: regulator KA / (1 + s TA) with limits [vr_min_pu, vr_max_pu], exciter
  1 / (KE + s TE) with saturation SE(Efd) = se_a exp(se_b |Efd|), rate feedback s KF / (1 + s TF).
"""
from __future__ import annotations

import math

from .devices import Device, ExciterModel, Param, registry_of

KA = Param("ka", "pu", None, "regulator gain KA", "ka")
LEAD_LAG = (
    Param("tb_s", "s", 0.0, "lead-lag lag TB (0: no lead-lag)", "tb_s"),
    Param("tc_s", "s", 0.0, "lead-lag lead TC", "tc_s"),
    Param("tr_s", "s", 0.0, "voltage transducer TR (0: none)", "tr_s"),
)
CEILING = (
    Param("efd_max_pu", "pu", 99.0, "field-voltage ceiling (ST1A output limit; DC1A: initial check only)",
          "efd_max_pu"),
    Param("efd_min_pu", "pu", -99.0, "field-voltage floor (as efd_max_pu)", "efd_min_pu"),
)


class Exciter(Device):
    """Common to the exciter models: transducer, lead-lag, reference at the initial point, initial-limit check."""
    kind = "exciter"
    type_col = "exc"
    derived = ("vref_pu",)
    needs = ("field_voltage",)
    provides = ("exciter",)

    @classmethod
    def init(cls, row, x, o: int, act: list, op, K):
        vm = abs(op.vt)
        efd = op.efd
        x[o + K.S_VM] = vm
        if row[K.P_TR] > 0:
            act.append(o + K.S_VM)
        u = cls.init_regulator(row, x, o, act, efd, K)
        row[K.P_VREF] = vm + u
        if row[K.P_TB] > 0:
            x[o + K.S_XLL] = u
            act.append(o + K.S_XLL)
        if not (row[K.P_EFMIN] <= efd <= row[K.P_EFMAX]):
            raise ValueError(f"{op.where}: initial efd {efd:.3f} outside exciter limits")

    @classmethod
    def init_regulator(cls, row, x, o: int, act: list, efd: float, K) -> float:
        """Initialise the regulator and exciter states at field voltage efd; returns the regulator input u (the
        lead-lag output, = Vref - Vm at the initial point)."""
        raise NotImplementedError


class St1a(Exciter):
    """Static (thyristor) exciter: efd = KA / (1 + s TA) of the lead-lag output, fixed ceiling."""
    model = "st1a"
    code = ExciterModel.ST1A
    params = (KA, Param("ta_s", "s", 0.0, "regulator time constant TA (0: algebraic)", "ta_s")) + LEAD_LAG + CEILING
    states = ("vm_pu", "xll_pu", "efd_pu")

    @classmethod
    def init_regulator(cls, row, x, o, act, efd, K):
        if row[K.P_TA] > 0:
            x[o + K.S_EFD] = efd
            act.append(o + K.S_EFD)
        return efd / row[K.P_KA]


class Dc1a(Exciter):
    """IEEE 421.5 DC1A: regulator lag with limits, DC exciter with exponential saturation, rate feedback."""
    model = "dc1a"
    code = ExciterModel.DC1A
    params = (KA, Param("ta_s", "s", None, "regulator time constant TA", "ta_s", lo=0.0, strict=True)) + LEAD_LAG + \
        CEILING + (
        Param("vr_max_pu", "pu", 99.0, "regulator upper limit VRMAX", "vr_max_pu"),
        Param("vr_min_pu", "pu", -99.0, "regulator lower limit VRMIN", "vr_min_pu"),
        Param("ke", "pu", 1.0, "exciter constant KE", "ke"),
        Param("te_s", "s", None, "exciter time constant TE", "te_s"),
        Param("kf", "pu", 0.0, "rate-feedback gain KF (0: none)", "kf"),
        Param("tf_s", "s", 1.0, "rate-feedback time constant TF", "tf_s"),
        Param("se_a", "pu", 0.0, "saturation SE(Efd) = se_a exp(se_b |Efd|) (0: none)", "se_a"),
        Param("se_b", "1/pu", 0.0, "saturation exponent", "se_b"),
    )
    states = ("vm_pu", "xll_pu", "vr_pu", "efd_pu", "xrf_pu")

    @classmethod
    def init_regulator(cls, row, x, o, act, efd, K):
        se = row[K.P_SEA] * math.exp(row[K.P_SEB] * abs(efd)) if row[K.P_SEA] > 0 else 0.0
        vr = (row[K.P_KE] + se) * efd
        x[o + K.S_EFD] = efd
        x[o + K.S_VR] = vr
        x[o + K.S_XRF] = efd
        act += [o + K.S_VR, o + K.S_EFD]
        if row[K.P_KF] > 0:
            act.append(o + K.S_XRF)
        return vr / row[K.P_KA]


MODELS = registry_of(St1a, Dc1a)
DEFAULT = "st1a"
