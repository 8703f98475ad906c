"""Aggregated DFIG wind turbine (paper Tables 1-2), interfaced to the EMT network.

Machine: dq induction-machine model with the rotor flux as state, connected to the network as a
voltage-behind-reactance branch: v_s = R'' i_s + L'' di_s/dt + e''(psi_r, v_r, w_r), R'' = Rs + (Lm/Lr)^2 Rr,
L'' = Ls - Lm^2/Lr (motor convention). e'' is predicted one step ahead by the kernel.
Converters (average models): RSC = ideal rotor voltage source (limited by the DC voltage); GSC = voltage
source behind the filter reactance (a second R-L-EMF branch). DC link with chopper, crowbar on rotor
overcurrent. Controls: stator-flux-oriented RSC (torque from the MPPT tracking characteristic, Q or V),
GSC DC-voltage control with unity reactive current, SRF-PLL. Two-mass drive train (GE 1.5 MW data), Cp eq. 3,
first-order pitch servo with rate and angle limits. Per unit on the aggregated machine base
(n_units x 2.2 MVA, 0.69 kV); time in s.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq, fsolve, minimize_scalar

from . import kernel as K
from .aero import CP_COEFFS


DEFAULTS = {
    "n_units": 100,            # aggregated units (2 MW, 2.2 MVA each)
    "unit_mw": 2.0, "unit_mva": 2.2, "v_kv": 0.69,
    "rs_pu": 0.00462, "xls_pu": 0.102, "xm_pu": 4.348, "rr_pu": 0.006, "xlr_pu": 0.08596,
    # drive train, GE 1.5 MW (Clark, Miller, Sanchez-Gasca, "Modeling of GE Wind Turbine-Generators for Grid
    # Studies" v4.5, 2010; PSS/E WT3T1: H 4.94 s, Htfrac 0.875, Freq1 1.8 Hz, Dshaft 1.5 pu): H_t 4.33 s, H_g 0.62 s,
    # K from the 1.8 Hz shaft mode: K = (2 pi 1.8)^2 2 H_t H_g / (w_b (H_t + H_g)) = 0.368 pu/el. rad.
    # (Paper Table 2's 1.5 MWs/MVA is listed with the generator data; read as the whole drive train it would be
    # 3.3x below GE's 4.94 s and NREL 5 MW's 4.9 s on this base: see docs/emt.md.)
    "h_gen_s": 0.62, "h_turb_s": 4.33,
    "k_shaft_pu_per_rad": 0.368, "d_shaft_pu": 1.5,
    # power limit of the torque control, x the turbine rating: the 2.2 MVA generator of a 2.0 MW turbine (paper
    # Table 1) delivers 1.1 pu; GE v4.5 torque control Pmax = 1.12 pu. The MPPT law P = k_opt w^3 (= rating at
    # rated speed) continues above rated speed up to this limit (reached at 1.2 x 1.1^(1/3) = 1.239 pu)
    "p_max_over_rated": 1.1,
    "v_rated_mps": 12.0, "v_cut_in_mps": 6.0, "v_cut_out_mps": 25.0, "w_rated_pu": 1.2,
    "pitch_rate_deg_s": 10.0, "pitch_tau_s": 0.3, "pitch_min_deg": 0.0, "pitch_max_deg": 45.0,
    "pll_kp": 0.353, "pll_ki": 23.6,
    "rsc_kp": 0.3, "rsc_ki": 22.0, "ir_max_pu": 1.2, "vr_max_per_vdc": 0.6, "torque_ki": 10.0,
    "q_mode": "q", "q_ref_mvar": 0.0, "v_ref_pu": 1.0, "q_ki": 5.0, "v_kp": 2.0, "v_ki": 20.0,
    "xf_pu": 0.15, "rf_pu": 0.0015, "gsc_kp": 0.32, "gsc_ki": 32.0, "ig_max_pu": 0.5, "eg_max_per_vdc": 1.3,
    "gsc_iq_ref_pu": 0.0, "gsc_frt_k": 2.0,     # GSC reactive current: set point; FRT k (0.9 - V) below 0.9 pu
    "dc_kp": 1.58, "dc_ki": 106.0, "tau_dc_s": 0.012,
    "crowbar_i_on_pu": 2.0, "crowbar_r_pu": 0.1, "crowbar_min_s": 0.06, "crowbar_v_release_pu": 0.85,
    "crowbar_i_off_pu": 1.8,
    "chopper_v_on_pu": 1.15, "chopper_k_pu": 2.0,
}


def cp(lam: float, beta_deg: float) -> float:
    """Power coefficient, paper eq. 3."""
    return float(K.cp_coefficient(lam, beta_deg, *CP_COEFFS))


def cp_optimum(beta_deg: float = 0.0) -> tuple[float, float]:
    """(lambda_opt, Cp_max) of eq. 3 at pitch beta."""
    r = minimize_scalar(lambda l: -cp(l, beta_deg), bounds=(2.0, 14.0), method="bounded",
                        options={"xatol": 1e-8})
    return float(r.x), float(-r.fun)


class DfigTurbine:
    """One aggregated DFIG turbine. `cfg` keys: see DEFAULTS (unknown keys raise)."""

    def __init__(self, name: str, cfg: dict, bus_lv: str, pcc_bus: str, pcc_kv: float, f0_hz: float = 60.0):
        unknown = set(cfg) - set(DEFAULTS) - {"wind_mps", "pitch_deg"}
        if unknown:
            raise ValueError(f"turbine {name}: unknown keys {sorted(unknown)}; allowed {sorted(DEFAULTS)}")
        self.name = name
        self.cfg = {**DEFAULTS, **cfg}
        c = self.cfg
        if c["q_mode"] not in ("q", "v"):
            raise ValueError(f"turbine {name}: q_mode={c['q_mode']!r}; allowed 'q', 'v'")
        self.bus_lv, self.pcc_bus, self.pcc_kv = bus_lv, pcc_bus, pcc_kv
        self.wb = 2 * math.pi * f0_hz
        self.s_va = c["n_units"] * c["unit_mva"] * 1e6
        self.p_rated_mw = c["n_units"] * c["unit_mw"]
        self.v_ll = c["v_kv"] * 1e3
        self.zb = self.v_ll ** 2 / self.s_va
        self.vb_rms = self.v_ll / math.sqrt(3)
        self.ib_rms = self.s_va / (math.sqrt(3) * self.v_ll)
        self.lm = c["xm_pu"]
        self.ls = c["xm_pu"] + c["xls_pu"]
        self.lr = c["xm_pu"] + c["xlr_pu"]
        self.rs, self.rr = c["rs_pu"], c["rr_pu"]
        self.r_eq = self.rs + (self.lm / self.lr) ** 2 * self.rr
        self.l_eq = self.ls - self.lm ** 2 / self.lr
        self.lam_opt, self.cp_max = cp_optimum(0.0)
        self.p_rated_pu = self.p_rated_mw * 1e6 / self.s_va
        self.k_opt = self.p_rated_pu / c["w_rated_pu"] ** 3
        if not 1.0 <= c["p_max_over_rated"] <= 1.5:
            raise ValueError(f"turbine {name}: p_max_over_rated={c['p_max_over_rated']!r}; allowed [1.0, 1.5] "
                             f"(1.1: the 2.2 MVA generator of the 2 MW turbine)")
        self.p_max_pu = c["p_max_over_rated"] * self.p_rated_pu
        self.g_machine = self.g_gsc = -1

    # ------------------------------------------------------------------ network
    def attach(self, net) -> None:
        """Add the stator (R''-L''-EMF) and GSC filter (R-L-EMF) branches at bus_lv."""
        zb, wb = self.zb, self.wb
        self.g_machine = net.add_rl_emf3(self.bus_lv, self.r_eq * zb, self.l_eq * zb / wb, name=f"{self.name}.stator")
        c = self.cfg
        self.g_gsc = net.add_rl_emf3(self.bus_lv, c["rf_pu"] * zb, c["xf_pu"] * zb / wb, name=f"{self.name}.gsc")

    def params_array(self) -> np.ndarray:
        c = self.cfg
        p = np.zeros(K.N_TP)
        p[K.P_LM], p[K.P_LR], p[K.P_LS], p[K.P_RR] = self.lm, self.lr, self.ls, self.rr
        p[K.P_SIGLR] = self.lr - self.lm ** 2 / self.ls
        p[K.P_WB] = self.wb
        p[K.P_VBPK] = math.sqrt(2) * self.vb_rms
        p[K.P_IBPK] = math.sqrt(2) * self.ib_rms
        p[K.P_HT], p[K.P_HG] = c["h_turb_s"], c["h_gen_s"]
        p[K.P_KSH], p[K.P_DSH] = c["k_shaft_pu_per_rad"], c["d_shaft_pu"]
        p[K.P_KOPT], p[K.P_PMAX] = self.k_opt, self.p_max_pu
        p[K.P_LOPT], p[K.P_CPMAX], p[K.P_VRATED] = self.lam_opt, self.cp_max, c["v_rated_mps"]
        p[K.P_PRATED], p[K.P_WTRATED] = self.p_rated_pu, c["w_rated_pu"]
        p[K.P_TAUP], p[K.P_RATEP] = c["pitch_tau_s"], c["pitch_rate_deg_s"]
        p[K.P_BMIN], p[K.P_BMAX] = c["pitch_min_deg"], c["pitch_max_deg"]
        p[K.P_PLLKP], p[K.P_PLLKI] = c["pll_kp"], c["pll_ki"]
        p[K.P_KPR], p[K.P_KIR], p[K.P_IRMAX], p[K.P_VRMAX] = c["rsc_kp"], c["rsc_ki"], c["ir_max_pu"], c["vr_max_per_vdc"]
        p[K.P_QMODE] = 1.0 if c["q_mode"] == "v" else 0.0
        p[K.P_KIQ], p[K.P_KPV], p[K.P_KIV] = c["q_ki"], c["v_kp"], c["v_ki"]
        p[K.P_XF], p[K.P_RF], p[K.P_KPG], p[K.P_KIG] = c["xf_pu"], c["rf_pu"], c["gsc_kp"], c["gsc_ki"]
        p[K.P_IGMAX], p[K.P_EGMAX] = c["ig_max_pu"], c["eg_max_per_vdc"]
        p[K.P_KPDC], p[K.P_KIDC], p[K.P_TAUDC], p[K.P_VDCREF] = c["dc_kp"], c["dc_ki"], c["tau_dc_s"], 1.0
        p[K.P_CBION], p[K.P_CBR], p[K.P_CBTMIN], p[K.P_CBVREL] = (c["crowbar_i_on_pu"], c["crowbar_r_pu"],
                                                                  c["crowbar_min_s"], c["crowbar_v_release_pu"])
        p[K.P_CHVON], p[K.P_CHK] = c["chopper_v_on_pu"], c["chopper_k_pu"]
        p[K.P_CBIOFF] = c["crowbar_i_off_pu"]
        p[K.P_C1:K.P_C6 + 1] = CP_COEFFS   # eq. 3's coefficients, written once (hil/emt/aero.py)
        p[K.P_VPINV] = 0.0
        p[K.P_IGQREF], p[K.P_FRTK] = c["gsc_iq_ref_pu"], c["gsc_frt_k"]
        p[K.P_KIT], p[K.P_RS] = c["torque_ki"], self.rs
        return p

    # --------------------------------------------------------------- aero, MPPT
    def p_aero_pu(self, w_t_pu: float, wind_mps: float, pitch_deg: float) -> float:
        """Aerodynamic power (pu machine base) at turbine speed w_t (pu of synchronous, after the gearbox)."""
        c = self.cfg
        if wind_mps <= 0.1:
            return 0.0
        lam = self.lam_opt * (w_t_pu / c["w_rated_pu"]) * (c["v_rated_mps"] / wind_mps)
        return self.p_rated_pu * cp(lam, pitch_deg) / self.cp_max * (wind_mps / c["v_rated_mps"]) ** 3

    def p_ref_pu(self, w_pu: float) -> float:
        """MPPT tracking characteristic P = k_opt w^3 (the rating at rated speed), limited to p_max_over_rated x
        the rating (overspeed lets the converter absorb up to 10 % more power)."""
        return min(self.k_opt * w_pu ** 3, self.p_max_pu)

    def equilibrium_speed(self, wind_mps: float, pitch_deg: float) -> float:
        """Stable speed where P_aero = P_ref (largest crossing); rated speed if none (would overspeed), and rated
        speed when the pitch is trimmed for it (P_aero(rated) = rating: the point a pitch controller holds)."""
        f = lambda w: self.p_aero_pu(w, wind_mps, pitch_deg) - self.p_ref_pu(w)
        if pitch_deg > 0 and abs(f(self.cfg["w_rated_pu"])) < 1e-6 * self.p_rated_pu:
            return self.cfg["w_rated_pu"]
        ws = np.linspace(0.3, 2.0, 341)
        fs = np.array([f(w) for w in ws])
        idx = np.nonzero((fs[:-1] > 0) & (fs[1:] <= 0))[0]
        if len(idx) == 0:
            return self.cfg["w_rated_pu"]
        i = idx[-1]
        return float(brentq(f, ws[i], ws[i + 1], xtol=1e-12))

    # ------------------------------------------------------------ steady state
    def steady_state(self, vs: complex, wind_mps: float, pitch_deg: float, q_ref_pu: float = 0.0):
        """Machine/converter steady state at terminal voltage vs (pu, nominal frame = phase-a phasor / V_base).
        Returns (state array, is_pu, jg_pu, e_machine_pu, e_gsc_pu); currents into the machine / GSC."""
        c = self.cfg
        wr = self.equilibrium_speed(wind_mps, pitch_deg)
        te = self.p_ref_pu(wr) / wr
        lm, ls, lr, rs, rr = self.lm, self.ls, self.lr, self.rs, self.rr

        def mach(isv):
            psis = (vs - rs * isv) / 1j
            ir = (psis - ls * isv) / lm
            return psis, ir

        def eqs(z):
            isv = complex(z[0], z[1])
            psis, ir = mach(isv)
            te_g = -lm * (ir.conjugate() * isv).imag
            qs = -(vs * isv.conjugate()).imag
            return [te_g - te, qs - (q_ref_pu - q_gsc)]

        iq_g = c["gsc_iq_ref_pu"]
        q_gsc = abs(vs) * iq_g                 # GSC reactive power delivered at its current set point
        guess = -(te * wr / vs).conjugate()
        z, _, ier, msg = fsolve(eqs, [guess.real, guess.imag], xtol=1e-12, full_output=True)
        if max(abs(r) for r in eqs(z)) > 1e-8:
            raise RuntimeError(f"turbine {self.name}: machine steady state not found ({msg})")
        isv = complex(z[0], z[1])
        psis, ir = mach(isv)
        psir = lm * isv + lr * ir
        vr = rr * ir + 1j * (1.0 - wr) * psir
        p_rotor = (vr * ir.conjugate()).real
        vm = abs(vs)
        rf, xf = c["rf_pu"], c["xf_pu"]
        pr = p_rotor + rf * iq_g ** 2
        alpha = (vm - math.sqrt(max(vm * vm - 4 * rf * pr, 0.0))) / (2 * rf) if rf > 0 else p_rotor / vm
        u = vs / vm
        jg = (alpha + 1j * iq_g) * u           # current into the GSC (delivered q current = iq_g, capacitive)
        eg = vs - (rf + 1j * xf) * jg
        em = (lm / lr) * (vr - rr / lr * psir + 1j * wr * psir)
        s = np.zeros(K.N_TS)
        s[K.S_PSIRD], s[K.S_PSIRQ] = psir.real, psir.imag
        s[K.S_WR] = s[K.S_WT] = wr
        s[K.S_TW] = te / c["k_shaft_pu_per_rad"]
        s[K.S_BETA] = pitch_deg
        thp = math.atan2(vs.imag, vs.real)
        s[K.S_THPLL], s[K.S_WPLL], s[K.S_XPLL] = thp, 1.0, 0.0
        s[K.S_CTHP], s[K.S_STHP] = math.cos(thp), math.sin(thp)
        rotp = np.exp(-1j * thp)
        ir_s = 1j * ir * rotp
        vr_s = 1j * vr * rotp
        siglr = lr - lm ** 2 / ls
        psis_m = vm
        wslip = 1.0 - wr
        ffd = -wslip * siglr * ir_s.imag
        ffq = wslip * (siglr * ir_s.real + lm / ls * psis_m)
        s[K.S_XRD] = vr_s.real - ffd
        s[K.S_XRQ] = vr_s.imag - ffq
        s[K.S_XQ] = ir_s.real - (psis_m / lm + ls * q_ref_pu / (lm * max(vm, 0.2)))
        s[K.S_XT] = ir_s.imag - te * ls / (lm * psis_m)
        s[K.S_VDC] = 1.0
        jgp = jg * rotp
        s[K.S_XDC] = -jgp.real + p_rotor / max(vm, 0.2)
        s[K.S_PSIS] = psis_m
        s[K.S_VRD], s[K.S_VRQ] = vr.real, vr.imag
        egp = eg * rotp
        s[K.S_EGD], s[K.S_EGQ] = egp.real, egp.imag
        s[K.S_TE] = s[K.S_TM] = s[K.S_TSH] = te
        s[K.S_VS] = vm
        s[K.S_QREF] = q_ref_pu
        return s, isv, jg, em, eg
