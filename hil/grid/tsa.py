"""Phasor-domain transient-stability engine (co-simulation API).

A `Network` is a bus admittance matrix (system pu) with bus ids, built from a case or given directly (e.g. a
Kron-reduced matrix). Machines (`MachineSpec`) and loads (`LoadSpec`) attach to buses. `TransientSimulator`
initialises all dynamic states from an operating point (bus voltages and machine complex powers), then integrates the
DAE with the implicit trapezoidal rule and a simultaneous Newton network solve (kernels in `kernels.py`).

Co-simulation: `advance(dt_s=..., injections={bus: complex_current_pu})` holds the external currents constant over the
interval and returns bus voltage phasors and machine states.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import fsolve

from . import governors as G
from . import kernels as K
from .case import Case, load_case
from .powerflow import PowerFlowResult, build_ybus, solve_powerflow

MODEL_ORDER = {"classical": 2, "gencls": 2, "two_axis": 4, "genrou4": 4, "genrou": 6, "sixth_order": 6}


class Network:
    """Bus admittance network in system pu. `y_pu` excludes loads and machines (they are attached separately)."""

    def __init__(self, y_pu, bus_ids, base_mva: float = 100.0, f_hz: float = 60.0, branches=None):
        self.y_pu = np.array(y_pu, dtype=complex)
        self.bus_ids = list(bus_ids)
        self.index = {b: i for i, b in enumerate(self.bus_ids)}
        self.base_mva = float(base_mva)
        self.f_hz = float(f_hz)
        self.branches = branches or []   # list of (from_id, to_id, 2x2 admittance stamp) for trips

    @classmethod
    def from_case(cls, case: Case) -> "Network":
        Y = build_ybus(case, sparse=False)
        stamps = []
        for br in case.branches:
            if not br.in_service:
                continue
            ys = 1.0 / complex(br.r_pu, br.x_pu)
            tap = br.ratio * np.exp(1j * np.deg2rad(br.shift_deg))
            bc = 1j * br.b_pu / 2.0
            st = np.array([[(ys + bc) / (tap * np.conj(tap)), -ys / np.conj(tap)], [-ys / tap, ys + bc]])
            stamps.append((br.from_bus, br.to_bus, st))
        return cls(Y, case.bus_ids(), case.base_mva, case.f_hz, stamps)

    def trip_branch(self, from_bus, to_bus, circuit: int = 1):
        """Remove the `circuit`-th in-service branch between the buses (either orientation)."""
        n = 0
        for k, (f, t, st) in enumerate(self.branches):
            if {f, t} == {from_bus, to_bus}:
                n += 1
                if n == circuit:
                    i, j = self.index[f], self.index[t]
                    self.y_pu[np.ix_([i, j], [i, j])] -= st
                    del self.branches[k]
                    return
        raise KeyError(f"no in-service branch {from_bus}-{to_bus} circuit {circuit}")


@dataclass
class MachineSpec:
    """A synchronous machine at `bus`: machine dict (model, *_pu on mbase_mva, *_s), optional exciter, governor, PSS."""
    name: str
    bus: int
    machine: dict
    exciter: dict | None = None
    governor: dict | None = None
    pss: dict | None = None


@dataclass
class LoadSpec:
    """ZIP load (positive = consumption; a wind farm is a negative load). Fractions (Z, I, P) for P and Q."""
    bus: int
    p_mw: float
    q_mvar: float
    zip_p: tuple = (1.0, 0.0, 0.0)
    zip_q: tuple = (1.0, 0.0, 0.0)


@dataclass
class Snapshot:
    """State after `advance`: bus voltage phasors (complex pu, order of bus_ids) and machine states
    (rows = machines, columns = kernels.STATE_NAMES). Arrays are copies."""
    t_s: float
    bus_ids: list
    v_bus_pu: np.ndarray
    machine_names: list
    x: np.ndarray

    def voltage(self, bus) -> complex:
        return complex(self.v_bus_pu[self.bus_ids.index(bus)])

    def machine(self, name) -> dict:
        row = self.x[self.machine_names.index(name)]
        return {s: float(v) for s, v in zip(K.STATE_NAMES, row)}


@dataclass
class Trajectory:
    """Recorded run: time, bus voltage phasors (rows = time), machine states (time x machine x slot)."""
    t_s: np.ndarray
    bus_ids: list
    v_bus: np.ndarray
    machine_names: list
    x: np.ndarray

    def state(self, name: str, slot: str) -> np.ndarray:
        return self.x[:, self.machine_names.index(name), K.STATE_NAMES.index(slot)]

    def vm(self, bus) -> np.ndarray:
        return np.abs(self.v_bus[:, self.bus_ids.index(bus)])

    def to_csv(self, path: str):
        cols = ["t_s"]
        data = [self.t_s]
        for j, b in enumerate(self.bus_ids):
            cols += [f"bus{b}_vm_pu", f"bus{b}_va_deg"]
            data += [np.abs(self.v_bus[:, j]), np.rad2deg(np.angle(self.v_bus[:, j]))]
        for m, nm in enumerate(self.machine_names):
            for s in ("delta_rad", "omega_pu", "efd_pu"):
                cols.append(f"{nm}_{s}")
                data.append(self.x[:, m, K.STATE_NAMES.index(s)])
        np.savetxt(path, np.column_stack(data), delimiter=",", header=",".join(cols), comments="")


def _p(d: dict, key: str, default=None):
    if d is None:
        return default
    v = d.get(key, default)
    if v is None:
        raise ValueError(f"missing parameter {key!r} in {d}")
    return float(v)


class TransientSimulator:
    """Phasor TSA engine. Build with `from_case(case)` or directly from a `Network` and an operating point.

    v0: bus voltages (complex pu, network order); s_gen_pu: machine complex powers (system pu), machine order.
    excitation: "case" (exciters as given) or "manual" (constant field voltage); pss: "case", "on" or "off";
    governor: "case" (governors as given) or "off" (constant mechanical power).
    load_model: None (as given), "z" (all loads constant impedance).
    """

    def __init__(self, network: Network, machines: list, loads: list, v0, s_gen_pu, dt_s: float = 0.001,
                 excitation: str = "case", pss: str = "case", load_model: str | None = None, vbrk_pu: float = 0.7,
                 tol: float = 1e-8, max_iter: int = 12, governor: str = "case"):
        if governor not in ("case", "off"):
            raise ValueError(f"governor {governor!r}: use 'case' or 'off'")
        if excitation not in ("case", "manual"):
            raise ValueError(f"excitation {excitation!r}: use 'case' or 'manual'")
        if pss not in ("case", "on", "off"):
            raise ValueError(f"pss {pss!r}: use 'case', 'on' or 'off'")
        self.net = network
        self.machines = list(machines)
        self.loads = list(loads)
        self.dt_s = float(dt_s)
        self.t_s = 0.0
        self.tol = tol
        self.max_iter = max_iter
        self.vbrk = vbrk_pu
        self.ws = 2 * math.pi * network.f_hz
        nb = len(network.bus_ids)
        self.nb = nb
        v0 = np.asarray(v0, dtype=complex)
        self.v0 = v0.copy()
        base = network.base_mva
        # loads: Z part into Y, I and P parts into L
        self.y_load = np.zeros(nb, dtype=complex)
        lb, L = [], []
        for ld in self.loads:
            i = network.index[ld.bus]
            zp, zq = (ld.zip_p, ld.zip_q) if load_model is None else ((1, 0, 0), (1, 0, 0))
            p, q = ld.p_mw / base, ld.q_mvar / base
            vm = abs(v0[i])
            self.y_load[i] += complex(p * zp[0], -q * zq[0]) / vm ** 2
            if zp[1] or zq[1] or zp[2] or zq[2]:
                lb.append(i)
                L.append([p * zp[1], q * zq[1], p * zp[2], q * zq[2], vm])
        self.lbus = np.array(lb, dtype=np.int64)
        self.L = np.array(L, dtype=float).reshape(-1, 5)
        self.y_fault = np.zeros(nb, dtype=complex)
        self.iext = np.zeros((2, nb))
        self._build_params(np.asarray(s_gen_pu, dtype=complex), excitation, pss, governor)
        self._update_y()
        self.V = np.r_[v0.real, v0.imag]
        self.V_prev = self.V.copy()
        self.f = np.zeros_like(self.x)
        g = np.zeros(2 * nb)
        K.eval_all(self.x, self.V[:nb].copy(), self.V[nb:].copy(), self.P, self.mbus, self.ws, self.G, self.B,
                   self.lbus, self.L, self.vbrk, self.iext, self.f, g)
        self.init_mismatch_pu = float(np.max(np.abs(g)))
        self.init_max_derivative = float(np.max(np.abs(self.f[self.act]))) if self.act.size else 0.0
        n = self.act.size + 2 * nb
        self.J = np.zeros((n, n))
        self.piv = np.zeros(n, dtype=np.int64)
        self.jac_state = np.zeros(2, dtype=np.int64)
        self.jac_theta = np.zeros(1)
        self.dpos = np.array([int(np.where(self.act == k * K.NS + K.S_DELTA)[0][0]) for k in range(len(self.names))],
                             dtype=np.int64)
        self._jac_h = None
        self.newton_iterations = 0
        self.failed_steps = 0

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_case(cls, case: Case | str, pf: PowerFlowResult | None = None, wind: bool = True, **kw):
        """Build from a case (name, path or Case) and its power flow (solved here if not given)."""
        if not isinstance(case, Case):
            case = load_case(case, wind=wind)
        if pf is None:
            pf = solve_powerflow(case)
            if not pf.converged:
                raise RuntimeError(f"power flow of {case.name} did not converge")
        net = Network.from_case(case)
        machines, sgen = [], []
        gens = [g for g in case.generators if g.in_service]
        for g, p, q in zip(gens, pf.gen_p_mw, pf.gen_q_mvar):
            pss = g.pss if g.pss_in_service else (dict(g.pss, in_service=False) if g.pss else None)
            machines.append(MachineSpec(g.name, g.bus, g.machine, g.exciter, g.governor, pss))
            sgen.append(complex(p, q) / case.base_mva)
        loads = [LoadSpec(ld.bus, ld.p_mw, ld.q_mvar, ld.zip_p, ld.zip_q) for ld in case.loads]
        loads += [LoadSpec(w.bus, -w.p_mw, -w.q_mvar, w.zip, w.zip) for w in case.wind_farms]
        sim = cls(net, machines, loads, pf.v, sgen, **kw)
        sim.case = case
        sim.pf = pf
        return sim

    def _build_params(self, s_gen, excitation, pss_mode, governor="case"):
        nm = len(self.machines)
        base = self.net.base_mva
        P = np.zeros((nm, K.NPAR))
        x = np.zeros(nm * K.NS)
        act = []
        self.mbus = np.array([self.net.index[m.bus] for m in self.machines], dtype=np.int64)
        self.names = [m.name for m in self.machines]
        for k, ms in enumerate(self.machines):
            md = ms.machine
            model = md.get("model", "genrou")
            if model not in MODEL_ORDER:
                raise ValueError(f"machine {ms.name}: model {model!r} not one of {sorted(MODEL_ORDER)}")
            order = MODEL_ORDER[model]
            mbase = float(md.get("mbase_mva", base))
            row = P[k]
            row[K.P_MODEL] = order
            row[K.P_H] = _p(md, "h_s")
            row[K.P_D] = _p(md, "d_pu", 0.0)
            row[K.P_RA] = _p(md, "ra_pu", 0.0)
            row[K.P_MSCALE] = mbase / base
            xd1 = _p(md, "xd1_pu")
            if order == 2:
                row[[K.P_XD, K.P_XQ, K.P_XD1, K.P_XQ1, K.P_XD2, K.P_XQ2]] = xd1
                row[K.P_XL] = 0.0
            else:
                xd, xq = _p(md, "xd_pu"), _p(md, "xq_pu")
                tq01 = _p(md, "tq01_s", 0.0)
                xq1 = _p(md, "xq1_pu", xq) if tq01 > 0 else xq
                row[[K.P_XD, K.P_XQ, K.P_XD1, K.P_XQ1]] = xd, xq, xd1, xq1
                row[K.P_XL] = _p(md, "xl_pu", 0.0)
                row[K.P_TD01] = _p(md, "td01_s")
                row[K.P_TQ01] = tq01
                row[K.P_QAX] = 1.0 if tq01 > 0 else 0.0
                if order == 6:
                    row[K.P_XD2], row[K.P_XQ2] = _p(md, "xd2_pu"), _p(md, "xq2_pu")
                    row[K.P_TD02], row[K.P_TQ02] = _p(md, "td02_s"), _p(md, "tq02_s")
                    row[K.P_SATA] = _p(md, "sat_a", 0.0)
                    row[K.P_SATB] = _p(md, "sat_b", 0.0)
                    row[K.P_SATT1] = _p(md, "sat_psi_t1_pu", 0.8)
                else:
                    row[K.P_XD2], row[K.P_XQ2] = xd1, xq1
            o = k * K.NS
            act += [o + K.S_DELTA, o + K.S_OMEGA]
            if order >= 4:
                act.append(o + K.S_EQ1)
                if row[K.P_QAX]:
                    act.append(o + K.S_ED1)
            if order == 6:
                act += [o + K.S_PSI1D, o + K.S_PSI2Q]
            # machine steady state
            ib = self.mbus[k]
            vt = self.v0[ib]
            it = np.conj(s_gen[k] / vt) / row[K.P_MSCALE]
            xs, efd, te = self._init_machine(row, vt, it)
            x[o:o + 6] = xs
            row[K.P_TM0] = te
            row[K.P_EFD0] = efd
            x[o + K.S_EFD] = efd     # the recorded field voltage (a state only with ST1A's TA or DC1A; else kept by
            #                          kernels.store_field_voltage after each step)
            # exciter
            ex = ms.exciter if (excitation == "case" and order > 2) else None   # classical: E' is constant
            vm = abs(vt)
            if ex and ex.get("in_service", True):
                kind = ex.get("model", "st1a")
                row[K.P_KA] = _p(ex, "ka")
                row[K.P_TA] = _p(ex, "ta_s", 0.0)
                row[K.P_TB] = _p(ex, "tb_s", 0.0)
                row[K.P_TC] = _p(ex, "tc_s", 0.0)
                row[K.P_TR] = _p(ex, "tr_s", 0.0)
                row[K.P_EFMAX] = _p(ex, "efd_max_pu", 99.0)
                row[K.P_EFMIN] = _p(ex, "efd_min_pu", -99.0)
                x[o + K.S_VM] = vm
                if row[K.P_TR] > 0:
                    act.append(o + K.S_VM)
                if kind == "st1a":
                    row[K.P_EXC] = 1.0
                    u = efd / row[K.P_KA]
                    if row[K.P_TA] > 0:
                        x[o + K.S_EFD] = efd
                        act.append(o + K.S_EFD)
                elif kind == "dc1a":
                    row[K.P_EXC] = 2.0
                    for key, col in (("vr_max_pu", K.P_VRMAX), ("vr_min_pu", K.P_VRMIN)):
                        row[col] = _p(ex, key, 99.0 if "max" in key else -99.0)
                    row[K.P_KE] = _p(ex, "ke", 1.0)
                    row[K.P_TE] = _p(ex, "te_s")
                    row[K.P_KF] = _p(ex, "kf", 0.0)
                    row[K.P_TF] = _p(ex, "tf_s", 1.0)
                    row[K.P_SEA] = _p(ex, "se_a", 0.0)
                    row[K.P_SEB] = _p(ex, "se_b", 0.0)
                    if row[K.P_TA] <= 0:
                        raise ValueError(f"machine {ms.name}: dc1a needs ta_s > 0")
                    se = row[K.P_SEA] * math.exp(row[K.P_SEB] * abs(efd)) if row[K.P_SEA] > 0 else 0.0
                    vr = (row[K.P_KE] + se) * efd
                    x[o + K.S_EFD] = efd
                    x[o + K.S_VR] = vr
                    x[o + K.S_XRF] = efd
                    u = vr / row[K.P_KA]
                    act += [o + K.S_VR, o + K.S_EFD]
                    if row[K.P_KF] > 0:
                        act.append(o + K.S_XRF)
                else:
                    raise ValueError(f"machine {ms.name}: exciter model {kind!r} not one of st1a, dc1a")
                row[K.P_VREF] = vm + u
                if row[K.P_TB] > 0:
                    x[o + K.S_XLL] = u
                    act.append(o + K.S_XLL)
                if not (row[K.P_EFMIN] <= efd <= row[K.P_EFMAX]):
                    raise ValueError(f"machine {ms.name}: initial efd {efd:.3f} outside exciter limits")
            # PSS
            ps = ms.pss
            use_pss = ps is not None and (pss_mode == "on" or (pss_mode == "case" and ps.get("in_service", True)))
            if use_pss and row[K.P_EXC] != 0:
                row[K.P_PSS] = 1.0
                row[K.P_KS] = _p(ps, "k")
                row[K.P_TW] = _p(ps, "tw_s")
                row[K.P_PT1], row[K.P_PT2] = _p(ps, "t1_s"), _p(ps, "t2_s")
                row[K.P_PT3], row[K.P_PT4] = _p(ps, "t3_s"), _p(ps, "t4_s")
                row[K.P_VSMAX], row[K.P_VSMIN] = _p(ps, "vs_max_pu", 0.2), _p(ps, "vs_min_pu", -0.2)
                act += [o + K.S_P0, o + K.S_P1, o + K.S_P2]
            # governor (hil/grid/governors.py: TGOV1, IEEEG1)
            gv = ms.governor if governor == "case" else None
            if gv and gv.get("in_service", True):
                G.governor_class(gv, f"machine {ms.name}").setup(gv, row, x, o, act, te, mbase, K,
                                                                 f"machine {ms.name}")
        self.P = P
        self.x = x
        self.act = np.array(sorted(act), dtype=np.int64)

    @staticmethod
    def _init_machine(row, vt: complex, it: complex):
        """Steady-state machine states [delta, omega, eq1, ed1, psi1d, psi2q], field voltage and torque (pu)."""
        ra, xd, xq, xd1, xq1, xl = row[[K.P_RA, K.P_XD, K.P_XQ, K.P_XD1, K.P_XQ1, K.P_XL]]
        order = row[K.P_MODEL]
        if order == 2:
            e = vt + complex(ra, xd1) * it
            delta = np.angle(e)
            xs = np.array([delta, 1.0, abs(e), 0.0, 0.0, 0.0])
        else:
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
            free = [K.S_EQ1] + ([K.S_ED1] if row[K.P_QAX] else []) + ([K.S_PSI1D, K.S_PSI2Q] if order == 6 else [])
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
                for s, v in zip(free, z[2:]):
                    xx[s] = v
                f = np.zeros(K.NS); Ir = np.zeros(1); Ii = np.zeros(1)
                K.eval_machines(xx, Vr, Vi, Pm, mbus, 1.0, f, Ir, Ii)
                return np.r_[Ir[0] - it.real, Ii[0] - it.imag, f[free]]

            z = fsolve(res, z0, xtol=1e-13)
            if np.max(np.abs(res(z))) > 1e-9:
                raise RuntimeError("machine initialisation did not converge")
            xs = xs0[:6].copy()
            xs[0] = z[0]
            for s, v in zip(free, z[2:]):
                xs[s] = v
            efd = z[1]
        xx = np.r_[xs, np.zeros(K.NS - 6)]
        i_d, i_q, te, *_ = K.machine_outputs(xx, np.array([vt.real]), np.array([vt.imag]), row.reshape(1, -1),
                                             np.zeros(1, dtype=np.int64), 0)
        if order == 2:
            efd = xs[2]
        return xs, float(efd), float(te)

    def _update_y(self):
        Y = self.net.y_pu + np.diag(self.y_load + self.y_fault)
        self.G = np.ascontiguousarray(Y.real)
        self.B = np.ascontiguousarray(Y.imag)
        self._invalidate()

    def _invalidate(self):
        if hasattr(self, "jac_state"):
            self.jac_state[0] = 0
            self._needs_reinit = True
        else:
            self._needs_reinit = False

    def _reinit_algebraic(self):
        """Solve the network with states frozen (after a switching event) and refresh derivatives."""
        self.jac_state[0] = 0
        K.run_steps(1, 0.0, self.x, self.V, self.V.copy(), self.f, self.act, self.P, self.mbus, self.ws, self.G, self.B, self.lbus,
                    self.L, self.vbrk, self.iext, self.J, self.piv, self.jac_state, self.jac_theta, self.dpos,
                    self.tol, 50,
                    np.zeros((1, 1)), np.zeros((1, 1)), False)
        self.jac_state[0] = 0
        self._jac_h = None
        self._needs_reinit = False
        self.V_prev = self.V.copy()

    # ------------------------------------------------------------------ events
    def apply_fault(self, bus, r_pu: float = 0.0, x_pu: float = 0.0):
        """Three-phase fault to ground at `bus` through r + jx (pu, system base); bolted if both are 0."""
        z = complex(r_pu, x_pu)
        self.y_fault[self.net.index[bus]] = 1.0 / z if abs(z) > 1e-6 else 1e6
        self._update_y()

    def clear_fault(self, bus=None):
        if bus is None:
            self.y_fault[:] = 0
        else:
            self.y_fault[self.net.index[bus]] = 0
        self._update_y()

    def trip_branch(self, from_bus, to_bus, circuit: int = 1):
        self.net.trip_branch(from_bus, to_bus, circuit)
        self._update_y()

    def load_step(self, bus, dp_mw: float = 0.0, dq_mvar: float = 0.0, model: str = "z"):
        """Add dp/dq to the demand at `bus`, as constant impedance ('z') or constant current ('i') at the present voltage."""
        i = self.net.index[bus]
        base = self.net.base_mva
        vb = complex(self.V[i], self.V[self.nb + i])
        vm = abs(vb)
        if model == "z":
            self.y_load[i] += complex(dp_mw, -dq_mvar) / base / vm ** 2
        elif model == "i":
            self.lbus = np.r_[self.lbus, i].astype(np.int64)
            self.L = np.vstack([self.L, [dp_mw / base, dq_mvar / base, 0.0, 0.0, vm]])
        else:
            raise ValueError("load_step model must be 'z' or 'i'")
        self._update_y()

    def apply_event(self, ev: dict):
        kind = ev.get("type")
        if kind == "fault":
            self.apply_fault(ev["bus"], ev.get("r_pu", 0.0), ev.get("x_pu", 0.0))
        elif kind == "clear_fault":
            self.clear_fault(ev.get("bus"))
        elif kind in ("trip_line", "trip_branch"):
            self.trip_branch(ev["from"], ev["to"], ev.get("circuit", 1))
        elif kind == "load_step":
            self.load_step(ev["bus"], ev.get("dp_mw", 0.0), ev.get("dq_mvar", 0.0), ev.get("model", "z"))
        else:
            raise ValueError(f"event type {kind!r} not one of fault, clear_fault, trip_line, load_step")

    # ------------------------------------------------------------------ stepping
    def set_injections(self, injections: dict | None):
        """External current injections (complex pu on system base, into the bus), held until changed."""
        self.iext[:] = 0.0
        if injections:
            for b, c in injections.items():
                i = self.net.index[b]
                self.iext[0, i] = c.real
                self.iext[1, i] = c.imag

    def _steps(self, n: int, record: bool, h: float | None = None):
        h = self.dt_s if h is None else h
        if self._needs_reinit:
            self._reinit_algebraic()
        if self._jac_h != h:
            self.jac_state[0] = 0
            self._jac_h = h
        nb = self.nb
        oV = np.zeros((n, 2 * nb)) if record else np.zeros((1, 1))
        ox = np.zeros((n, self.x.size)) if record else np.zeros((1, 1))
        it, fails = K.run_steps(n, h, self.x, self.V, self.V_prev, self.f, self.act, self.P, self.mbus, self.ws, self.G,
                                self.B, self.lbus, self.L, self.vbrk, self.iext, self.J, self.piv, self.jac_state,
                                self.jac_theta, self.dpos, self.tol, self.max_iter, oV, ox, record)
        self.newton_iterations += it
        self.failed_steps += fails
        self.t_s += n * h
        return oV, ox

    def advance(self, dt_s: float | None = None, t_to_s: float | None = None, injections: dict | None = None):
        """Advance one exchange interval (dt_s, or up to t_to_s) with external currents held constant; returns a
        Snapshot (bus voltages, machine states). The interval is covered by the fewest equal steps not longer than
        self.dt_s (an interval shorter than dt_s is one step of that length)."""
        if injections is not None:
            self.set_injections(injections)
        if t_to_s is None:
            t_to_s = self.t_s + (self.dt_s if dt_s is None else dt_s)
        interval = t_to_s - self.t_s
        if interval > 1e-12:
            n = max(1, int(math.ceil(interval / self.dt_s - 1e-6)))
            h = interval / n
            if abs(h - self.dt_s) <= 1e-9 * self.dt_s:
                h = self.dt_s
            self._steps(n, False, h)
            self.t_s = t_to_s
        return self.snapshot()

    def bus_voltages(self) -> np.ndarray:
        return self.V[:self.nb] + 1j * self.V[self.nb:]

    def machine_states(self) -> dict:
        out = {}
        V = self.bus_voltages()
        for k, nm in enumerate(self.names):
            o = k * K.NS
            d = {s: float(self.x[o + j]) for j, s in enumerate(K.STATE_NAMES)}
            i_d, i_q, te, *_ = K.machine_outputs(self.x, self.V[:self.nb], self.V[self.nb:], self.P, self.mbus, k)
            delta = self.x[o]
            i_net = (i_d + 1j * i_q) * np.exp(1j * (delta - np.pi / 2)) * self.P[k, K.P_MSCALE]
            s = V[self.mbus[k]] * np.conj(i_net)
            d["efd_pu"] = float(K.field_voltage(self.x, self.P, k, abs(V[self.mbus[k]])))
            d.update(pe_pu=float(s.real), qe_pu=float(s.imag), te_pu=float(te),
                     pm_pu=float(K.mech_power(self.x, self.P, k)))
            out[nm] = d
        return out

    def machine_norton(self) -> dict:
        """Per machine: (bus, y_pu, i_norton_pu) on the system base at the present state, with the machine seen as its
        sub-transient EMF behind ra + jX'' (X'' = (X''d + X''q)/2; exact when X''d = X''q). The machine current into
        the network is i_norton_pu - y_pu * V_bus (saliency adds a term if X''d != X''q)."""
        out = {}
        for k, nm in enumerate(self.names):
            row = self.P[k]
            _, _, _, eqpp, edpp, _, _ = K.machine_outputs(self.x, self.V[:self.nb], self.V[self.nb:], self.P, self.mbus, k)
            delta = self.x[k * K.NS + K.S_DELTA]
            e = (edpp + 1j * eqpp) * np.exp(1j * (delta - np.pi / 2))
            z = complex(row[K.P_RA], 0.5 * (row[K.P_XD2] + row[K.P_XQ2]))
            y = row[K.P_MSCALE] / z
            out[nm] = (self.net.bus_ids[self.mbus[k]], complex(y), complex(y * e))
        return out

    def snapshot(self) -> Snapshot:
        return Snapshot(self.t_s, self.net.bus_ids, self.bus_voltages(), self.names, self.x.reshape(-1, K.NS).copy())

    def simulate(self, t_end_s: float, events: list | None = None, record_every: int = 1) -> Trajectory:
        """Run from the present time to t_end_s applying timed events (dicts with t_s and type, see apply_event)."""
        evs = sorted(events or [], key=lambda e: e["t_s"])
        ts, Vs, xs = [np.array([self.t_s])], [self.V.copy()[None]], [self.x.copy()[None]]
        k = 0
        while self.t_s < t_end_s - 1e-12:
            fired = False
            while k < len(evs) and evs[k]["t_s"] <= self.t_s + 1e-9:
                self.apply_event(evs[k]); k += 1
                fired = True
            if fired:   # one post-event sample at the same time stamp (pre-event sample is the previous row)
                self._reinit_algebraic()
                ts.append(np.array([self.t_s])); Vs.append(self.V.copy()[None]); xs.append(self.x.copy()[None])
            t_next = min(t_end_s, evs[k]["t_s"] if k < len(evs) else t_end_s)
            n = max(1, int(round((t_next - self.t_s) / self.dt_s)))
            t0 = self.t_s
            oV, ox = self._steps(n, True)
            ts.append(t0 + self.dt_s * np.arange(1, n + 1)); Vs.append(oV); xs.append(ox)
        t = np.concatenate(ts); V = np.concatenate(Vs); X = np.concatenate(xs)
        sel = slice(None, None, record_every)
        nb = self.nb
        return Trajectory(t[sel], list(self.net.bus_ids), (V[:, :nb] + 1j * V[:, nb:])[sel], list(self.names),
                          X[sel].reshape(-1, len(self.names), K.NS))


def simulate(case, events=None, t_end_s: float = 10.0, dt_s: float = 0.001, **kw) -> Trajectory:
    """Plain entry point: build the case's simulator from its power flow and run the event list."""
    sim = TransientSimulator.from_case(case, dt_s=dt_s, **kw)
    return sim.simulate(t_end_s, events)
