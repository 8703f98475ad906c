"""Synchronous-machine models of the TSA engine, one class per model (hil/grid/devices.py): parameters with units
and defaults (on the machine rating `mbase_mva`), states, packing for the kernels and the steady-state
initialisation. Their equations are in kernels.machine_outputs (stator, sub-transient fluxes) and
kernels.eval_machines (rotor, field and damper circuits, saturation).

* `Classical` (classical, gencls): constant E' behind X'd; no field-voltage input (an exciter is ignored).
* `TwoAxis` (two_axis, genrou4): E'q, E'd (X'' = X'); tq01_s = 0 makes the q axis purely synchronous.
* `Genrou` (genrou, sixth_order): Sauer-Pai sub-transient model with psi1d, psi2q and Kundur's exponential
  saturation on the sub-transient flux magnitude (docs/grid.md, "Transient-stability engine").
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import fsolve

from .devices import Device, MachineModel, Param, registry_of

RATING = Param("mbase_mva", "MVA", "base_mva", "machine rating, the base of its per-unit data", None)
ROTOR = (
    Param("h_s", "s (on mbase)", None, "inertia constant H", "h_s"),
    Param("d_pu", "pu (on mbase)", 0.0, "damping D (torque per speed deviation)", "d_pu"),
    Param("ra_pu", "pu (on mbase)", 0.0, "stator resistance Ra", "ra_pu"),
)
XD1 = Param("xd1_pu", "pu (on mbase)", None, "d-axis transient reactance X'd", "xd1_pu")
TRANSIENT = (
    Param("xd_pu", "pu (on mbase)", None, "d-axis synchronous reactance Xd", "xd_pu"),
    Param("xq_pu", "pu (on mbase)", None, "q-axis synchronous reactance Xq", "xq_pu"),
    Param("tq01_s", "s", 0.0, "q-axis transient open-circuit time constant T'q0 (0: no q-axis transient circuit)",
          "tq01_s"),
    Param("xq1_pu", "pu (on mbase)", "xq_pu", "q-axis transient reactance X'q (= Xq if tq01_s = 0)", "xq1_pu"),
    Param("xl_pu", "pu (on mbase)", 0.0, "stator leakage reactance Xl", "xl_pu"),
    Param("td01_s", "s", None, "d-axis transient open-circuit time constant T'd0", "td01_s"),
)
SUBTRANSIENT = (
    Param("xd2_pu", "pu (on mbase)", None, "d-axis sub-transient reactance X''d", "xd2_pu"),
    Param("xq2_pu", "pu (on mbase)", None, "q-axis sub-transient reactance X''q", "xq2_pu"),
    Param("td02_s", "s", None, "d-axis sub-transient open-circuit time constant T''d0", "td02_s"),
    Param("tq02_s", "s", None, "q-axis sub-transient open-circuit time constant T''q0", "tq02_s"),
    Param("sat_a", "pu", 0.0, "saturation A (psi_I = A exp(B (psi'' - psi_T1)); 0: none)", "sat_a"),
    Param("sat_b", "1/pu", 0.0, "saturation B", "sat_b"),
    Param("sat_psi_t1_pu", "pu", 0.8, "saturation threshold psi_T1", "sat_psi_t1_pu"),
)


class Machine(Device):
    """Common to the machine models: rating, rotor (delta, omega), packing and initialisation at the operating point
    (rotor angle, flux states, field voltage efd0 and torque tm0 from the machine's complex power)."""
    kind = "machine"
    type_col = "model"
    common = frozenset({"model", "note"})
    derived = ("mscale", "tm0_pu", "efd0_pu")
    provides = ("mech_power",)
    rotor_states = ("delta_rad", "omega_pu")

    @classmethod
    def setup(cls, d: dict, row, x, o: int, act: list, op, K):
        v = cls.values(d, op.where, {"base_mva": op.base_mva})
        cls.pack(v, row, K)
        row[K.P_MSCALE] = v["mbase_mva"] / op.base_mva
        op.mbase_mva = v["mbase_mva"]
        cls.init(row, x, o, act, op, K)

    @classmethod
    def active(cls, row, K) -> list:
        """State slots integrated for this machine (its parameters decide: no q-axis circuit without tq01_s)."""
        return [K.STATE_NAMES.index(s) for s in cls.rotor_states]

    @classmethod
    def init(cls, row, x, o: int, act: list, op, K):
        act += [o + s for s in cls.active(row, K)]
        it = np.conj(op.s_pu / op.vt) / row[K.P_MSCALE]
        xs, efd, te = cls.steady_state(row, op.vt, it, K)
        x[o:o + 6] = xs
        row[K.P_TM0] = te
        row[K.P_EFD0] = efd
        x[o + K.S_EFD] = efd     # the recorded field voltage (a state only with ST1A's TA or DC1A; else kept by
        #                          kernels.store_field_voltage after each step)
        op.efd, op.tm0 = efd, te

    @classmethod
    def steady_state(cls, row, vt, it, K):
        """Steady-state machine states [delta, omega, eq1, ed1, psi1d, psi2q], field voltage and torque (pu) at
        terminal voltage vt (system pu) and stator current it (machine base)."""
        raise NotImplementedError

    @staticmethod
    def _torque(xs, vt, row, K) -> float:
        xx = np.r_[xs, np.zeros(K.NS - 6)]
        i_d, i_q, te, *_ = K.machine_outputs(xx, np.array([vt.real]), np.array([vt.imag]), row.reshape(1, -1),
                                             np.zeros(1, dtype=np.int64), 0)
        return te


class Classical(Machine):
    """Classical model: constant voltage E' behind the transient reactance X'd (all reactances set to X'd)."""
    model = "classical"
    aliases = ("gencls",)
    code = MachineModel.CLASSICAL
    params = (RATING,) + ROTOR + (XD1,)
    derived = Machine.derived + ("xd_pu", "xq_pu", "xq1_pu", "xd2_pu", "xq2_pu", "xl_pu")
    states = Machine.rotor_states + ("eq1_pu",)
    constant_states = ("eq1_pu",)                  # |E'|

    @classmethod
    def pack_derived(cls, v, row, K):
        row[[K.P_XD, K.P_XQ, K.P_XD1, K.P_XQ1, K.P_XD2, K.P_XQ2]] = v["xd1_pu"]
        row[K.P_XL] = 0.0

    @classmethod
    def steady_state(cls, row, vt, it, K):
        ra, xd1 = row[[K.P_RA, K.P_XD1]]
        e = vt + complex(ra, xd1) * it
        delta = np.angle(e)
        xs = np.array([delta, 1.0, abs(e), 0.0, 0.0, 0.0])
        te = cls._torque(xs, vt, row, K)
        return xs, float(xs[2]), float(te)


class TwoAxis(Machine):
    """Two-axis model: transient EMFs E'q (field circuit, T'd0) and E'd (q-axis circuit, T'q0; absent if
    tq01_s = 0), X'' = X'."""
    model = "two_axis"
    aliases = ("genrou4",)
    code = MachineModel.TWO_AXIS
    params = (RATING,) + ROTOR + (XD1,) + TRANSIENT
    derived = Machine.derived + ("qaxis", "xd2_pu", "xq2_pu")
    states = Machine.rotor_states + ("eq1_pu", "ed1_pu")
    provides = Machine.provides + ("field_voltage",)
    subtransient = False

    @classmethod
    def pack_derived(cls, v, row, K):
        qax = v["tq01_s"] > 0
        row[K.P_XQ1] = v["xq1_pu"] if qax else v["xq_pu"]
        row[K.P_QAX] = 1.0 if qax else 0.0
        if not cls.subtransient:
            row[K.P_XD2], row[K.P_XQ2] = v["xd1_pu"], row[K.P_XQ1]

    @classmethod
    def free(cls, row, K) -> list:
        """Flux slots solved for in the initialisation (and integrated)."""
        return [K.S_EQ1] + ([K.S_ED1] if row[K.P_QAX] else []) + ([K.S_PSI1D, K.S_PSI2Q] if cls.subtransient else [])

    @classmethod
    def active(cls, row, K) -> list:
        return [K.S_DELTA, K.S_OMEGA] + cls.free(row, K)

    @classmethod
    def steady_state(cls, row, vt, it, K):
        """Phasor estimate (rotor angle from E_q = vt + (ra + j Xq) it, flux states from the stator equations), then
        the exact steady state of the compiled model (with saturation) by fsolve: machine currents equal to `it`
        and zero derivatives of the free flux states, unknowns delta, efd and those states."""
        ra, xd, xq, xd1, xq1, xl = row[[K.P_RA, K.P_XD, K.P_XQ, K.P_XD1, K.P_XQ1, K.P_XL]]
        eq_ph = vt + complex(ra, xq) * it
        delta = np.angle(eq_ph)
        rot = np.exp(-1j * (delta - np.pi / 2))
        vdq, idq = vt * rot, it * rot
        vd, vq, i_d, i_q = vdq.real, vdq.imag, idq.real, idq.imag
        eq1 = vq + ra * i_q + xd1 * i_d
        ed1 = vd + ra * i_d - xq1 * i_q
        efd = eq1 + (xd - xd1) * i_d
        p1d = eq1 - (xd1 - xl) * i_d
        p2q = -ed1 - (xq1 - xl) * i_q
        free = cls.free(row, K)
        z0 = np.r_[delta, efd, np.array([eq1, ed1, p1d, p2q])[[s - 2 for s in free]]]
        Pm = row.copy().reshape(1, -1)
        Pm[0, K.P_MSCALE] = 1.0
        Pm[0, K.P_EXC] = 0.0
        Pm[0, K.P_GOV] = 0.0
        Pm[0, K.P_PSS] = 0.0
        mbus = np.zeros(1, dtype=np.int64)
        Vr, Vi = np.array([vt.real]), np.array([vt.imag])
        xs0 = np.array([delta, 1.0, eq1, ed1, p1d, p2q] + [0.0] * (K.NS - 6))

        def res(z):
            xx = xs0.copy()
            xx[K.S_DELTA] = z[0]
            Pm[0, K.P_EFD0] = z[1]
            for s, val in zip(free, z[2:]):
                xx[s] = val
            f = np.zeros(K.NS); Ir = np.zeros(1); Ii = np.zeros(1)
            K.eval_machines(xx, Vr, Vi, Pm, mbus, 1.0, f, Ir, Ii)
            return np.r_[Ir[0] - it.real, Ii[0] - it.imag, f[free]]

        z = fsolve(res, z0, xtol=1e-13)
        if np.max(np.abs(res(z))) > 1e-9:
            raise RuntimeError("machine initialisation did not converge")
        xs = xs0[:6].copy()
        xs[0] = z[0]
        for s, val in zip(free, z[2:]):
            xs[s] = val
        te = cls._torque(xs, vt, row, K)
        return xs, float(z[1]), float(te)


class Genrou(TwoAxis):
    """Sub-transient model (Sauer and Pai; GENROU-like): E'q, E'd, damper fluxes psi1d (T''d0) and psi2q (T''q0),
    exponential saturation."""
    model = "genrou"
    aliases = ("sixth_order",)
    code = MachineModel.GENROU
    params = TwoAxis.params + SUBTRANSIENT
    derived = Machine.derived + ("qaxis",)
    states = TwoAxis.states + ("psi1d_pu", "psi2q_pu")
    subtransient = True


MODELS = registry_of(Classical, TwoAxis, Genrou)
DEFAULT = "genrou"
