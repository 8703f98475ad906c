"""Power-system stabiliser models of the TSA engine, one class per model (hil/grid/devices.py). Equations:
kernels.pss_output (output) and kernels.eval_machines (PSS block).

* `LeadLagPss` (lead_lag, the default: case PSS dicts carry no "model" key): Kundur's Example 12.6 PSS, speed-deviation
  input, gain K, washout s TW / (1 + s TW), two lead-lags (1 + s T1)/(1 + s T2) and (1 + s T3)/(1 + s T4), output
  limits [vs_min_pu, vs_max_pu] added to the exciter's error signal; as a transfer function IEEE 421.5 PSS1A with
  T6 = 0 and no torsional filter (A1 = A2 = 0). Needs an exciter on the machine. All states zero at the initial
  point (speed deviation 0).
"""
from __future__ import annotations

from .devices import Device, Param, PssModel, registry_of


class Pss(Device):
    kind = "pss"
    type_col = "pss"
    common = frozenset({"in_service", "note"})     # case PSS dicts have no "model" key (one model)
    needs = ("exciter",)


class LeadLagPss(Pss):
    model = "lead_lag"
    code = PssModel.LEAD_LAG
    params = (
        Param("k", "pu (efd per speed pu)", None, "gain K", "ks"),
        Param("tw_s", "s", None, "washout time constant TW", "tw_s"),
        Param("t1_s", "s", None, "first lead T1", "pt1_s"),
        Param("t2_s", "s", None, "first lag T2", "pt2_s"),
        Param("t3_s", "s", None, "second lead T3", "pt3_s"),
        Param("t4_s", "s", None, "second lag T4", "pt4_s"),
        Param("vs_max_pu", "pu", 0.2, "output upper limit", "vs_max_pu"),
        Param("vs_min_pu", "pu", -0.2, "output lower limit", "vs_min_pu"),
    )
    states = ("pss_wo_pu", "pss_ll1_pu", "pss_ll2_pu")

    @classmethod
    def init(cls, row, x, o: int, act: list, op, K):
        act += [o + K.S_P0, o + K.S_P1, o + K.S_P2]


MODELS = registry_of(LeadLagPss)
DEFAULT = "lead_lag"
