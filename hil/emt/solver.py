"""`Simulator`: owns the compiled network arrays, the per-topology inverse cache, timed switch events,
critical damping adjustment, boundary ports (FDNE / Thevenin / Norton), DFT meters and DFIG turbines,
and calls the numba kernel. Also a 60 Hz phasor solution of the same network (initialisation and tests).
"""
from __future__ import annotations

import math

import numpy as np

from . import kernel as K
from .network import Network, system_matrix


class Port:
    """Boundary port on a three-phase bus. All SI: fdne a (dimensionless), b/b0 (S), Thevenin r_ohm/l_h and
    EMF phasor (V, phase-to-ground RMS, phase a), Norton phasor (A RMS, DESIGN 2 sign: flows *into the external
    network*, so the study-area node receives -I_N). FDNE in direct form: a (n,), b (n,) taps 1..n, b0 float;
    in parallel form (S sections summed): a (S, M), b (S, M), b0 (S,), and the mutual terms likewise."""

    def __init__(self, bus: str, mode: str = "thevenin", r_ohm: float = 0.0, l_h: float = 0.0,
                 e_v: complex = 0.0, fdne_a=(), fdne_b=(), fdne_b0: float = 0.0, i_norton_a: complex = 0.0):
        if mode not in ("thevenin", "fdne"):
            raise ValueError(f"port {bus}: mode={mode!r}; allowed 'thevenin', 'fdne'")
        self.bus, self.mode = bus, mode
        self.r_ohm, self.l_h, self.e_v = float(r_ohm), float(l_h), complex(e_v)
        self.fdne_a, self.fdne_b, self.fdne_b0 = fdne_a, fdne_b, fdne_b0
        self.i_norton_a = complex(i_norton_a)
        self.b_mutual: dict[int, list] = {}     # FDNE mutual terms {other port index: [b_1..b_n] (S)}
        self.b0_mutual: dict[int, float] = {}


def fdne_admittance(a, b, b0, w_rad_s, dt_s) -> complex:
    """Y(e^{j w dt}) of the recursion I(k) = -sum a_i I(k-i) + b0 V(k) + sum b_i V(k-i); with a leading section
    axis (a (S, M), b (S, M), b0 (S,)) the sum over the sections."""
    z = np.exp(-1j * w_rad_s * dt_s)
    a2, b2, b02 = _sections(a, b, b0)
    tot = 0.0
    for a_s, b_s, b0_s in zip(a2, b2, b02):
        num = b0_s + sum(bi * z ** (i + 1) for i, bi in enumerate(b_s))
        den = 1.0 + sum(ai * z ** (i + 1) for i, ai in enumerate(a_s))
        tot += num / den
    return complex(tot)


def _sections(a, b, b0):
    """FDNE row coefficients as (a (S, Ma), b (S, Mb), b0 (S,)) arrays; the direct form is one section."""
    b0 = np.atleast_1d(np.asarray(b0, dtype=float))
    S = b0.size
    a = np.asarray(a, dtype=float).reshape(S, -1) if np.size(a) else np.zeros((S, 0))
    b = np.asarray(b, dtype=float).reshape(S, -1) if np.size(b) else np.zeros((S, 0))
    return a, b, b0


