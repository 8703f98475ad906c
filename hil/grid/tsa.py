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

from . import kernels as K
from . import registry as R
from .case import Case, load_case
from .devices import OperatingPoint
from .powerflow import PowerFlowResult, build_ybus, solve_powerflow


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

    @staticmethod
    def _devices(ms: MachineSpec, excitation: str, pss_mode: str, governor: str) -> dict:
        """The device dicts of machine `ms` by kind (registry.KINDS order); None: absent or switched off."""
        ex = ms.exciter if excitation == "case" else None
        ps = ms.pss
        use_pss = ps is not None and (pss_mode == "on" or (pss_mode == "case" and ps.get("in_service", True)))
        gv = ms.governor if governor == "case" else None
        return {"machine": ms.machine,
                "exciter": ex if ex and ex.get("in_service", True) else None,
                "pss": ps if use_pss else None,
                "governor": gv if gv and gv.get("in_service", True) else None}

    def _build_params(self, s_gen, excitation, pss_mode, governor="case"):
        """Kernel parameter matrix P (row per machine), initial states x and active slots: every machine's device
        classes (hil/grid/registry.py) pack their parameters and initialise their states at the operating point, in
        the order machine, exciter, PSS, governor. A device whose needs are not provided by those before it is left
        out: an exciter on a classical machine (constant E'), a PSS without an exciter."""
        nm = len(self.machines)
        P = np.zeros((nm, K.NPAR))
        x = np.zeros(nm * K.NS)
        act = []
        self.mbus = np.array([self.net.index[m.bus] for m in self.machines], dtype=np.int64)
        self.names = [m.name for m in self.machines]
        for k, ms in enumerate(self.machines):
            op = OperatingPoint(f"machine {ms.name}", self.net.base_mva, self.v0[self.mbus[k]], s_gen[k])
            have = set()
            for kind, d in self._devices(ms, excitation, pss_mode, governor).items():
                if d is None:
                    continue
                cls = R.device_class(kind, d, op.where)
                if not set(cls.needs) <= have:
                    continue
                cls.setup(d, P[k], x, k * K.NS, act, op, K)
                have.update(cls.provides)
        self.P = P
        self.x = x
        self.act = np.array(sorted(act), dtype=np.int64)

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
