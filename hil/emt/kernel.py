"""Numba kernel: advances the study area by up to one exchange interval (n steps of dt) per call.

Per step: sources at t_{k+1}; right-hand side from branch-group histories, injections, FDNE histories;
x = Minv @ rhs (Minv: inverse of the MNA matrix, computed once per topology by the caller); group
updates; FDNE recursion; one-cycle DFT phasors; DFIG models (they predict their EMFs for the next step:
`_turbine_step`, a sequence of one small function per subsystem, see docs/emt.md "Kernel structure").
A step flagged for critical damping adjustment is done as two backward-Euler half steps (same matrix).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .aero import cp_coefficient  # noqa: F401  (the one Cp formula; also K.cp_coefficient for hil.emt.dfig)

SQ2 = math.sqrt(2.0)
SQ3 = math.sqrt(3.0)
A_RE, A_IM = -0.5, SQ3 / 2.0  # a = exp(j 2 pi / 3)

# ---- turbine parameter indices (tb_p) ------------------------------------------------------------
(P_LM, P_LR, P_LS, P_RR, P_SIGLR, P_WB, P_VBPK, P_IBPK, P_HT, P_HG, P_KSH, P_DSH, P_KOPT, P_PMAX,
 P_LOPT, P_CPMAX, P_VRATED, P_PRATED, P_TAUP, P_RATEP, P_BMIN, P_BMAX, P_PLLKP, P_PLLKI, P_KPR, P_KIR,
 P_IRMAX, P_VRMAX, P_QMODE, P_KIQ, P_KPV, P_KIV, P_XF, P_RF, P_KPG, P_KIG, P_IGMAX, P_EGMAX, P_KPDC,
 P_KIDC, P_TAUDC, P_VDCREF, P_CBION, P_CBR, P_CBTMIN, P_CBVREL, P_CHVON, P_CHK, P_C1, P_C2, P_C3, P_C4,
 P_C5, P_C6, P_WTRATED, P_VPINV, P_IGQREF, P_FRTK, P_KIT, P_RS, P_CBIOFF) = range(61)
N_TP = 61
# ---- turbine state indices (tb_s) ----------------------------------------------------------------
(S_PSIRD, S_PSIRQ, S_WR, S_WT, S_TW, S_BETA, S_THPLL, S_WPLL, S_XPLL, S_XRD, S_XRQ, S_XQ, S_XV, S_VDC,
 S_XDC, S_XGD, S_XGQ, S_CB, S_CBT, S_CH, S_PSIS, S_VRD, S_VRQ, S_EGD, S_EGQ, S_TE, S_TM, S_TSH, S_PE,
 S_QE, S_LOCK, S_VS, S_QREF, S_PREF, S_CBN, S_XT, S_CTHP, S_STHP) = range(38)
N_TS = 38
# ---- turbine inputs (tb_in) ----------------------------------------------------------------------
I_WIND, I_PITCH, I_QREF, I_VREF = range(4)
N_TI = 4
# ---- per-exchange accumulators (tb_acc) -----------------------------------------------------------
A_P, A_Q, A_N, A_PSTAT = range(4)
N_TA = 4


@njit(cache=True)
def _space_vector(xa, xb, xc):
    """(2/3)(xa + a xb + a^2 xc) as (re, im)."""
    re = (2.0 / 3.0) * (xa - 0.5 * xb - 0.5 * xc)
    im = (xb - xc) / SQ3
    return re, im


@njit(cache=True)
def dft_push(dft_buf, dft_sum, z, pos, xa, xb, xc, cw, sw, nwin, frac):
    """Push one three-phase sample of signal z into its one-cycle DFT and return the positive-sequence
    phasor (RMS, phase a, synchronous frame). cw, sw = cos/sin(w0 t); pos: ring position of this sample.
    Trapezoidal integral of the demodulated space vector over exactly one nominal period T0 = (nwin + frac) dt
    (the fractional end interpolated linearly)."""
    B = nwin + 2
    ar, ai = _space_vector(xa, xb, xc)
    znew = complex((ar * cw + ai * sw) / SQ2, (ai * cw - ar * sw) / SQ2)
    old = dft_buf[z, (pos + 1) % B]          # z[k - nwin - 1] leaves the running sum
    dft_sum[z] += znew - old
    dft_buf[z, pos] = znew
    zw = dft_buf[z, (pos + 2) % B]           # z[k - nwin]
    zw1 = dft_buf[z, (pos + 1) % B]          # z[k - nwin - 1]
    zend = zw + frac * (zw1 - zw)
    integ = dft_sum[z] - 0.5 * (znew + zw) + frac * 0.5 * (zw + zend)
    return integ / (nwin + frac)


# ---- DFIG step, one small function per subsystem ---------------------------------------------------------------
# Per unit on the machine base (voltages, currents, fluxes, powers, torques; speeds in pu of w0), time in s, angles
# in rad, pitch in deg, wind in m/s. tp: parameters (P_*), ts: states (S_*), tin: inputs (I_*). Complex quantities
# are (re, im) pairs: "nominal frame" = demodulated by e^{-j w0 t}; "PLL frame" = nominal frame rotated by -thp
# (thp = theta_pll - w0 t, ts[S_THPLL], its cos/sin kept in ts[S_CTHP], ts[S_STHP]); "SFO frame" = stator-flux
# frame = PLL frame rotated by +90 deg. Each function reads and writes its own states in the order of the original
# single function, so the step is bit-identical to it.
# Speed (docs/emt.md "Kernel structure"): plain @njit, so LLVM inlines them (the RSC current control and the GSC are
# two functions each: as one, each stayed a call), and _nrt=False: they only index the arrays they are passed
# (borrowed from _turbine_step), so no reference counting. With NRT, or with numba's inline="always", the call
# sites add NRT_incref/decref pairs on tp/ts/tin (24/37 instead of 6/7 per step): the kernel was ~5 % slower.


@njit(cache=True, _nrt=False)
def _measure(tp, ts, va, vb, vc, isa, isb, isc, jga, jgb, jgc, c0, s0):
    """Terminal measurements in pu, nominal frame. va..vc: terminal phase voltages (V); isa..isc: stator current
    into the machine (A); jga..jgc: current into the GSC (A); c0, s0 = cos/sin(w0 t). The positive-sequence space
    vectors are demodulated by e^{-j w0 t} and divided by the peak bases; the rotor current follows from the rotor
    flux state, i_r = (psi_r - Lm i_s)/Lr. Why: every control below acts on these slowly varying phasors.
    Writes ts[S_VS] = |v_s|; returns (vsr, vsi, isr, isi, jgr, jgi, irr, iri, vmag)."""
    vbpk, ibpk = tp[P_VBPK], tp[P_IBPK]
    ar, ai = _space_vector(va, vb, vc)
    vsr = (ar * c0 + ai * s0) / vbpk
    vsi = (ai * c0 - ar * s0) / vbpk
    ar, ai = _space_vector(isa, isb, isc)
    isr = (ar * c0 + ai * s0) / ibpk
    isi = (ai * c0 - ar * s0) / ibpk
    ar, ai = _space_vector(jga, jgb, jgc)
    jgr = (ar * c0 + ai * s0) / ibpk
    jgi = (ai * c0 - ar * s0) / ibpk
    lm, lr = tp[P_LM], tp[P_LR]
    irr = (ts[S_PSIRD] - lm * isr) / lr
    iri = (ts[S_PSIRQ] - lm * isi) / lr
    vmag = math.sqrt(vsr * vsr + vsi * vsi)
    ts[S_VS] = vmag
    return vsr, vsi, isr, isi, jgr, jgi, irr, iri, vmag


@njit(cache=True, _nrt=False)
def _pll(tp, ts, vsr, vsi, vmag, dt):
    """SRF-PLL, normalised error: v_s (vsr, vsi: pu, nominal frame, |v_s| = vmag) in the PLL frame, the PI on
    v_q/|v| sets the PLL frequency ts[S_WPLL] (pu, limited to 0.8..1.2), frozen below 0.1 pu (no angle in a
    bolted fault). dt: s. The angle itself advances at the end of the step (_pll_angle_step). Returns (vpd, vpq, wp):
    v_s in the PLL frame (pu) and the frequency (pu)."""
    cp_, sp_ = ts[S_CTHP], ts[S_STHP]
    vpd = vsr * cp_ + vsi * sp_
    vpq = vsi * cp_ - vsr * sp_
    if vmag > 0.1:
        err = vpq / vmag
        x = ts[S_XPLL] + tp[P_PLLKI] * err * dt
        wp = 1.0 + tp[P_PLLKP] * err + x
        if wp > 1.2:
            wp = 1.2
            x = 0.2 - tp[P_PLLKP] * err
        elif wp < 0.8:
            wp = 0.8
            x = -0.2 - tp[P_PLLKP] * err
        ts[S_XPLL] = x
        ts[S_WPLL] = wp
    return vpd, vpq, ts[S_WPLL]


@njit(cache=True, _nrt=False)
def _stator_flux_estimate(ts, vmag, wp, dt):
    """Stator flux magnitude |psi_s| ~ |v_s|/w (pu) filtered over 20 ms, floored at 0.05 pu for the divisions.
    vmag: |v_s| (pu), wp: PLL frequency (pu), dt: s. Why: the SFO rotor-current references scale with it."""
    ts[S_PSIS] += dt / 0.02 * (vmag / wp - ts[S_PSIS])
    psis = ts[S_PSIS]
    if psis < 0.05:
        psis = 0.05
    return psis


@njit(cache=True, _nrt=False)
def _terminal_power(ts, tacc, vsr, vsi, isr, isi, jgr, jgi):
    """P and Q at the terminal (pu, generator convention: stator + GSC current out of the turbine) from v_s, i_s,
    j_g (pu, nominal frame); stored in ts and summed in the per-exchange accumulators (with the stator P) for the
    exchange averages. Returns Q (the RSC's Q loop input)."""
    pe = -(vsr * (isr + jgr) + vsi * (isi + jgi))
    qe = -(vsi * (isr + jgr) - vsr * (isi + jgi))
    ts[S_PE] = pe
    ts[S_QE] = qe
    tacc[A_P] += pe
    tacc[A_Q] += qe
    tacc[A_PSTAT] += -(vsr * isr + vsi * isi)
    tacc[A_N] += 1.0
    return qe


@njit(cache=True, _nrt=False)
def _crowbar(tp, ts, irr, iri, vmag, dt):
    """Fault ride-through crowbar: fires when |i_r| (irr, iri: pu) > P_CBION (2 pu) or Vdc > 1.25 pu (counted in
    ts[S_CBN]), releases after >= P_CBTMIN (s) once |v_s| (vmag, pu) > P_CBVREL. dt: s. Why: protects the RSC
    from the rotor overcurrent a deep voltage dip induces."""
    irmag = math.sqrt(irr * irr + iri * iri)
    if ts[S_CB] < 0.5:
        if irmag > tp[P_CBION] or ts[S_VDC] > 1.25:
            ts[S_CB] = 1.0
            ts[S_CBT] = 0.0
            ts[S_CBN] += 1.0
    else:
        ts[S_CBT] += dt
        if ts[S_CBT] > tp[P_CBTMIN] and (vmag > tp[P_CBVREL] or (irmag < tp[P_CBIOFF] and ts[S_VDC] < tp[P_CHVON])):
            ts[S_CB] = 0.0


@njit(cache=True, _nrt=False)
def _rsc_torque_reference(tp, ts, vsr, vsi, isr, isi, vmag, psis, wr, dt):
    """RSC q-axis (torque) rotor-current reference (pu, SFO frame). MPPT tracking P_ref = k_opt w_r^3 limited to
    0..P_PMAX (pu; stored in ts[S_PREF]), T_ref = P_ref/max(w_r, 0.3), i_rq* = T_ref Ls/(Lm |psi_s|) plus a slow
    integral ts[S_XT] (+-0.2 pu, held in crowbar and below 0.5 pu) on T_ref - T_est, T_est from v_s, i_s (pu,
    nominal frame) with psi_s ~ (v_s - Rs i_s)/j: it trims the flux estimate's approximations. psis: |psi_s| (pu),
    wr: generator speed (pu), vmag: |v_s| (pu), dt: s."""
    pref = tp[P_KOPT] * wr * wr * wr
    if pref > tp[P_PMAX]:
        pref = tp[P_PMAX]
    if pref < 0.0:
        pref = 0.0
    ts[S_PREF] = pref
    wrc = wr if wr > 0.3 else 0.3
    te_ref = pref / wrc
    pser = vsi - tp[P_RS] * isi
    psei = -(vsr - tp[P_RS] * isr)
    te_est = -(pser * isi - psei * isr)
    if ts[S_CB] < 0.5 and vmag > 0.5:
        ts[S_XT] += tp[P_KIT] * (te_ref - te_est) * dt
        if ts[S_XT] > 0.2:
            ts[S_XT] = 0.2
        elif ts[S_XT] < -0.2:
            ts[S_XT] = -0.2
    return te_ref * tp[P_LS] / (tp[P_LM] * psis) + ts[S_XT]


@njit(cache=True, _nrt=False)
def _rsc_reactive_reference(tp, ts, tin, vmag, qe, psis, v_pcc, dt):
    """RSC d-axis (magnetising + reactive) rotor-current reference (pu, SFO frame). Q reference (pu delivered,
    ts[S_QREF]): tin[I_QREF] in Q mode, or a PI on tin[I_VREF] - v_pcc (pu) in V mode (integral +-0.5). i_rd* =
    |psi_s|/Lm + Ls Q_ref/(Lm |v_s|) (feed-forward) + integral ts[S_XQ] on Q_ref - Q (+-0.5 pu, held in crowbar and
    below 0.5 pu; added before its update). vmag: |v_s| (pu), qe: measured Q (pu), psis: |psi_s| (pu), dt: s."""
    if tp[P_QMODE] > 0.5:
        ev = tin[I_VREF] - v_pcc
        ts[S_XV] += tp[P_KIV] * ev * dt
        if ts[S_XV] > 0.5:
            ts[S_XV] = 0.5
        elif ts[S_XV] < -0.5:
            ts[S_XV] = -0.5
        qref = tp[P_KPV] * ev + ts[S_XV]
    else:
        qref = tin[I_QREF]
    ts[S_QREF] = qref
    lm, ls = tp[P_LM], tp[P_LS]
    vmc = vmag if vmag > 0.2 else 0.2
    ird_ref = psis / lm + ls * qref / (lm * vmc) + ts[S_XQ]
    if ts[S_CB] < 0.5 and vmag > 0.5:
        ts[S_XQ] += tp[P_KIQ] * (qref - qe) * dt
        if ts[S_XQ] > 0.5:
            ts[S_XQ] = 0.5
        elif ts[S_XQ] < -0.5:
            ts[S_XQ] = -0.5
    return ird_ref


@njit(cache=True, _nrt=False)
def _rotor_current_limit(tp, ird_ref, irq_ref):
    """|i_r*| <= P_IRMAX (pu) with d priority (magnetising + Q first, the torque current gets what is left).
    ird_ref, irq_ref: SFO-frame references (pu). Returns the limited pair."""
    mag = math.sqrt(ird_ref * ird_ref + irq_ref * irq_ref)
    if mag > tp[P_IRMAX]:
        if abs(ird_ref) >= tp[P_IRMAX]:
            ird_ref = math.copysign(tp[P_IRMAX], ird_ref)
            irq_ref = 0.0
        else:
            irq_ref = math.copysign(math.sqrt(tp[P_IRMAX] ** 2 - ird_ref ** 2), irq_ref)
    return ird_ref, irq_ref


@njit(cache=True, _nrt=False)
def _rsc_feedforward(tp, ts, irr, iri, wp, wr, psis):
    """Rotor current in the SFO frame and the slip feed-forward of the rotor-current PI (pu, SFO frame):
    ff = w_slip (-sigma Lr i_rq, sigma Lr i_rd + (Lm/Ls) |psi_s|). irr, iri: rotor current (pu, nominal frame);
    wp: PLL frequency, wr: generator speed (pu; w_slip = wp - wr); psis: |psi_s| (pu).
    Returns (ir_sd, ir_sq, ffd, ffq)."""
    cp_, sp_ = ts[S_CTHP], ts[S_STHP]
    # SFO = PLL frame x exp(j pi/2)
    irpr = irr * cp_ + iri * sp_
    irpi = iri * cp_ - irr * sp_
    ir_sd, ir_sq = -irpi, irpr
    wslip = wp - wr
    siglr = tp[P_SIGLR]
    ffd = -wslip * siglr * ir_sq
    ffq = wslip * (siglr * ir_sd + tp[P_LM] / tp[P_LS] * psis)
    return ir_sd, ir_sq, ffd, ffq


@njit(cache=True, _nrt=False)
def _rsc_crowbar_voltage(tp, ts, irr, iri, ffd, ffq):
    """Rotor voltage in crowbar: the rotor shorted through P_CBR (pu), v_r = -R_cb i_r (irr, iri: pu, nominal
    frame); the rotor-current PI integrators track the applied voltage minus the feed-forward (ffd, ffq: pu, SFO)
    so the RSC re-enters bumplessly. Returns (vrr, vri) (pu, nominal frame)."""
    cp_, sp_ = ts[S_CTHP], ts[S_STHP]
    vrr = -tp[P_CBR] * irr
    vri = -tp[P_CBR] * iri
    vsd_ = -(vri * cp_ - vrr * sp_)
    vsq_ = vrr * cp_ + vri * sp_
    ts[S_XRD] = vsd_ - ffd
    ts[S_XRQ] = vsq_ - ffq
    return vrr, vri


@njit(cache=True, _nrt=False)
def _rsc_current_pi(tp, ts, ird_ref, irq_ref, ir_sd, ir_sq, ffd, ffq, vdc, dt):
    """Rotor-current PI in the SFO frame (integrators ts[S_XRD], ts[S_XRQ]) plus the slip feed-forward (ffd, ffq),
    |v_r| limited to P_VRMAX * vdc (vdc: DC voltage, pu) with anti-windup (integrators recomputed from the limited
    output). ird_ref, irq_ref: references, ir_sd, ir_sq: rotor current (pu, SFO frame); dt: s.
    Returns (vrr, vri): the rotor voltage (pu, nominal frame)."""
    ed = ird_ref - ir_sd
    eq = irq_ref - ir_sq
    xd = ts[S_XRD] + tp[P_KIR] * ed * dt
    xq = ts[S_XRQ] + tp[P_KIR] * eq * dt
    vd = tp[P_KPR] * ed + xd + ffd
    vq = tp[P_KPR] * eq + xq + ffq
    vmax = tp[P_VRMAX] * vdc
    vm = math.sqrt(vd * vd + vq * vq)
    if vm > vmax:
        sc = vmax / vm
        vd *= sc
        vq *= sc
        xd = vd - tp[P_KPR] * ed - ffd
        xq = vq - tp[P_KPR] * eq - ffq
    ts[S_XRD] = xd
    ts[S_XRQ] = xq
    # sfo -> pll frame (multiply by -j) -> nominal frame (rotate by thp)
    cp_, sp_ = ts[S_CTHP], ts[S_STHP]
    vpr, vpi = vq, -vd
    return vpr * cp_ - vpi * sp_, vpi * cp_ + vpr * sp_


@njit(cache=True, _nrt=False)
def _gsc_current_reference(tp, ts, vpd, vmag, vdc, p_rotor, dt):
    """GSC current references (current into the GSC, pu, PLL frame): d from the DC-voltage PI (integral
    ts[S_XDC], +-P_IGMAX) plus the rotor-power feed-forward p_rotor / v_d; q from the set point P_IGQREF plus FRT
    support P_FRTK (0.9 - |v_s|) below 0.9 pu, with q priority within |i_g| <= P_IGMAX. vpd: v_s d-axis (pu, PLL
    frame); vmag: |v_s| (pu); vdc: DC voltage (pu); p_rotor: power into the rotor (pu); dt: s.
    Returns (jd_ref, jq_ref)."""
    edc = vdc - tp[P_VDCREF]
    ts[S_XDC] += tp[P_KIDC] * edc * dt
    if ts[S_XDC] > tp[P_IGMAX]:
        ts[S_XDC] = tp[P_IGMAX]
    elif ts[S_XDC] < -tp[P_IGMAX]:
        ts[S_XDC] = -tp[P_IGMAX]
    vpc = vpd if vpd > 0.2 else 0.2
    igd = tp[P_KPDC] * edc + ts[S_XDC] - p_rotor / vpc
    # reactive current (delivered, capacitive > 0): set point + FRT support k (0.9 - V) below 0.9 pu
    iq_cap = tp[P_IGQREF]
    if vmag < 0.9:
        iq_cap += tp[P_FRTK] * (0.9 - vmag)
    igmax = tp[P_IGMAX]
    if iq_cap > igmax:
        iq_cap = igmax
    elif iq_cap < -igmax:
        iq_cap = -igmax
    igq = -iq_cap                        # Q = -|v| i_q in the voltage-oriented frame
    idmax = math.sqrt(igmax * igmax - iq_cap * iq_cap)   # reactive current has priority
    if igd > idmax:
        igd = idmax
    elif igd < -idmax:
        igd = -idmax
    return -igd, -igq


@njit(cache=True, _nrt=False)
def _gsc_current_control(tp, ts, jgr, jgi, jd_ref, jq_ref, vpd, vpq, wp, vdc, dt):
    """GSC current PI in the PLL frame (integrators ts[S_XGD], ts[S_XGQ], held while the EMF is limited) with the
    filter decoupling: e_g = v - Rf j - j w Xf j - PI(j* - j), |e_g| <= P_EGMAX * vdc. jgr, jgi: current into the
    GSC (pu, nominal frame); jd_ref, jq_ref: its references (pu, PLL); vpd, vpq: v_s (pu, PLL); wp: PLL frequency
    (pu); vdc: DC voltage (pu); dt: s. Returns (egd, egq, p_gsc): the EMF (pu, PLL frame) and the AC power into
    the GSC at that EMF (pu)."""
    cp_, sp_ = ts[S_CTHP], ts[S_STHP]
    jgpr = jgr * cp_ + jgi * sp_
    jgpi = jgi * cp_ - jgr * sp_
    ed_ = jd_ref - jgpr
    eq_ = jq_ref - jgpi
    xgd = ts[S_XGD] + tp[P_KIG] * ed_ * dt
    xgq = ts[S_XGQ] + tp[P_KIG] * eq_ * dt
    xf, rf = tp[P_XF], tp[P_RF]
    egd = vpd - rf * jgpr + wp * xf * jgpi - (tp[P_KPG] * ed_ + xgd)
    egq = vpq - rf * jgpi - wp * xf * jgpr - (tp[P_KPG] * eq_ + xgq)
    emax = tp[P_EGMAX] * vdc
    em = math.sqrt(egd * egd + egq * egq)
    if em > emax:
        sc = emax / em
        egd *= sc
        egq *= sc
    else:
        ts[S_XGD] = xgd
        ts[S_XGQ] = xgq
    return egd, egq, egd * jgpr + egq * jgpi


@njit(cache=True, _nrt=False)
def _dc_link(tp, ts, vdc, p_rotor, p_gsc, dt):
    """DC link tau Vdc dVdc/dt = P_rotor->dc - P_gsc - P_chopper (explicit Euler, Vdc >= 0.05 pu) with the
    chopper (hysteresis P_CHVON / -0.05 pu, P = P_CHK Vdc^2). vdc: DC voltage (pu); p_rotor: power into the
    rotor, p_gsc: AC power into the GSC (pu); dt: s. Why: the crowbar and the DC-voltage PI act on this state."""
    if ts[S_CH] < 0.5:
        if vdc > tp[P_CHVON]:
            ts[S_CH] = 1.0
    elif vdc < tp[P_CHVON] - 0.05:
        ts[S_CH] = 0.0
    p_ch = 0.0
    if ts[S_CH] > 0.5:
        p_ch = tp[P_CHK] * vdc * vdc
    vdcc = vdc if vdc > 0.3 else 0.3
    vdc_new = vdc + dt * (-p_rotor + p_gsc - p_ch) / (tp[P_TAUDC] * vdcc)
    if vdc_new < 0.05:
        vdc_new = 0.05
    ts[S_VDC] = vdc_new


@njit(cache=True, _nrt=False)
def _pitch_servo(tp, ts, tin, dt):
    """Pitch servo: first order (P_TAUP, s) toward tin[I_PITCH] (deg) with +-P_RATEP (deg/s) rate and
    P_BMIN..P_BMAX (deg) angle limits, explicit Euler over dt (s). Returns the applied pitch ts[S_BETA] (deg)."""
    beta = ts[S_BETA]
    rate = (tin[I_PITCH] - beta) / tp[P_TAUP]
    if rate > tp[P_RATEP]:
        rate = tp[P_RATEP]
    elif rate < -tp[P_RATEP]:
        rate = -tp[P_RATEP]
    beta += rate * dt
    if beta > tp[P_BMAX]:
        beta = tp[P_BMAX]
    elif beta < tp[P_BMIN]:
        beta = tp[P_BMIN]
    ts[S_BETA] = beta
    return beta


@njit(cache=True, _nrt=False)
def _aero_torque(tp, wind, wt, beta):
    """Aerodynamic torque (pu of the machine base) at wind (m/s), turbine speed wt (pu, generator side) and pitch
    beta (deg): lambda = lambda_opt (wt/wt_rated)(v_rated/v), P_m = P_rated (Cp/Cp_max)(v/v_rated)^3 with Cp of
    hil.emt.aero (paper eq. 3); no power below 0.1 m/s; T_m = P_m / max(wt, 0.05)."""
    if wind > 0.1:
        lam = tp[P_LOPT] * (wt / tp[P_WTRATED]) * (tp[P_VRATED] / wind)
        cp = cp_coefficient(lam, beta, tp[P_C1], tp[P_C2], tp[P_C3], tp[P_C4], tp[P_C5], tp[P_C6])
        pm = tp[P_PRATED] * (cp / tp[P_CPMAX]) * (wind / tp[P_VRATED]) ** 3
    else:
        pm = 0.0
    wtc = wt if wt > 0.05 else 0.05
    return pm / wtc


@njit(cache=True, _nrt=False)
def _drive_train(tp, ts, tm, irr, iri, isr, isi, wt, wr, dt):
    """Two-mass drive train: generator torque T_e = -Lm Im(conj(i_r) i_s) (irr, iri, isr, isi: pu, nominal frame),
    shaft torque K theta + D (wt - wr) (theta ts[S_TW], el. rad), explicit Euler of 2H dw/dt for the turbine
    (tm: aero torque, pu) and the generator (speeds wt, wr: pu), held while speed-locked (ts[S_LOCK], warm-up).
    dt: s. Stores T_e, T_m, T_shaft in ts."""
    te = -tp[P_LM] * (irr * isi - iri * isr)   # generator torque = -Im(conj(psi_s) i_s) = -Lm Im(conj(ir) is)
    ts[S_TE] = te
    ts[S_TM] = tm
    tsh = tp[P_KSH] * ts[S_TW] + tp[P_DSH] * (wt - wr)
    ts[S_TSH] = tsh
    if ts[S_LOCK] < 0.5:
        wt_new = wt + dt * (tm - tsh) / (2.0 * tp[P_HT])
        wr_new = wr + dt * (tsh - te) / (2.0 * tp[P_HG])
        ts[S_TW] += dt * tp[P_WB] * (wt_new - wr_new)
        ts[S_WT] = wt_new
        ts[S_WR] = wr_new


@njit(cache=True, _nrt=False)
def _rotor_flux_step(tp, ts, vrr, vri, irr, iri, wr, dt):
    """Rotor flux psi_r (pu, nominal frame, w_frame = 1 pu) over one step by the exponential integrator, exact
    for the forcing f = v_r - Rr i_r held over the step: psi+ = e^{-jx} psi + wb f (1 - e^{-jx})/(j sigma),
    x = sigma dt, sigma = (1 - w_r) wb. vrr, vri: rotor voltage, irr, iri: rotor current (pu); wr: speed at the
    start of the step (pu); dt: s. Why: the steady state is exact at any slip. Writes and returns (psi_rd, psi_rq)."""
    wb, rr = tp[P_WB], tp[P_RR]
    psr, psi_ = ts[S_PSIRD], ts[S_PSIRQ]
    xx = (1.0 - wr) * wb * dt
    cx, sx = math.cos(xx), math.sin(xx)
    ca, sa = cx, -sx
    if abs(xx) > 1e-8:
        phr = sx / xx * dt
        phi = -(1.0 - cx) / xx * dt
    else:
        phr = dt
        phi = -0.5 * xx * dt
    fr = wb * (vrr - rr * irr)
    fi = wb * (vri - rr * iri)
    npsr = psr * ca - psi_ * sa + fr * phr - fi * phi
    npsi = psr * sa + psi_ * ca + fr * phi + fi * phr
    ts[S_PSIRD] = npsr
    ts[S_PSIRQ] = npsi
    return npsr, npsi


@njit(cache=True, _nrt=False)
def _three_phase(er, ei, out):
    """Phase values of the space vector x = er + j ei into out: a = Re(x), b = Re(x a^2), c = Re(x a)."""
    out[0] = er
    out[1] = -0.5 * er + A_IM * ei
    out[2] = -0.5 * er - A_IM * ei


@njit(cache=True, _nrt=False)
def _machine_emf(tp, ts, vrr, vri, npsr, npsi, c1, s1, e_m):
    """Machine EMF e'' = (Lm/Lr)(v_r - (Rr/Lr) psi_r + j w_r psi_r) (pu, nominal frame; vrr, vri: rotor voltage,
    npsr, npsi: the new rotor flux, w_r = the new ts[S_WR]), predicted for t + dt: rotated by w0 (t + dt)
    (c1, s1 = its cos/sin), written as phase voltages (V) into e_m. Why: the network sees the machine as
    R''-L'' behind this EMF, so the stator current is solved implicitly."""
    lm, lr, rr = tp[P_LM], tp[P_LR], tp[P_RR]
    wr = ts[S_WR]
    k = lm / lr
    emr = k * (vrr - rr / lr * npsr - wr * npsi)
    emi = k * (vri - rr / lr * npsi + wr * npsr)
    vbpk = tp[P_VBPK]
    _three_phase((emr * c1 - emi * s1) * vbpk, (emi * c1 + emr * s1) * vbpk, e_m)


@njit(cache=True, _nrt=False)
def _pll_angle_step(tp, ts, wp, dt):
    """Advance the PLL angle thp = theta_pll - w0 t (rad, ts[S_THPLL], wrapped to +-pi) by (wp - 1) wb dt
    (wp: PLL frequency, pu; dt: s) and keep its cos/sin in ts. Returns (cos, sin) of the new angle."""
    ts[S_THPLL] = ts[S_THPLL] + (wp - 1.0) * tp[P_WB] * dt
    if ts[S_THPLL] > math.pi:
        ts[S_THPLL] -= 2.0 * math.pi
    elif ts[S_THPLL] < -math.pi:
        ts[S_THPLL] += 2.0 * math.pi
    cn, sn = math.cos(ts[S_THPLL]), math.sin(ts[S_THPLL])
    ts[S_CTHP] = cn
    ts[S_STHP] = sn
    return cn, sn


@njit(cache=True, _nrt=False)
def _gsc_emf(tp, ts, egd, egq, cn, sn, c1, s1, e_g):
    """GSC EMF (egd, egq: pu, PLL frame) to phase voltages (V) at the PLL angle of t + dt, w0 (t + dt) + thp
    (c1, s1 = cos/sin w0 (t + dt); cn, sn = cos/sin thp), into e_g; the dq EMF is kept in ts."""
    cg, sg = c1 * cn - s1 * sn, s1 * cn + c1 * sn
    vbpk = tp[P_VBPK]
    _three_phase((egd * cg - egq * sg) * vbpk, (egq * cg + egd * sg) * vbpk, e_g)
    ts[S_EGD] = egd
    ts[S_EGQ] = egq


@njit(cache=True)
def _turbine_step(tp, ts, tin, tacc, va, vb, vc, isa, isb, isc, jga, jgb, jgc, c0, s0, c1, s1, dt, v_pcc, e_m, e_g):
    """One DFIG step. v*: terminal voltages (V); is*: stator current into the machine (A); jg*: current into
    the GSC (A); c0, s0 = cos/sin(w0 t), c1, s1 = cos/sin(w0 (t + dt)) of the nominal angle (w0 = 2 pi f0); v_pcc:
    |V_pcc| (pu, DFT). Writes the machine EMF (e_m, V) and GSC EMF (e_g, V) for t + dt. The subsystems in the order
    they act (docs/emt.md)."""
    vsr, vsi, isr, isi, jgr, jgi, irr, iri, vmag = _measure(tp, ts, va, vb, vc, isa, isb, isc, jga, jgb, jgc,
                                                            c0, s0)
    vpd, vpq, wp = _pll(tp, ts, vsr, vsi, vmag, dt)
    psis = _stator_flux_estimate(ts, vmag, wp, dt)
    wr = ts[S_WR]
    qe = _terminal_power(ts, tacc, vsr, vsi, isr, isi, jgr, jgi)
    _crowbar(tp, ts, irr, iri, vmag, dt)
    vdc = ts[S_VDC]
    irq_ref = _rsc_torque_reference(tp, ts, vsr, vsi, isr, isi, vmag, psis, wr, dt)
    ird_ref = _rsc_reactive_reference(tp, ts, tin, vmag, qe, psis, v_pcc, dt)
    ird_ref, irq_ref = _rotor_current_limit(tp, ird_ref, irq_ref)
    ir_sd, ir_sq, ffd, ffq = _rsc_feedforward(tp, ts, irr, iri, wp, wr, psis)
    if ts[S_CB] > 0.5:
        vrr, vri = _rsc_crowbar_voltage(tp, ts, irr, iri, ffd, ffq)
    else:
        vrr, vri = _rsc_current_pi(tp, ts, ird_ref, irq_ref, ir_sd, ir_sq, ffd, ffq, vdc, dt)
    ts[S_VRD] = vrr
    ts[S_VRQ] = vri
    # power into the rotor drawn from the DC link; none in crowbar: the RSC is blocked and the crowbar resistor, not
    # the DC link, takes the rotor's power
    p_rotor = 0.0 if ts[S_CB] > 0.5 else vrr * irr + vri * iri
    jd_ref, jq_ref = _gsc_current_reference(tp, ts, vpd, vmag, vdc, p_rotor, dt)
    egd, egq, p_gsc = _gsc_current_control(tp, ts, jgr, jgi, jd_ref, jq_ref, vpd, vpq, wp, vdc, dt)
    _dc_link(tp, ts, vdc, p_rotor, p_gsc, dt)
    beta = _pitch_servo(tp, ts, tin, dt)
    wt = ts[S_WT]
    tm = _aero_torque(tp, tin[I_WIND], wt, beta)
    _drive_train(tp, ts, tm, irr, iri, isr, isi, wt, wr, dt)
    npsr, npsi = _rotor_flux_step(tp, ts, vrr, vri, irr, iri, wr, dt)
    _machine_emf(tp, ts, vrr, vri, npsr, npsi, c1, s1, e_m)
    cn, sn = _pll_angle_step(tp, ts, wp, dt)
    _gsc_emf(tp, ts, egd, egq, cn, sn, c1, s1, e_g)


@njit(cache=True)
def _network_solve(x, rhs, Minv, sp_ptr, sp_col, sp_val, n, N, half, t, w0, g_m, g_node, g_coef, g_K, g_u,
                   g_j, g_e, vs_a, vs_amp, vs_phase, inj_node, inj_val, pt_node, pt_h, ih, u):
    """One (half) step of the nodal solution: builds rhs, solves, updates group states.
    half = 0: trapezoidal; 1: backward-Euler half step (critical damping adjustment)."""
    for i in range(n):
        rhs[i] = 0.0
    G = g_m.shape[0]
    sa = 1 if half == 0 else 3
    sb = 2 if half == 0 else 4
    for g in range(G):
        m = g_m[g]
        for r in range(m):
            h = 0.0
            for c in range(m):
                h += g_K[g, sa, r, c] * g_u[g, c] + g_K[g, sb, r, c] * g_j[g, c]
            ih[r] = h
        for r in range(m):
            val = -ih[r]
            for c in range(m):
                val += g_K[g, 0, r, c] * g_e[g, c]
            for q in range(4):
                nd = g_node[g, r, q]
                if nd < 0:
                    break
                rhs[nd] += g_coef[g, r, q] * val
        # stash history for the post-update
        for r in range(m):
            g_j[g, r] = ih[r]   # temporarily holds Ih
    for k in range(inj_node.shape[0]):
        for p in range(3):
            rhs[inj_node[k, p]] += inj_val[k, p]
    for pp in range(pt_node.shape[0]):
        for p in range(3):
            rhs[pt_node[pp, p]] -= pt_h[pp, p]
    for r in range(vs_a.shape[0]):
        rhs[N + r] = vs_amp[r] * math.cos(w0 * t + vs_phase[r])
    if sp_ptr.shape[0] > 0:
        # sparse inverse (decoupled sub-networks, e.g. one turbine per boundary bus)
        for i in range(n):
            s = 0.0
            for q in range(sp_ptr[i], sp_ptr[i + 1]):
                s += sp_val[q] * rhs[sp_col[q]]
            x[i] = s
    else:
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += Minv[i, j] * rhs[j]
            x[i] = s
    for g in range(G):
        m = g_m[g]
        for r in range(m):
            s = 0.0
            for q in range(4):
                nd = g_node[g, r, q]
                if nd < 0:
                    break
                s += g_coef[g, r, q] * x[nd]
            u[r] = s - g_e[g, r]
        for r in range(m):
            s = g_j[g, r]
            for c in range(m):
                s += g_K[g, 0, r, c] * u[c]
            ih[r] = s
        for r in range(m):
            g_u[g, r] = u[r]
            g_j[g, r] = ih[r]


@njit(cache=True)
def advance(n_steps, k0, cda_first, ramp_k, ramp_n, out_v, out_i, out_t, dt, w0, N, Minv, sp_ptr, sp_col,
            sp_val, x, rhs,
            g_m, g_node, g_coef, g_K, g_u, g_j, g_e,
            sw_kind, sw_a, sw_b, sw_g, sw_row, sw_closed, sw_pending, sw_iprev,
            vs_a, vs_amp, vs_phase,
            inj_node, inj_ph0, inj_ph1, inj_val,
            ge_group, ge_ph0, ge_ph1,
            pt_node, pt_inj, pt_thev, pt_b0, pt_b0s, pt_a, pt_b, pt_vh, pt_ih, pt_hs, pt_h,
            mt_node, dft_buf, dft_pos, dft_sum, dft_ph, nwin, frac,
            tb_p, tb_s, tb_in, tb_acc, tb_grp, tb_node, tb_meter):
    """Advance up to n_steps steps. Returns the number of steps done, negated when it stopped (after that
    step) because a pending switch opening reached its current zero (the caller changes topology, resumes
    with CDA)."""
    n = Minv.shape[0]
    P = pt_node.shape[0]
    NM = mt_node.shape[0]
    NSIG = 2 * P + NM
    sig = np.zeros((NSIG, 3))
    B = nwin + 2
    e_m = np.zeros(3)
    e_g = np.zeros(3)
    ihw = np.zeros(3)
    uw = np.zeros(3)
    cd, sd = math.cos(w0 * dt), math.sin(w0 * dt)
    C120, S120 = -0.5, SQ3 / 2.0
    cph = np.array([1.0, C120, C120])       # cos(2 pi p / 3)
    sph = np.array([0.0, S120, -S120])      # sin(2 pi p / 3)
    for s in range(n_steps):
        k = k0 + s
        nsub = 2 if (cda_first and s == 0) else 1
        for sub in range(nsub):
            if nsub == 2:
                t = (k + 0.5 * (sub + 1)) * dt
                half = 1
            else:
                t = (k + 1) * dt
                half = 0
            fr = (ramp_k + s + 1.0) / ramp_n
            if fr > 1.0:
                fr = 1.0
            wt = w0 * t
            cwt, swt = math.cos(wt), math.sin(wt)
            for q in range(inj_node.shape[0]):
                Ire = inj_ph0[q].real + fr * (inj_ph1[q].real - inj_ph0[q].real)
                Iim = inj_ph0[q].imag + fr * (inj_ph1[q].imag - inj_ph0[q].imag)
                for p in range(3):
                    ca_ = cwt * cph[p] + swt * sph[p]        # cos(wt - 2 pi p/3)
                    sa_ = swt * cph[p] - cwt * sph[p]        # sin(wt - 2 pi p/3)
                    inj_val[q, p] = SQ2 * (Ire * ca_ - Iim * sa_)
            for q in range(ge_group.shape[0]):
                Ere = ge_ph0[q].real + fr * (ge_ph1[q].real - ge_ph0[q].real)
                Eim = ge_ph0[q].imag + fr * (ge_ph1[q].imag - ge_ph0[q].imag)
                for p in range(3):
                    ca_ = cwt * cph[p] + swt * sph[p]
                    sa_ = swt * cph[p] - cwt * sph[p]
                    g_e[ge_group[q], p] = SQ2 * (Ere * ca_ - Eim * sa_)
            _network_solve(x, rhs, Minv, sp_ptr, sp_col, sp_val, n, N, half, t, w0, g_m, g_node, g_coef, g_K,
                           g_u, g_j, g_e,
                           vs_a, vs_amp, vs_phase, inj_node, inj_val, pt_node, pt_h, ihw, uw)
        t = (k + 1) * dt
        out_t[s] = t
        # --- boundary ports: FDNE recursion (N-port, S parallel sections per port row, each with its own
        # denominator and current history; a direct-form model is one section), boundary current i_b
        S = pt_a.shape[1]
        order = pt_a.shape[2]
        for pp in range(P):
            for p in range(3):
                v = x[pt_node[pp, p]]
                ifd = pt_h[pp, p]
                for q2 in range(P):
                    ifd += pt_b0[pp, q2] * x[pt_node[q2, p]]
                ib = ifd
                q = pt_inj[pp]
                if q >= 0:
                    ib -= inj_val[q, p]
                gq = pt_thev[pp]
                if gq >= 0:
                    ib += g_j[gq, p]
                for i in range(order - 1, 0, -1):
                    pt_vh[pp, p, i] = pt_vh[pp, p, i - 1]
                if order > 0:
                    pt_vh[pp, p, 0] = v
                for s_ in range(S):
                    i_s = pt_hs[pp, s_, p]
                    for q2 in range(P):
                        i_s += pt_b0s[pp, s_, q2] * x[pt_node[q2, p]]
                    for i in range(order - 1, 0, -1):
                        pt_ih[pp, s_, p, i] = pt_ih[pp, s_, p, i - 1]
                    if order > 0:
                        pt_ih[pp, s_, p, 0] = i_s
                out_v[pp, s, p] = v
                out_i[pp, s, p] = ib
                sig[pp, p] = v
                sig[P + pp, p] = ib
        for pp in range(P):
            for p in range(3):
                tot = 0.0
                for s_ in range(S):
                    h = 0.0
                    for i in range(order):
                        h -= pt_a[pp, s_, i] * pt_ih[pp, s_, p, i]
                    for q2 in range(P):
                        for i in range(order):
                            h += pt_b[pp, s_, q2, i] * pt_vh[q2, p, i]
                    pt_hs[pp, s_, p] = h
                    tot += h
                pt_h[pp, p] = tot
        for mm in range(NM):
            for p in range(3):
                sig[2 * P + mm, p] = x[mt_node[mm, p]]
        # --- one-cycle DFT (trapezoid over exactly one nominal period, fractional end interpolated)
        cw, sw = cwt, swt            # the last (half) step ended at t = (k + 1) dt
        pos = (dft_pos[0] + 1) % B
        dft_pos[0] = pos
        for z in range(NSIG):
            dft_ph[z] = dft_push(dft_buf, dft_sum, z, pos, sig[z, 0], sig[z, 1], sig[z, 2], cw, sw, nwin, frac)
        # --- switches: currents, pending openings at current zero
        stop = False
        for w in range(sw_kind.shape[0]):
            a, b = sw_a[w], sw_b[w]
            va = x[a] if a >= 0 else 0.0
            vb = x[b] if b >= 0 else 0.0
            if sw_kind[w] == 0:
                i_sw = sw_g[w] * (va - vb)
            else:
                i_sw = x[sw_row[w]] if sw_closed[w] else 0.0
            if sw_pending[w] == 1 and sw_closed[w]:
                if i_sw == 0.0 or (i_sw > 0.0) != (sw_iprev[w] > 0.0):
                    sw_pending[w] = 2   # caller opens it now
                    stop = True
            sw_iprev[w] = i_sw
        # --- turbines
        for tt in range(tb_p.shape[0]):
            nd = tb_node[tt]
            gm, gg = tb_grp[tt, 0], tb_grp[tt, 1]
            mi = tb_meter[tt]
            vp = abs(dft_ph[2 * P + mi]) * tb_p[tt, P_VPINV] if mi >= 0 else 1.0
            _turbine_step(tb_p[tt], tb_s[tt], tb_in[tt], tb_acc[tt], x[nd[0]], x[nd[1]], x[nd[2]],
                          g_j[gm, 0], g_j[gm, 1], g_j[gm, 2], g_j[gg, 0], g_j[gg, 1], g_j[gg, 2],
                          cw, sw, cw * cd - sw * sd, sw * cd + cw * sd, dt, vp, e_m, e_g)
            for p in range(3):
                g_e[gm, p] = e_m[p]
                g_e[gg, p] = e_g[p]
        if stop:
            return -(s + 1)
    return n_steps