class Simulator:
    """Runs a `Network` with optional ports, meters (bus names) and turbines (hil.emt.dfig.DfigTurbine)."""

    def __init__(self, net: Network, ports: list[Port] = (), meters: list[str] = (), turbines=(),
                 fdne_max_order: int = 8):
        self.net = net
        self.dt = net.dt_s
        self.w0 = 2 * math.pi * net.f0_hz
        self.ports = list(ports)
        self.meters = list(meters)
        self.turbines = list(turbines)
        # ports add their elements before compile
        self.port_inj, self.port_thev = [], []
        for p in self.ports:
            self.port_inj.append(net.add_injection3(p.bus))
            if p.mode == "thevenin":
                self.port_thev.append(net.add_rl3(p.bus, None, p.r_ohm, p.l_h, name=f"thev.{p.bus}"))
            else:
                self.port_thev.append(-1)
        for t in self.turbines:
            t.attach(net)
        c = net.compile()
        self.c = c
        self.N, self.n = c["N"], c["n"]
        G = len(c["g_m"])
        self.g_u = np.zeros((G, 3))
        self.g_j = np.zeros((G, 3))
        self.g_e = np.zeros((G, 3))
        S = len(c["sw_kind"])
        self.sw_closed = np.array([s["closed"] for s in net.switches], np.int64).reshape(S)
        self.sw_pending = np.zeros(S, np.int64)
        self.sw_iprev = np.zeros(S)
        self.sw_g = np.zeros(S)
        self.events: list[tuple[int, int, bool]] = []  # (step, switch, closed)
        P = len(self.ports)
        self.maxo = fdne_max_order
        self.maxs = 1
        for p in self.ports:
            a_, b_, _ = _sections(p.fdne_a, p.fdne_b, p.fdne_b0)
            self.maxo = max(self.maxo, a_.shape[1], b_.shape[1])
            self.maxs = max(self.maxs, a_.shape[0])
        self.pt_node = np.array([net.bus(p.bus) for p in self.ports], np.int64).reshape(P, 3)
        self.pt_inj = np.array(self.port_inj, np.int64)
        self.pt_thev = np.array(self.port_thev, np.int64)
        S, mo = self.maxs, self.maxo
        self.pt_b0 = np.zeros((P, P))               # total direct term (stamped into the nodal matrix)
        self.pt_b0s = np.zeros((P, S, P))           # per-section direct terms
        self.pt_a = np.zeros((P, S, mo))
        self.pt_b = np.zeros((P, S, P, mo))
        self.pt_vh = np.zeros((P, 3, mo))
        self.pt_ih = np.zeros((P, S, 3, mo))        # per-section current histories
        self.pt_hs = np.zeros((P, S, 3))            # per-section history currents
        self.pt_h = np.zeros((P, 3))
        for i, p in enumerate(self.ports):
            if p.mode == "fdne":
                self._set_fdne_arrays(i, p.fdne_a, p.fdne_b, p.fdne_b0, p.b_mutual, p.b0_mutual)
        ninj = len(net.injections)
        self.inj_ph0 = np.zeros(ninj, complex)
        self.inj_ph1 = np.zeros(ninj, complex)
        self.inj_val = np.zeros((ninj, 3))
        for i, p in enumerate(self.ports):
            # study-area node receives -I_N
            self.inj_ph0[self.port_inj[i]] = self.inj_ph1[self.port_inj[i]] = -p.i_norton_a
        thev = [(i, g) for i, g in enumerate(self.port_thev) if g >= 0]
        self.ge_port = np.array([i for i, _ in thev], np.int64)
        self.ge_group = np.array([g for _, g in thev], np.int64)
        self.ge_ph0 = np.array([self.ports[i].e_v for i, _ in thev], complex)
        self.ge_ph1 = self.ge_ph0.copy()
        self.mt_node = np.array([net.bus(b) for b in self.meters], np.int64).reshape(len(self.meters), 3)
        L = 1.0 / (net.f0_hz * self.dt)
        self.nwin = int(math.floor(L + 1e-9))
        self.frac = L - self.nwin
        nsig = 2 * P + len(self.meters)
        self.dft_buf = np.zeros((nsig, self.nwin + 2), complex)
        self.dft_pos = np.zeros(1, np.int64)
        self.dft_sum = np.zeros(nsig, complex)
        self.dft_ph = np.zeros(nsig, complex)
        T = len(self.turbines)
        self.tb_p = np.zeros((T, K.N_TP))
        self.tb_s = np.zeros((T, K.N_TS))
        self.tb_in = np.zeros((T, K.N_TI))
        self.tb_acc = np.zeros((T, K.N_TA))
        self.tb_grp = np.zeros((T, 2), np.int64)
        self.tb_node = np.zeros((T, 3), np.int64)
        self.tb_meter = -np.ones(T, np.int64)
        for i, t in enumerate(self.turbines):
            self.tb_p[i] = t.params_array()
            self.tb_grp[i] = (t.g_machine, t.g_gsc)
            self.tb_node[i] = net.bus(t.bus_lv)
            if t.pcc_bus in self.meters:
                self.tb_meter[i] = self.meters.index(t.pcc_bus)
                self.tb_p[i, K.P_VPINV] = 1.0 / (t.pcc_kv * 1e3 / math.sqrt(3))
        self.x = np.zeros(self.n)
        self.rhs = np.zeros(self.n)
        self.k = 0                      # global step counter
        self.cda_next = False
        self.cda_enabled = True          # critical damping adjustment after every topology change
        self._cache: dict = {}
        self._fdne_version = 0
        self.n_refactor = 0
        self._zero_stop = False
        self._topology()

    # ----------------------------------------------------------- topology
    def _set_fdne_arrays(self, i, a, b, b0, b_mutual=None, b0_mutual=None):
        b_mutual, b0_mutual = b_mutual or {}, b0_mutual or {}
        a, b, b0 = _sections(a, b, b0)
        S = b0.size
        bm = {q: np.asarray(v, dtype=float).reshape(S, -1) if np.size(v) else np.zeros((S, 0))
              for q, v in b_mutual.items()}
        b0m = {q: np.atleast_1d(np.asarray(v, dtype=float)) for q, v in b0_mutual.items()}
        for q, v in list(bm.items()) + list(b0m.items()):
            if v.shape[0] != S:
                raise ValueError(f"FDNE row {i}: mutual term for port {q} has {v.shape[0]} sections, the row has {S}")
        order = max([a.shape[1], b.shape[1]] + [v.shape[1] for v in bm.values()])
        if order > self.maxo or S > self.maxs:
            self._grow_fdne(max(order, self.maxo), max(S, self.maxs))
        self.pt_a[i] = 0.0
        self.pt_b[i] = 0.0
        self.pt_b0s[i] = 0.0
        self.pt_a[i, :S, :a.shape[1]] = a
        self.pt_b[i, :S, i, :b.shape[1]] = b
        self.pt_b0s[i, :S, i] = b0
        for q, bq in bm.items():
            if q == i:
                raise ValueError("FDNE b_mutual must name another port")
            self.pt_b[i, :S, q, :bq.shape[1]] = bq
        for q, v in b0m.items():
            self.pt_b0s[i, :S, q] = v
        self.pt_b0[i] = self.pt_b0s[i].sum(axis=0)

    def _grow_fdne(self, order: int, sections: int) -> None:
        """Enlarge the FDNE coefficient/history arrays (histories kept; older samples start at zero)."""
        P = len(self.ports)
        self.maxo, self.maxs = int(order), int(sections)
        S, mo = self.maxs, self.maxo
        for name, shape in (("pt_a", (P, S, mo)), ("pt_b", (P, S, P, mo)), ("pt_vh", (P, 3, mo)),
                            ("pt_ih", (P, S, 3, mo)), ("pt_b0s", (P, S, P)), ("pt_hs", (P, S, 3))):
            arr = np.zeros(shape)
            src = getattr(self, name)
            idx = tuple(slice(0, n) for n in src.shape)
            arr[idx] = src
            setattr(self, name, arr)
        if hasattr(self, "_args"):
            self._cache.clear()
            self._topology()

    def fdne_y(self, p: int, q: int) -> complex:
        """60 Hz admittance Y_pq (S) of the FDNE recursion (row p, column q), summed over the sections."""
        return sum(self.fdne_y_section(p, q, s) for s in range(self.maxs))

    def fdne_y_section(self, p: int, q: int, s: int) -> complex:
        return fdne_admittance(self.pt_a[p, s], self.pt_b[p, s, q], self.pt_b0s[p, s, q], self.w0, self.dt)

    def _fdne_history(self, i: int) -> None:
        for ph in range(3):
            tot = 0.0
            for s in range(self.maxs):
                h = -self.pt_a[i, s] @ self.pt_ih[i, s, ph]
                for q in range(len(self.ports)):
                    h += self.pt_b[i, s, q] @ self.pt_vh[q, ph]
                self.pt_hs[i, s, ph] = float(h)
                tot += float(h)
            self.pt_h[i, ph] = tot

    def _fdne_section_steady_state(self, i: int, V3=None) -> None:
        """Section current histories of row i set to the 60 Hz steady state of each section driven by the port
        voltages (phasors V3[q] (3,), RMS; default: the DFT estimates of the port voltages)."""
        w, t, P = self.w0, self.k * self.dt, len(self.ports)
        a = np.exp(2j * np.pi / 3)
        if V3 is None:
            V3 = [self.dft_ph[q] * a ** (-np.arange(3)) for q in range(P)]
        for s in range(self.maxs):
            I3 = sum(self.fdne_y_section(i, q, s) * V3[q] for q in range(P))
            for ph in range(3):
                for h in range(self.maxo):
                    self.pt_ih[i, s, ph, h] = np.real(np.sqrt(2) * I3[ph] * np.exp(1j * w * (t - h * self.dt)))

    def _topology(self):
        key = (tuple(int(v) for v in self.sw_closed), self._fdne_version)
        c = self.c
        for s in range(len(c["sw_kind"])):
            self.sw_g[s] = c["sw_gon"][s] if self.sw_closed[s] else c["sw_goff"][s]
        if key not in self._cache:
            extra = []
            for i in range(len(self.ports)):
                for q in range(len(self.ports)):
                    if self.pt_b0[i, q] != 0.0:
                        extra += [(self.pt_node[i, ph], self.pt_node[q, ph], self.pt_b0[i, q]) for ph in range(3)]
            M = system_matrix(c, self.sw_closed, extra)
            self._cache[key] = np.ascontiguousarray(np.linalg.inv(M))
            self.n_refactor += 1
        self.Minv = self._cache[key]
        nz = self.Minv != 0.0
        if nz.mean() < 0.6:      # CSR of the exact non-zeros (block structure of decoupled sub-networks)
            ptr = np.concatenate([[0], np.cumsum(nz.sum(axis=1))]).astype(np.int64)
            col = np.nonzero(nz)[1].astype(np.int64)
            val = self.Minv[nz].copy()
        else:
            ptr, col, val = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        self.sparse_fill = float(nz.mean())
        c = self.c
        self._args = (self.dt, self.w0, self.N, self.Minv, ptr, col, val, self.x, self.rhs,
                      c["g_m"], c["g_node"], c["g_coef"], c["g_K"], self.g_u, self.g_j, self.g_e,
                      c["sw_kind"], c["sw_a"], c["sw_b"], self.sw_g, c["sw_row"], self.sw_closed,
                      self.sw_pending, self.sw_iprev, c["vs_a"], c["vs_amp"], c["vs_phase"],
                      c["inj_node"], self.inj_ph0, self.inj_ph1, self.inj_val,
                      self.ge_group, self.ge_ph0, self.ge_ph1,
                      self.pt_node, self.pt_inj, self.pt_thev, self.pt_b0, self.pt_b0s, self.pt_a, self.pt_b,
                      self.pt_vh, self.pt_ih, self.pt_hs, self.pt_h,
                      self.mt_node, self.dft_buf, self.dft_pos, self.dft_sum, self.dft_ph, self.nwin,
                      self.frac, self.tb_p, self.tb_s, self.tb_in, self.tb_acc, self.tb_grp, self.tb_node,
                      self.tb_meter)

    def set_fdne(self, port: int, a, b, b0: float = 0.0, b_mutual=None, b0_mutual=None) -> None:
        """Hot-swap FDNE coefficients (SI: b, b0 in S) of row `port` between steps. b_mutual / b0_mutual: {other
        port index: coefficients} of the mutual terms (same denominators). The voltage history is kept; a one-section
        (direct-form) model keeps the physical FDNE current history (the sum of the old sections); a parallel-form
        model starts its sections from the 60 Hz steady state at the present (DFT) port voltages."""
        total = self.pt_ih[port].sum(axis=0)
        self._set_fdne_arrays(port, a, b, b0, b_mutual, b0_mutual)
        if _sections(a, b, b0)[2].size == 1:
            self.pt_ih[port] = 0.0
            self.pt_ih[port, 0, :, :total.shape[1]] = total
        else:
            self._fdne_section_steady_state(port)
        self._fdne_version += 1
        self._cache = {k: v for k, v in self._cache.items() if k[1] == self._fdne_version}
        self._topology()
        self._fdne_history(port)    # history term with the new coefficients

    def set_vsource(self, rows, amp_v, phase_rad) -> None:
        """Controlled voltage sources: set the peak amplitude (V) and phase (rad) of MNA source rows (as returned
        by Network.add_vsource3) between steps: v(t) = amp cos(w0 t + phase)."""
        for r, a, p in zip(rows, np.broadcast_to(amp_v, len(rows)), np.broadcast_to(phase_rad, len(rows))):
            self.c["vs_amp"][r] = a
            self.c["vs_phase"][r] = p

    def schedule_switch(self, t_s: float, switch: int, closed: bool) -> None:
        """Timed switch event at simulation time t_s (rounded to the step grid)."""
        step = int(round(t_s / self.dt))
        self.events.append((step, switch, bool(closed)))
        self.events.sort()

    def _apply_switch(self, s: int, closed: bool) -> bool:
        """Returns True when the topology changed now."""
        if closed:
            self.sw_pending[s] = 0
            if not self.sw_closed[s]:
                self.sw_closed[s] = 1
                return True
            return False
        if not self.sw_closed[s]:
            return False
        if self.c["sw_zero"][s]:
            self.sw_pending[s] = 1
            return False
        self.sw_closed[s] = 0
        return True

    # ------------------------------------------------------------ stepping
    def run(self, n_steps: int, out_v=None, out_i=None, ramp_n: int | None = None) -> None:
        """Advance n_steps steps (events and current-zero openings handled; CDA after each change)."""
        P = len(self.ports)
        if out_v is None:
            out_v = np.zeros((P, n_steps, 3))
            out_i = np.zeros((P, n_steps, 3))
        out_t = np.zeros(n_steps)
        ramp_n = n_steps if ramp_n is None else ramp_n
        done = 0
        while done < n_steps:
            changed = False
            while self.events and self.events[0][0] <= self.k:
                _, s, cl = self.events.pop(0)
                changed |= self._apply_switch(s, cl)
            if self._zero_stop:
                self._zero_stop = False
                for s in np.nonzero(self.sw_pending == 2)[0]:
                    self.sw_pending[s] = 0
                    self.sw_closed[s] = 0
                    changed = True
            if changed:
                self._topology()
                self.cda_next = self.cda_enabled
            todo = n_steps - done
            if self.events:
                todo = min(todo, max(1, self.events[0][0] - self.k))
            if done == 0 and todo == n_steps:
                ov, oi, ot = out_v, out_i, out_t
            else:
                ov, oi, ot = out_v[:, done:done + todo], out_i[:, done:done + todo], out_t[done:done + todo]
            m = K.advance(todo, self.k, self.cda_next, done, ramp_n, ov, oi, ot, *self._args)
            self.cda_next = False
            if m < 0:
                m = -m
                self._zero_stop = True
            self.k += m
            done += m
        self._last_v, self._last_i = out_v, out_i
        # ramps finished: next exchange starts from the target
        self.inj_ph0[:] = self.inj_ph1
        self.ge_ph0[:] = self.ge_ph1

    # ----------------------------------------------------------- accessors
    @property
    def t_s(self) -> float:
        return self.k * self.dt

    def v_node(self, name: str) -> float:
        return float(self.x[self.net.node(name)])

    def v_bus(self, bus: str) -> np.ndarray:
        return self.x[list(self.net.bus(bus))].copy()

    def i_group(self, g: int) -> np.ndarray:
        return self.g_j[g].copy()

    def phasor(self, index: int) -> complex:
        """DFT positive-sequence phasor (RMS, SI) of signal `index` (ports' V, ports' I, then meters)."""
        return complex(self.dft_ph[index])

    # --------------------------------------------------------- phasor solve
    def phasor_solution(self, injections: dict[int, np.ndarray] | None = None, skip_groups=(),
                        group_emf: dict[int, np.ndarray] | None = None) -> np.ndarray:
        """60 Hz phasor solution (complex RMS node voltages, per phase node) of the same network: groups as
        (R + jwL)^-1 or jwC, ports as FDNE Y(e^{jw dt}) / Thevenin, Norton phasors, voltage sources, switches
        in their present state. injections: {node: complex A into the node}; group_emf: {g: 3 complex V}."""
        c, net = self.c, self.net
        w = self.w0
        N, n = self.N, self.n
        M = np.zeros((n, n), complex)
        rhs = np.zeros(n, complex)
        group_emf = group_emf or {}
        for g, gd in enumerate(net.groups):
            if g in skip_groups:
                continue
            m = gd["m"]
            if gd["kind"] == "c":
                Yb = 1j * w * gd["C"]
            else:
                Yb = np.linalg.inv(gd["R"] + 1j * w * gd["L"])
            E = group_emf.get(g)
            for r, row in enumerate(gd["rows"]):
                for (i, ci) in row:
                    if i < 0:
                        continue
                    for s, row2 in enumerate(gd["rows"]):
                        for (k, ck) in row2:
                            if k >= 0:
                                M[i, k] += ci * Yb[r, s] * ck
                    if E is not None:
                        rhs[i] += ci * (Yb[r] @ E)
        # switches and voltage-source rows (real): the MNA matrix of a network without groups
        c0 = dict(c)
        c0["g_m"] = np.zeros(0, np.int64)
        Msrc = system_matrix(c0, self.sw_closed)
        M += Msrc
        a = np.exp(2j * np.pi / 3)
        for i, p in enumerate(self.ports):
            nodes = self.pt_node[i]
            if p.mode == "fdne":
                for q in range(len(self.ports)):
                    y = self.fdne_y(i, q)
                    for ph in range(3):
                        M[nodes[ph], self.pt_node[q, ph]] += y
            for ph, nd in enumerate(nodes):
                rhs[nd] += self.inj_ph1[self.port_inj[i]] * a ** (-ph)
        for q, g in zip(self.ge_port, self.ge_group):
            E = self.ge_ph1[list(self.ge_port).index(q)] * a ** (-np.arange(3))
            for r, row in enumerate(net.groups[g]["rows"]):
                Yb = np.linalg.inv(net.groups[g]["R"] + 1j * w * net.groups[g]["L"])
                for (i, ci) in row:
                    if i >= 0:
                        rhs[i] += ci * (Yb[r] @ E)
        for r in range(len(c["vs_a"])):
            rhs[N + r] = c["vs_amp"][r] / math.sqrt(2) * np.exp(1j * c["vs_phase"][r])
        if injections:
            for nd, val in injections.items():
                rhs[nd] += val
        return np.linalg.solve(M, rhs)

    def init_from_phasors(self, X: np.ndarray, group_emf: dict[int, np.ndarray] | None = None) -> None:
        """Set all network states (group branch voltages/currents, FDNE histories, DFT buffers) to the
        sinusoidal steady state of the phasor solution X at t = k dt."""
        net, w, t = self.net, self.w0, self.k * self.dt
        group_emf = group_emf or {}
        rot = np.exp(1j * w * t)
        Xn = np.zeros(self.N, complex)
        Xn[:] = X[:self.N]
        for g, gd in enumerate(net.groups):
            m = gd["m"]
            U = np.zeros(m, complex)
            for r, row in enumerate(gd["rows"]):
                U[r] = sum(ci * Xn[i] for (i, ci) in row if i >= 0)
            E = group_emf.get(g)
            if E is None and g in self.ge_group:
                q = list(self.ge_group).index(g)
                E = self.ge_ph1[q] * np.exp(-2j * np.pi / 3 * np.arange(3))
            if E is None:
                E = np.zeros(m, complex)
            if gd["kind"] == "c":
                J = 1j * w * gd["C"] @ (U - E)
            else:
                J = np.linalg.solve(gd["R"] + 1j * w * gd["L"], U - E)
            self.g_u[g, :m] = np.real(np.sqrt(2) * (U - E) * rot)
            self.g_j[g, :m] = np.real(np.sqrt(2) * J * rot)
            self.g_e[g, :m] = np.real(np.sqrt(2) * E * rot)
        a = np.exp(2j * np.pi / 3)
        P = len(self.ports)
        Ifd_all = np.zeros((P, 3), complex)
        for i, p in enumerate(self.ports):
            if p.mode == "fdne":
                for q in range(P):
                    Ifd_all[i] += self.fdne_y(i, q) * Xn[self.pt_node[q]]
        for i, p in enumerate(self.ports):
            for ph, nd in enumerate(self.pt_node[i]):
                V = Xn[nd]
                for h in range(self.maxo):
                    r_h = np.exp(1j * w * (t - h * self.dt))
                    self.pt_vh[i, ph, h] = np.real(np.sqrt(2) * V * r_h)
        for i, p in enumerate(self.ports):
            if p.mode == "fdne":
                self._fdne_section_steady_state(i, [Xn[self.pt_node[q]] for q in range(P)])
            else:
                self.pt_ih[i] = 0.0
        for i in range(P):
            self._fdne_history(i)
        # DFT buffers at the steady-state phasors
        P = len(self.ports)
        sigs = []
        for i, p in enumerate(self.ports):
            sigs.append(self.pos_seq(Xn[self.pt_node[i]]))
        for i, p in enumerate(self.ports):
            nodes = self.pt_node[i]
            V = Xn[nodes]
            Ib = Ifd_all[i] - self.inj_ph1[self.port_inj[i]] * a ** (-np.arange(3))
            g = self.port_thev[i]
            if g >= 0:
                gd = net.groups[g]
                E = self.ge_ph1[list(self.ge_group).index(g)] * a ** (-np.arange(3))
                Ib = Ib + np.linalg.solve(gd["R"] + 1j * w * gd["L"], V - E)
            sigs.append(self.pos_seq(Ib))
        for b in self.meters:
            sigs.append(self.pos_seq(Xn[list(net.bus(b))]))
        for z, val in enumerate(sigs):
            self.dft_buf[z, :] = val
            self.dft_sum[z] = val * (self.nwin + 1)
            self.dft_ph[z] = val
        self.x[:self.N] = np.real(np.sqrt(2) * Xn * rot)

    @staticmethod
    def pos_seq(X3) -> complex:
        a = np.exp(2j * np.pi / 3)
        return complex((X3[0] + a * X3[1] + a * a * X3[2]) / 3.0)
