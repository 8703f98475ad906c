"""Compiled (numba) kernels of the phasor transient-stability engine.

One flat state vector holds NS slots per machine (machine, exciter, governor, PSS); unused slots are frozen and left
out of the Newton unknowns; a P row per machine holds the parameters of its devices (columns PAR_NAMES) and their
model types (P_MODEL, P_EXC, P_PSS, P_GOV). The device classes that declare the parameters (units, defaults), the
states and the packing into P, and initialise the states, are in hil/grid/machines.py, exciters.py, pss.py and
governors.py (base and model types: devices.py). Governor models (TGOV1, IEEEG1) are one small function each
(`tgov1_f`, `ieeeg1_f`: derivatives of their states and the mechanical power). Bus voltages are real/imag pairs.
The DAE is integrated by the implicit trapezoidal rule, solved simultaneously with the network by Newton's method
with a finite-difference Jacobian that is reused across steps (refreshed after events, on step change or slow
convergence).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

NS = 20
# state slots
S_DELTA, S_OMEGA, S_EQ1, S_ED1, S_PSI1D, S_PSI2Q = 0, 1, 2, 3, 4, 5
S_VM, S_XLL, S_VR, S_EFD, S_XRF = 6, 7, 8, 9, 10
S_G0, S_G1 = 11, 12
S_P0, S_P1, S_P2 = 13, 14, 15
S_G2, S_G3, S_G4, S_G5 = 16, 17, 18, 19
# governor slots: S_G0 valve (TGOV1) / gate position (IEEEG1), S_G1 lead-lag (TGOV1 turbine, IEEEG1 speed relay),
# S_G2..S_G5 the IEEEG1 stages T4..T7 (all on machine base)
STATE_NAMES = ("delta_rad", "omega_pu", "eq1_pu", "ed1_pu", "psi1d_pu", "psi2q_pu", "vm_pu", "xll_pu", "vr_pu",
               "efd_pu", "xrf_pu", "gov_valve_pu", "gov_ll_pu", "pss_wo_pu", "pss_ll1_pu", "pss_ll2_pu",
               "gov_l4_pu", "gov_l5_pu", "gov_l6_pu", "gov_l7_pu")

# parameter columns
PAR_NAMES = ("model", "h_s", "d_pu", "ra_pu", "xd_pu", "xq_pu", "xd1_pu", "xq1_pu", "xd2_pu", "xq2_pu", "xl_pu",
             "td01_s", "tq01_s", "td02_s", "tq02_s", "sat_a", "sat_b", "sat_psi_t1_pu", "mscale", "qaxis",
             "exc", "ka", "ta_s", "tb_s", "tc_s", "tr_s", "efd_max_pu", "efd_min_pu", "vr_max_pu", "vr_min_pu",
             "ke", "te_s", "kf", "tf_s", "se_a", "se_b", "vref_pu", "efd0_pu",
             "gov", "r_pu", "t1_s", "t2_s", "t3_s", "v_max_pu", "v_min_pu", "dt_pu", "pref_pu", "tm0_pu",
             "pss", "ks", "tw_s", "pt1_s", "pt2_s", "pt3_s", "pt4_s", "vs_max_pu", "vs_min_pu",
             "gk_pu", "t4_s", "t5_s", "t6_s", "t7_s", "gk1", "gk2", "gk3", "gk4", "gk5", "gk6", "gk7", "gk8",
             "uo_pu_s", "uc_pu_s", "gov_hold")
NPAR = len(PAR_NAMES)
(P_MODEL, P_H, P_D, P_RA, P_XD, P_XQ, P_XD1, P_XQ1, P_XD2, P_XQ2, P_XL, P_TD01, P_TQ01, P_TD02, P_TQ02, P_SATA,
 P_SATB, P_SATT1, P_MSCALE, P_QAX, P_EXC, P_KA, P_TA, P_TB, P_TC, P_TR, P_EFMAX, P_EFMIN, P_VRMAX, P_VRMIN, P_KE,
 P_TE, P_KF, P_TF, P_SEA, P_SEB, P_VREF, P_EFD0, P_GOV, P_R, P_T1, P_T2, P_T3, P_VMAX, P_VMIN, P_DT, P_PREF, P_TM0,
 P_PSS, P_KS, P_TW, P_PT1, P_PT2, P_PT3, P_PT4, P_VSMAX, P_VSMIN,
 P_GK, P_T4, P_T5, P_T6, P_T7, P_GK1, P_GK2, P_GK3, P_GK4, P_GK5, P_GK6, P_GK7, P_GK8, P_UO, P_UC,
 P_GHOLD) = range(NPAR)
# model types in the type columns P_MODEL, P_EXC, P_PSS, P_GOV: the values of the IntEnums of hil/grid/devices.py
# (MachineModel, ExciterModel, PssModel, GovernorModel; checked below at import), as float literals here because
# numba compiles module globals into its cached code and only watches this file for changes
GEN_CLASSICAL, GEN_TWO_AXIS, GEN_GENROU = 2.0, 4.0, 6.0
EXC_NONE, EXC_ST1A, EXC_DC1A = 0.0, 1.0, 2.0
PSS_NONE, PSS_LEAD_LAG = 0.0, 1.0
GOV_NONE, GOV_TGOV1, GOV_IEEEG1 = 0.0, 1.0, 2.0


def _check_model_types():
    from .devices import ExciterModel, GovernorModel, MachineModel, PssModel
    here = {MachineModel: (GEN_CLASSICAL, GEN_TWO_AXIS, GEN_GENROU), ExciterModel: (EXC_NONE, EXC_ST1A, EXC_DC1A),
            PssModel: (PSS_NONE, PSS_LEAD_LAG), GovernorModel: (GOV_NONE, GOV_TGOV1, GOV_IEEEG1)}
    for enum, vals in here.items():
        if tuple(float(e) for e in enum) != vals:
            raise ImportError(f"hil.grid.kernels: model types {vals} differ from devices.{enum.__name__} "
                              f"{[(e.name, int(e)) for e in enum]}; change both (and so the kernel cache)")


_check_model_types()


@njit(cache=True)
def _clip(v, lo, hi):
    if v > hi:
        return hi
    if v < lo:
        return lo
    return v


@njit(cache=True)
def machine_outputs(x, Vr, Vi, P, mbus, m):
    """Stator solution of machine m: returns (Id, Iq, Te, Eqpp, Edpp, psid2, psiq2) on machine base."""
    o = m * NS
    delta = x[o + S_DELTA]
    model = P[m, P_MODEL]
    xd2 = P[m, P_XD2]; xq2 = P[m, P_XQ2]; xl = P[m, P_XL]; ra = P[m, P_RA]
    if model == GEN_GENROU:
        xd1 = P[m, P_XD1]; xq1 = P[m, P_XQ1]
        psid2 = (xd2 - xl) / (xd1 - xl) * x[o + S_EQ1] + (xd1 - xd2) / (xd1 - xl) * x[o + S_PSI1D]
        psiq2 = -(xq2 - xl) / (xq1 - xl) * x[o + S_ED1] + (xq1 - xq2) / (xq1 - xl) * x[o + S_PSI2Q]
    else:
        psid2 = x[o + S_EQ1]
        psiq2 = -x[o + S_ED1]
    eqpp = psid2
    edpp = -psiq2
    b = mbus[m]
    sd = math.sin(delta); cd = math.cos(delta)
    vd = Vr[b] * sd - Vi[b] * cd
    vq = Vr[b] * cd + Vi[b] * sd
    a1 = vd - edpp
    b1 = vq - eqpp
    det = ra * ra + xd2 * xq2
    i_d = (-ra * a1 - xq2 * b1) / det
    i_q = (xd2 * a1 - ra * b1) / det
    te = eqpp * i_q + edpp * i_d + (xq2 - xd2) * i_d * i_q
    return i_d, i_q, te, eqpp, edpp, psid2, psiq2


@njit(cache=True)
def pss_output(x, P, m):
    o = m * NS
    if P[m, P_PSS] == PSS_NONE:
        return 0.0
    u = P[m, P_KS] * (x[o + S_OMEGA] - 1.0)
    yw = u - x[o + S_P0]
    y1 = P[m, P_PT1] / P[m, P_PT2] * yw + (1.0 - P[m, P_PT1] / P[m, P_PT2]) * x[o + S_P1]
    y2 = P[m, P_PT3] / P[m, P_PT4] * y1 + (1.0 - P[m, P_PT3] / P[m, P_PT4]) * x[o + S_P2]
    return _clip(y2, P[m, P_VSMIN], P[m, P_VSMAX])


@njit(cache=True)
def field_voltage(x, P, m, vt):
    """Field voltage of machine m (pu) from its exciter; manual excitation returns the constant efd0."""
    o = m * NS
    exc = P[m, P_EXC]
    if exc == EXC_NONE:
        return P[m, P_EFD0]
    if exc == EXC_DC1A:
        return x[o + S_EFD]
    # ST1A-like
    if P[m, P_TA] > 0.0:
        return x[o + S_EFD]
    vm = x[o + S_VM] if P[m, P_TR] > 0.0 else vt
    u = P[m, P_VREF] - vm + pss_output(x, P, m)
    if P[m, P_TB] > 0.0:
        y = P[m, P_TC] / P[m, P_TB] * u + (1.0 - P[m, P_TC] / P[m, P_TB]) * x[o + S_XLL]
    else:
        y = u
    return _clip(P[m, P_KA] * y, P[m, P_EFMIN], P[m, P_EFMAX])


@njit(cache=True)
def store_field_voltage(x, V, P, mbus):
    """Write the field voltage into the S_EFD slot of every machine whose field voltage is not a state (manual
    excitation; ST1A with TA = 0, whose efd is KA times the lead-lag output, clipped to the ceiling), so that recorded
    states (efd_pu) hold it, not 0. The dynamics never read the slot for those machines (field_voltage)."""
    nb = V.shape[0] // 2
    for m in range(P.shape[0]):
        exc = P[m, P_EXC]
        if exc == EXC_NONE or (exc == EXC_ST1A and P[m, P_TA] <= 0.0):
            b = mbus[m]
            x[m * NS + S_EFD] = field_voltage(x, P, m, math.sqrt(V[b] * V[b] + V[nb + b] * V[nb + b]))


@njit(cache=True)
def _windup(v, dv, P, m):
    """Non-windup limit of a governor valve / gate state on [P_VMIN, P_VMAX]: a state that starts the step on a limit
    (P_GHOLD = +1 upper, -1 lower, set by gov_hold at each step start) gets no derivative outward during the step;
    one that crosses a limit within the step is clipped onto it afterwards (clip_states). Deciding from the step's
    start keeps the Newton residual smooth while the limit is entered (an iterate-dependent switch chatters)."""
    hold = P[m, P_GHOLD]
    if (hold > 0.0 and dv > 0.0) or (hold < 0.0 and dv < 0.0):
        return 0.0
    return dv


@njit(cache=True)
def gov_hold(x, P):
    """P_GHOLD of every governed machine from its valve / gate state at the start of a step."""
    for m in range(P.shape[0]):
        if P[m, P_GOV] != GOV_NONE:
            v = x[m * NS + S_G0]
            P[m, P_GHOLD] = 1.0 if v >= P[m, P_VMAX] else (-1.0 if v <= P[m, P_VMIN] else 0.0)


@njit(cache=True)
def tgov1_f(x, P, m, o, dw, f):
    """TGOV1 (machine base): valve lag 1/(1 + s T1) on Pref - dw/R, limited to [VMIN, VMAX] (non-windup),
    turbine lead-lag (1 + s T2)/(1 + s T3); returns Pm = lead-lag output - Dt dw. Writes f of S_G0, S_G1."""
    f[o + S_G0] = _windup(x[o + S_G0], ((P[m, P_PREF] - dw / P[m, P_R]) - x[o + S_G0]) / P[m, P_T1], P, m)
    f[o + S_G1] = (x[o + S_G0] - x[o + S_G1]) / P[m, P_T3]
    return P[m, P_T2] / P[m, P_T3] * x[o + S_G0] + (1.0 - P[m, P_T2] / P[m, P_T3]) * x[o + S_G1] - P[m, P_DT] * dw


@njit(cache=True)
def _stage(x, P, f, m, o, slot, col, u):
    """First-order stage 1/(1 + s T) of the IEEEG1 turbine; T = 0 passes u through (slot frozen)."""
    t = P[m, col]
    if t > 0.0:
        f[o + slot] = (u - x[o + slot]) / t
        return x[o + slot]
    return u


@njit(cache=True)
def ieeeg1_f(x, P, m, o, dw, f):
    """IEEEG1 (IEEE 1973 / PSS/E, machine base): speed relay K (1 + s T2)/(1 + s T1) on the under-speed -dw, valve
    servo (P0 + relay - gate)/T3 rate-limited to [UC, UO], integrated to the gate position limited to [PMIN, PMAX]
    (non-windup); four stages 1/(1 + s T4..T7); returns Pm = sum of the fractions K1..K8 (HP and LP on
    this shaft) times the stage outputs. Writes f of S_G0, S_G1, S_G2..S_G5."""
    u = -P[m, P_GK] * dw
    t1 = P[m, P_T1]
    if t1 > 0.0:
        f[o + S_G1] = (u - x[o + S_G1]) / t1
        y = P[m, P_T2] / t1 * u + (1.0 - P[m, P_T2] / t1) * x[o + S_G1]
    else:
        y = u
    gate = x[o + S_G0]
    f[o + S_G0] = _windup(gate, _clip((P[m, P_PREF] + y - gate) / P[m, P_T3], P[m, P_UC], P[m, P_UO]), P, m)
    y4 = _stage(x, P, f, m, o, S_G2, P_T4, gate)
    y5 = _stage(x, P, f, m, o, S_G3, P_T5, y4)
    y6 = _stage(x, P, f, m, o, S_G4, P_T6, y5)
    y7 = _stage(x, P, f, m, o, S_G5, P_T7, y6)
    return ((P[m, P_GK1] + P[m, P_GK2]) * y4 + (P[m, P_GK3] + P[m, P_GK4]) * y5
            + (P[m, P_GK5] + P[m, P_GK6]) * y6 + (P[m, P_GK7] + P[m, P_GK8]) * y7)


@njit(cache=True)
def governor_f(x, P, m, o, dw, f):
    """Mechanical power (machine base) of machine m from its governor (constant tm0 without one)."""
    gov = P[m, P_GOV]
    if gov == GOV_TGOV1:
        return tgov1_f(x, P, m, o, dw, f)
    if gov == GOV_IEEEG1:
        return ieeeg1_f(x, P, m, o, dw, f)
    return P[m, P_TM0]


@njit(cache=True)
def mech_power(x, P, m):
    """Mechanical power of machine m (machine base) at the present state."""
    o = m * NS
    f = np.zeros(x.shape[0])
    return governor_f(x, P, m, o, x[o + S_OMEGA] - 1.0, f)


@njit(cache=True)
def eval_machines(x, Vr, Vi, P, mbus, ws, f, Ir, Ii):
    """Derivatives f (all slots) and machine current injections (system base, added into Ir, Ii)."""
    nm = P.shape[0]
    for m in range(nm):
        o = m * NS
        for k in range(NS):
            f[o + k] = 0.0
        i_d, i_q, te, eqpp, edpp, psid2, psiq2 = machine_outputs(x, Vr, Vi, P, mbus, m)
        b = mbus[m]
        vt = math.sqrt(Vr[b] * Vr[b] + Vi[b] * Vi[b])
        w = x[o + S_OMEGA]
        dw = w - 1.0
        # governor
        tm = governor_f(x, P, m, o, dw, f)
        f[o + S_DELTA] = ws * dw
        f[o + S_OMEGA] = (tm - te - P[m, P_D] * dw) / (2.0 * P[m, P_H])
        # PSS
        if P[m, P_PSS] != PSS_NONE:
            u = P[m, P_KS] * dw
            yw = u - x[o + S_P0]
            f[o + S_P0] = (u - x[o + S_P0]) / P[m, P_TW]
            y1 = P[m, P_PT1] / P[m, P_PT2] * yw + (1.0 - P[m, P_PT1] / P[m, P_PT2]) * x[o + S_P1]
            f[o + S_P1] = (yw - x[o + S_P1]) / P[m, P_PT2]
            f[o + S_P2] = (y1 - x[o + S_P2]) / P[m, P_PT4]
        # exciter
        exc = P[m, P_EXC]
        if exc != EXC_NONE:
            if P[m, P_TR] > 0.0:
                f[o + S_VM] = (vt - x[o + S_VM]) / P[m, P_TR]
                vm = x[o + S_VM]
            else:
                vm = vt
            vs = pss_output(x, P, m)
            if exc == EXC_DC1A:
                efd = x[o + S_EFD]
                vf = 0.0
                if P[m, P_KF] > 0.0:
                    vf = P[m, P_KF] / P[m, P_TF] * (efd - x[o + S_XRF])
                    f[o + S_XRF] = (efd - x[o + S_XRF]) / P[m, P_TF]
                u = P[m, P_VREF] - vm + vs - vf
            else:
                u = P[m, P_VREF] - vm + vs
            if P[m, P_TB] > 0.0:
                y = P[m, P_TC] / P[m, P_TB] * u + (1.0 - P[m, P_TC] / P[m, P_TB]) * x[o + S_XLL]
                f[o + S_XLL] = (u - x[o + S_XLL]) / P[m, P_TB]
            else:
                y = u
            if exc == EXC_DC1A:
                f[o + S_VR] = (P[m, P_KA] * y - x[o + S_VR]) / P[m, P_TA]
                efd = x[o + S_EFD]
                se = P[m, P_SEA] * math.exp(P[m, P_SEB] * abs(efd)) if P[m, P_SEA] > 0.0 else 0.0
                f[o + S_EFD] = (x[o + S_VR] - (P[m, P_KE] + se) * efd) / P[m, P_TE]
            elif P[m, P_TA] > 0.0:
                f[o + S_EFD] = (P[m, P_KA] * y - x[o + S_EFD]) / P[m, P_TA]
        efd = field_voltage(x, P, m, vt)
        # machine electrical states
        model = P[m, P_MODEL]
        if model >= GEN_TWO_AXIS:      # field and transient circuits (the type is the model order)
            xd = P[m, P_XD]; xq = P[m, P_XQ]; xd1 = P[m, P_XD1]; xq1 = P[m, P_XQ1]; xl = P[m, P_XL]
            satd = 0.0
            satq = 0.0
            if P[m, P_SATA] > 0.0:
                psiat = math.sqrt(psid2 * psid2 + psiq2 * psiq2)
                if psiat > P[m, P_SATT1]:
                    se = P[m, P_SATA] * math.exp(P[m, P_SATB] * (psiat - P[m, P_SATT1])) / psiat
                    satd = psid2 * se
                    satq = (xq - xl) / (xd - xl) * edpp * se
            if model == GEN_GENROU:
                xd2 = P[m, P_XD2]; xq2 = P[m, P_XQ2]
                gd = (xd1 - xd2) / ((xd1 - xl) * (xd1 - xl))
                gq = (xq1 - xq2) / ((xq1 - xl) * (xq1 - xl))
                eq1 = x[o + S_EQ1]; ed1 = x[o + S_ED1]; p1d = x[o + S_PSI1D]; p2q = x[o + S_PSI2Q]
                f[o + S_EQ1] = (-eq1 - (xd - xd1) * (i_d - gd * (p1d + (xd1 - xl) * i_d - eq1)) - satd + efd) / P[m, P_TD01]
                f[o + S_PSI1D] = (-p1d + eq1 - (xd1 - xl) * i_d) / P[m, P_TD02]
                f[o + S_ED1] = (-ed1 + (xq - xq1) * (i_q - gq * (p2q + (xq1 - xl) * i_q + ed1)) - satq) / P[m, P_TQ01]
                f[o + S_PSI2Q] = (-p2q - ed1 - (xq1 - xl) * i_q) / P[m, P_TQ02]
            else:
                f[o + S_EQ1] = (-x[o + S_EQ1] - (xd - xd1) * i_d - satd + efd) / P[m, P_TD01]
                if P[m, P_QAX] != 0.0:
                    f[o + S_ED1] = (-x[o + S_ED1] + (xq - xq1) * i_q - satq) / P[m, P_TQ01]
        delta = x[o + S_DELTA]
        ms = P[m, P_MSCALE]
        Ir[b] += (i_d * math.sin(delta) + i_q * math.cos(delta)) * ms
        Ii[b] += (-i_d * math.cos(delta) + i_q * math.sin(delta)) * ms


@njit(cache=True)
def eval_loads(Vr, Vi, lbus, L, vbrk, Ir, Ii):
    """Constant-current and constant-power load parts (the constant-Z part is in Y). L columns:
    [p_i, q_i, p_p, q_p, v0] in system pu; below vbrk the I and P parts fade to constant impedance."""
    for k in range(lbus.shape[0]):
        b = lbus[k]
        vr = Vr[b]; vi = Vi[b]
        v2 = vr * vr + vi * vi
        if v2 < 1e-16:
            continue
        vm = math.sqrt(v2)
        v0 = L[k, 4]
        if vm >= vbrk:
            gi = vm / v0
            gp = 1.0
        else:
            gi = vm * vm / (vbrk * v0)
            gp = v2 / (vbrk * vbrk)
        sr = L[k, 0] * gi + L[k, 2] * gp
        si = L[k, 1] * gi + L[k, 3] * gp
        Ir[b] -= (sr * vr + si * vi) / v2
        Ii[b] -= (sr * vi - si * vr) / v2


@njit(cache=True)
def eval_all(x, Vr, Vi, P, mbus, ws, G, B, lbus, L, vbrk, iext, f, g):
    """Continuous-time DAE: f = dx/dt (all slots), g = current mismatch (Re rows then Im rows) per bus."""
    nb = Vr.shape[0]
    Ir = np.zeros(nb)
    Ii = np.zeros(nb)
    eval_machines(x, Vr, Vi, P, mbus, ws, f, Ir, Ii)
    eval_loads(Vr, Vi, lbus, L, vbrk, Ir, Ii)
    for i in range(nb):
        sr = Ir[i] + iext[0, i]
        si = Ii[i] + iext[1, i]
        for j in range(nb):
            sr -= G[i, j] * Vr[j] - B[i, j] * Vi[j]
            si -= G[i, j] * Vi[j] + B[i, j] * Vr[j]
        g[i] = sr
        g[nb + i] = si


@njit(cache=True)
def _unpack(u, x, act, nb, Vr, Vi):
    na = act.shape[0]
    for k in range(na):
        x[act[k]] = u[k]
    for i in range(nb):
        Vr[i] = u[na + i]
        Vi[i] = u[na + nb + i]


@njit(cache=True)
def residual(u, x_old, f_old, h, act, P, mbus, ws, G, B, lbus, L, vbrk, iext, x, f, F):
    """Trapezoidal residual: F_x = x - x_old - h/2 (f + f_old) on active states, F_v = network current mismatch."""
    nb = G.shape[0]
    na = act.shape[0]
    Vr = np.empty(nb)
    Vi = np.empty(nb)
    x[:] = x_old
    _unpack(u, x, act, nb, Vr, Vi)
    g = np.empty(2 * nb)
    eval_all(x, Vr, Vi, P, mbus, ws, G, B, lbus, L, vbrk, iext, f, g)
    for k in range(na):
        j = act[k]
        F[k] = x[j] - x_old[j] - 0.5 * h * (f[j] + f_old[j])
    for i in range(2 * nb):
        F[na + i] = g[i]


@njit(cache=True)
def lu_factor(A, piv):
    """In-place LU with partial pivoting (Doolittle); piv[k] = row swapped with k."""
    n = A.shape[0]
    for k in range(n):
        p = k
        amax = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > amax:
                amax = abs(A[i, k]); p = i
        piv[k] = p
        if p != k:
            for j in range(n):
                t = A[k, j]; A[k, j] = A[p, j]; A[p, j] = t
        akk = A[k, k]
        if akk == 0.0:
            akk = 1e-300
            A[k, k] = akk
        for i in range(k + 1, n):
            A[i, k] /= akk
            lik = A[i, k]
            if lik != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= lik * A[k, j]


@njit(cache=True)
def lu_solve(LU, piv, b):
    n = LU.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            t = b[k]; b[k] = b[p]; b[p] = t
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= LU[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= LU[i, j] * b[j]
        b[i] = s / LU[i, i]


@njit(cache=True)
def fd_jacobian(u, x_old, f_old, h, act, P, mbus, ws, G, B, lbus, L, vbrk, iext, J):
    n = u.shape[0]
    x = np.empty_like(x_old)
    f = np.empty_like(x_old)
    F0 = np.empty(n)
    F1 = np.empty(n)
    residual(u, x_old, f_old, h, act, P, mbus, ws, G, B, lbus, L, vbrk, iext, x, f, F0)
    up = u.copy()
    for j in range(n):
        eps = 1e-7 * (1.0 + abs(u[j]))
        up[j] = u[j] + eps
        residual(up, x_old, f_old, h, act, P, mbus, ws, G, B, lbus, L, vbrk, iext, x, f, F1)
        for i in range(n):
            J[i, j] = (F1[i] - F0[i]) / eps
        up[j] = u[j]


@njit(cache=True)
def clip_states(x, P):
    """Non-windup limits applied after each step (regulator output, ST1A efd with TA, governor valve / gate position:
    TGOV1 [VMIN, VMAX], IEEEG1 [PMIN, PMAX], both in the P_VMIN / P_VMAX columns)."""
    nm = P.shape[0]
    changed = False
    for m in range(nm):
        o = m * NS
        if P[m, P_EXC] == EXC_DC1A:
            v = _clip(x[o + S_VR], P[m, P_VRMIN], P[m, P_VRMAX])
            if v != x[o + S_VR]:
                x[o + S_VR] = v; changed = True
        elif P[m, P_EXC] == EXC_ST1A and P[m, P_TA] > 0.0:
            v = _clip(x[o + S_EFD], P[m, P_EFMIN], P[m, P_EFMAX])
            if v != x[o + S_EFD]:
                x[o + S_EFD] = v; changed = True
        if P[m, P_GOV] != GOV_NONE:
            v = _clip(x[o + S_G0], P[m, P_VMIN], P[m, P_VMAX])
            if v != x[o + S_G0]:
                x[o + S_G0] = v; changed = True
    return changed


@njit(cache=True)
def run_steps(nsteps, h, x, V, V_prev, f_old, act, P, mbus, ws, G, B, lbus, L, vbrk, iext, J, piv, jac_state,
              jac_theta, dpos, tol, maxit, out_V, out_x, record):
    """Advance nsteps trapezoidal steps in place (x, V = [Vr, Vi], f_old). jac_state[0] = 1 if J holds a valid LU
    for this h. Returns (total Newton iterations, 0 if ok else number of failed steps)."""
    nb = G.shape[0]
    na = act.shape[0]
    n = na + 2 * nb
    u = np.empty(n)
    F = np.empty(n)
    du = np.empty(n)
    xw = np.empty_like(x)
    fw = np.empty_like(x)
    iters = 0
    fails = 0
    for s in range(nsteps):
        gov_hold(x, P)
        for k in range(na):
            u[k] = x[act[k]] + h * f_old[act[k]]
        for i in range(2 * nb):
            u[na + i] = 2.0 * V[i] - V_prev[i]
        ok = False
        refreshed = False
        it = 0
        while it < maxit:
            residual(u, x, f_old, h, act, P, mbus, ws, G, B, lbus, L, vbrk, iext, xw, fw, F)
            err = 0.0
            for i in range(n):
                if abs(F[i]) > err:
                    err = abs(F[i])
            if err < tol:
                ok = True
                break
            th = 0.0
            for m in range(dpos.shape[0]):
                th += u[dpos[m]]
            th /= max(dpos.shape[0], 1)
            if jac_state[0] == 0 or (it >= 4 and not refreshed):
                fd_jacobian(u, x, f_old, h, act, P, mbus, ws, G, B, lbus, L, vbrk, iext, J)
                lu_factor(J, piv)
                jac_state[0] = 1
                jac_state[1] += 1
                jac_theta[0] = th
                refreshed = True
            c = math.cos(th - jac_theta[0])
            sn = math.sin(th - jac_theta[0])
            for i in range(na):
                du[i] = -F[i]
            for i in range(nb):
                fr = F[na + i]; fi = F[na + nb + i]
                du[na + i] = -(c * fr + sn * fi)
                du[na + nb + i] = -(-sn * fr + c * fi)
            lu_solve(J, piv, du)
            for i in range(na):
                u[i] += du[i]
            for i in range(nb):
                a = du[na + i]; b = du[na + nb + i]
                u[na + i] += c * a - sn * b
                u[na + nb + i] += sn * a + c * b
            it += 1
            iters += 1
        if not ok:
            fails += 1
        x[:] = xw
        for i in range(2 * nb):
            V_prev[i] = V[i]
            V[i] = u[na + i]
        if clip_states(x, P):
            gov_hold(x, P)
            Vr = V[:nb].copy()
            Vi = V[nb:].copy()
            g = np.empty(2 * nb)
            eval_all(x, Vr, Vi, P, mbus, ws, G, B, lbus, L, vbrk, iext, fw, g)
        f_old[:] = fw
        store_field_voltage(x, V, P, mbus)
        if it > 3:
            jac_state[0] = 0   # slow convergence: refresh next step
        if record:
            for i in range(2 * nb):
                out_V[s, i] = V[i]
            for k in range(x.shape[0]):
                out_x[s, k] = x[k]
    return iters, fails
