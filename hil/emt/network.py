"""Three-phase network description for the Dommel nodal (EMTP-type) solver.

Everything is in SI units (V, A, ohm, H, F, s). A `Network` collects elements; `compile()` turns it into
flat arrays for the numba kernel (hil.emt.kernel). Node index -1 is ground.

Every linear element is a *branch group* of m <= 3 coupled branches. Branch r has a voltage
u_r = sum_q coef[r, q] * v[node[r, q]] (up to 4 nodes) and a current j_r; the current leaving node
node[r, q] through the element is coef[r, q] * j_r. The group obeys j = Gb (u - e) + Ih, with the
trapezoidal (or backward-Euler half step, for critical damping adjustment) history
Ih = A (u - e)_prev + B j_prev. `e` is an optional series EMF (machines, converters, Thevenin sources).
"""
from __future__ import annotations

import math

import numpy as np

# history matrix slots in the per-group coefficient array K[g, slot, 3, 3]
K_G, K_ATR, K_BTR, K_ABE, K_BBE = 0, 1, 2, 3, 4

SW_RESISTIVE, SW_IDEAL = 0, 1


def seq_to_phase(x1: complex | float, x0: complex | float) -> np.ndarray:
    """3x3 phase-domain matrix of a balanced element from positive- and zero-sequence values."""
    xs = (x0 + 2.0 * x1) / 3.0
    xm = (x0 - x1) / 3.0
    m = np.full((3, 3), xm, dtype=np.result_type(type(x1), type(x0), float))
    np.fill_diagonal(m, xs)
    return m


class Network:
    """Builder for a three-phase EMT network (SI units). Buses are triples of node indices."""

    def __init__(self, dt_s: float = 50e-6, f0_hz: float = 60.0):
        self.dt_s = float(dt_s)
        self.node_shunt_s = 1e-9   # tiny conductance to ground at every node (no floating delta windings)
        self.f0_hz = float(f0_hz)
        self.node_names: list[str] = []
        self.buses: dict[str, tuple[int, int, int]] = {}
        self.groups: list[dict] = []
        self.switches: list[dict] = []
        self.vsources: list[dict] = []   # one MNA row per phase: v[a] - v[b] = amp cos(w t + phase)
        self.injections: list[tuple[int, int, int]] = []  # 3-phase current injections (into the node)

    # ------------------------------------------------------------------ nodes
    def node(self, name: str) -> int:
        """Index of single-phase node `name` (created on first use)."""
        if name in self.node_names:
            return self.node_names.index(name)
        self.node_names.append(name)
        return len(self.node_names) - 1

    def bus(self, name: str) -> tuple[int, int, int]:
        """Three-phase bus `name` as (a, b, c) node indices (created on first use)."""
        if name not in self.buses:
            self.buses[name] = tuple(self.node(f"{name}.{p}") for p in "abc")
        return self.buses[name]

    @property
    def n_nodes(self) -> int:
        return len(self.node_names)

    # --------------------------------------------------------------- elements
    def _add_group(self, rows, r_ohm, l_h, c_f=None, kind="rl", name="") -> int:
        """rows: list of [(node, coef), ...] per branch; r_ohm/l_h (or c_f) m x m matrices."""
        m = len(rows)
        dt = self.dt_s
        K = np.zeros((5, 3, 3))
        if kind == "c":
            C = np.atleast_2d(np.asarray(c_f, float))
            gc = 2.0 * C / dt
            K[K_G, :m, :m] = gc
            K[K_ATR, :m, :m] = -gc
            K[K_BTR, :m, :m] = -np.eye(m)
            K[K_ABE, :m, :m] = -gc
            K[K_BBE, :m, :m] = 0.0
        else:
            R = np.atleast_2d(np.asarray(r_ohm, float))
            L = np.atleast_2d(np.asarray(l_h, float))
            Z = R + 2.0 * L / dt
            Gb = np.linalg.inv(Z)
            K[K_G, :m, :m] = Gb
            if np.any(L != 0.0):
                K[K_ATR, :m, :m] = Gb
                K[K_BTR, :m, :m] = Gb @ (2.0 * L / dt - R)
                K[K_ABE, :m, :m] = 0.0
                K[K_BBE, :m, :m] = Gb @ (2.0 * L / dt)
        if kind == "c":
            Rm, Lm_, Cm = np.zeros((m, m)), np.zeros((m, m)), np.atleast_2d(np.asarray(c_f, float))
        else:
            Rm, Lm_, Cm = np.atleast_2d(np.asarray(r_ohm, float)), np.atleast_2d(np.asarray(l_h, float)), None
        self.groups.append({"rows": rows, "K": K, "m": m, "name": name, "kind": kind, "R": Rm, "L": Lm_, "C": Cm})
        return len(self.groups) - 1

    def add_resistor(self, a: int, b: int, r_ohm: float, name: str = "") -> int:
        return self._add_group([[(a, 1.0), (b, -1.0)]], [[r_ohm]], [[0.0]], name=name)

    def add_inductor(self, a: int, b: int, l_h: float, r_ohm: float = 0.0, name: str = "") -> int:
        """Series R-L branch between single nodes a and b."""
        return self._add_group([[(a, 1.0), (b, -1.0)]], [[r_ohm]], [[l_h]], name=name)

    def add_capacitor(self, a: int, b: int, c_f: float, name: str = "") -> int:
        return self._add_group([[(a, 1.0), (b, -1.0)]], None, None, c_f=[[c_f]], kind="c", name=name)

    def add_rl3(self, bus_a: str, bus_b: str | None, r1_ohm: float, l1_h: float,
                r0_ohm: float | None = None, l0_h: float | None = None, name: str = "") -> int:
        """Three-phase coupled series R-L from sequence parameters (bus_b None: to ground)."""
        r0_ohm = r1_ohm if r0_ohm is None else r0_ohm
        l0_h = l1_h if l0_h is None else l0_h
        na = self.bus(bus_a)
        nb = self.bus(bus_b) if bus_b is not None else (-1, -1, -1)
        rows = [[(na[p], 1.0), (nb[p], -1.0)] for p in range(3)]
        return self._add_group(rows, seq_to_phase(r1_ohm, r0_ohm), seq_to_phase(l1_h, l0_h), name=name)

    def add_rl_emf3(self, bus: str, r_ohm: float, l_h: float, name: str = "") -> int:
        """Uncoupled three-phase R-L from `bus` to ground in series with a settable EMF (group e)."""
        return self.add_rl3(bus, None, r_ohm, l_h, r_ohm, l_h, name=name)

    def add_c3(self, bus_a: str, bus_b: str | None, c1_f: float, c0_f: float | None = None, name: str = "") -> int:
        """Three-phase coupled capacitance (sequence values); bus_b None: to ground."""
        c0_f = c1_f if c0_f is None else c0_f
        na = self.bus(bus_a)
        nb = self.bus(bus_b) if bus_b is not None else (-1, -1, -1)
        rows = [[(na[p], 1.0), (nb[p], -1.0)] for p in range(3)]
        return self._add_group(rows, None, None, c_f=seq_to_phase(c1_f, c0_f), kind="c", name=name)

    def add_shunt_rlc3(self, bus: str, p_w: float, q_var: float, v_ll_v: float, name: str = "") -> None:
        """Constant-impedance load (grounded wye): parallel R (P) and L (Q>0) or C (Q<0) at rated voltage."""
        if p_w > 0:
            r = v_ll_v ** 2 / p_w
            self.add_rl3(bus, None, r, 0.0, name=name + ".r")
        w = 2 * math.pi * self.f0_hz
        if q_var > 0:
            self.add_rl3(bus, None, 0.0, v_ll_v ** 2 / q_var / w, name=name + ".l")
        elif q_var < 0:
            self.add_c3(bus, None, -q_var / (w * v_ll_v ** 2), name=name + ".c")

    def add_pi_line(self, bus_a: str, bus_b: str, length_km: float, r1_ohm_km: float, l1_h_km: float,
                    c1_f_km: float, r0_ohm_km: float | None = None, l0_h_km: float | None = None,
                    c0_f_km: float | None = None, sections: int = 1, exact_at_f0: bool = False,
                    name: str = "line") -> None:
        """Transposed line as cascaded nominal pi sections, or one equivalent pi exact at f0 (hyperbolic correction)."""
        r0_ohm_km = r1_ohm_km if r0_ohm_km is None else r0_ohm_km
        l0_h_km = l1_h_km if l0_h_km is None else l0_h_km
        c0_f_km = c1_f_km if c0_f_km is None else c0_f_km
        if exact_at_f0:
            w = 2 * math.pi * self.f0_hz
            pars = []
            for r, l, c in ((r1_ohm_km, l1_h_km, c1_f_km), (r0_ohm_km, l0_h_km, c0_f_km)):
                z, y = complex(r, w * l), complex(0.0, w * c)
                zc, g = np.sqrt(z / y), np.sqrt(z * y)
                zs = zc * np.sinh(g * length_km)
                yh = np.tanh(g * length_km / 2) / zc
                pars.append((zs.real, zs.imag / w, yh.imag / w, yh.real))
            (R1, L1, C1, G1), (R0, L0, C0, G0) = pars
            self.add_rl3(bus_a, bus_b, R1, L1, R0, L0, name=name + ".z")
            for bus in (bus_a, bus_b):
                self.add_c3(bus, None, C1, C0, name=name + ".c")
                if G1 > 0 and G0 > 0:
                    gm = seq_to_phase(G1, G0)
                    rows = [[(n, 1.0), (-1, -1.0)] for n in self.bus(bus)]
                    self._add_group(rows, np.linalg.inv(gm), np.zeros((3, 3)), name=name + ".g")
            return
        n = int(sections)
        d = length_km / n
        prev = bus_a
        for s in range(n):
            nxt = bus_b if s == n - 1 else f"{name}.s{s + 1}"
            self.add_rl3(prev, nxt, r1_ohm_km * d, l1_h_km * d, r0_ohm_km * d, l0_h_km * d, name=f"{name}.z{s}")
            self.add_c3(prev, None, c1_f_km * d / 2, c0_f_km * d / 2, name=f"{name}.c{s}a")
            self.add_c3(nxt, None, c1_f_km * d / 2, c0_f_km * d / 2, name=f"{name}.c{s}b")
            prev = nxt

    def add_transformer(self, bus_p: str, bus_s: str, s_mva: float, v1_kv: float, v2_kv: float,
                        r_pu: float, x_pu: float, conn: str = "YgYg", name: str = "xfmr") -> int:
        """Three-phase two-winding transformer (three single-phase units), leakage r+jx (pu on s_mva) on the
        secondary side, no magnetising branch. conn: 'YgYg', 'DYg' (delta primary), 'YgD' (delta secondary),
        'DD'. Ratios use line-to-line ratings; a delta winding sees line-to-line voltage (30 deg shift)."""
        conn = conn.replace("-", "").replace("_", "")
        allowed = {"YgYg": ("Yg", "Yg"), "DYg": ("D", "Yg"), "YgD": ("Yg", "D"), "DD": ("D", "D")}
        if conn not in allowed:
            raise ValueError(f"transformer {name}: conn={conn!r}; allowed {sorted(allowed)}")
        c1, c2 = allowed[conn]
        np_, ns = self.bus(bus_p), self.bus(bus_s)
        vw1 = v1_kv * 1e3 if c1 == "D" else v1_kv * 1e3 / math.sqrt(3)
        vw2 = v2_kv * 1e3 if c2 == "D" else v2_kv * 1e3 / math.sqrt(3)
        n = vw1 / vw2
        zb_w2 = vw2 ** 2 / (s_mva * 1e6 / 3)
        w = 2 * math.pi * self.f0_hz
        r, l = r_pu * zb_w2, x_pu * zb_w2 / w
        rows = []
        for p in range(3):
            q = (p + 1) % 3
            row = []
            if c1 == "D":
                row += [(np_[p], 1.0 / n), (np_[q], -1.0 / n)]
            else:
                row += [(np_[p], 1.0 / n)]
            if c2 == "D":
                row += [(ns[p], -1.0), (ns[q], 1.0)]
            else:
                row += [(ns[p], -1.0)]
            rows.append(row)
        return self._add_group(rows, np.eye(3) * r, np.eye(3) * l, name=name)

    def add_switch(self, a: int, b: int, kind: str = "resistive", r_on_ohm: float = 1e-3,
                   r_off_ohm: float = 1e9, closed: bool = False, open_at_zero: bool = True,
                   name: str = "") -> int:
        """Switch between nodes a and b. 'ideal': MNA constraint (v_a = v_b closed, i = 0 open);
        'resistive': r_on_ohm / r_off_ohm. open_at_zero: an open command waits for the current zero."""
        if kind not in ("ideal", "resistive"):
            raise ValueError(f"switch {name}: kind={kind!r}; allowed 'ideal', 'resistive'")
        self.switches.append({"a": a, "b": b, "kind": SW_IDEAL if kind == "ideal" else SW_RESISTIVE,
                              "g_on": 1.0 / r_on_ohm, "g_off": 1.0 / r_off_ohm, "closed": bool(closed),
                              "open_at_zero": bool(open_at_zero), "name": name})
        return len(self.switches) - 1

    def add_vsource3(self, bus: str, v_ll_rms_v: float, angle_deg: float = 0.0, name: str = "") -> list[int]:
        """Ideal three-phase (positive-sequence) voltage source from `bus` to ground."""
        nodes = self.bus(bus)
        amp = v_ll_rms_v * math.sqrt(2.0 / 3.0)
        out = []
        for p in range(3):
            self.vsources.append({"a": nodes[p], "b": -1, "amp": amp,
                                  "phase": math.radians(angle_deg) - 2 * math.pi * p / 3, "name": name})
            out.append(len(self.vsources) - 1)
        return out

    def add_injection3(self, bus: str) -> int:
        """Three-phase controlled current source into `bus` (value set per step by the kernel)."""
        self.injections.append(self.bus(bus))
        return len(self.injections) - 1

    # ---------------------------------------------------------------- compile
    def compile(self) -> dict:
        """Flat arrays for the kernel (see hil.emt.kernel)."""
        G = len(self.groups)
        g_m = np.zeros(G, np.int64)
        g_node = -np.ones((G, 3, 4), np.int64)
        g_coef = np.zeros((G, 3, 4))
        g_K = np.zeros((G, 5, 3, 3))
        for i, g in enumerate(self.groups):
            g_m[i] = g["m"]
            g_K[i] = g["K"]
            for r, row in enumerate(g["rows"]):
                q = 0
                for nd, cf in row:
                    if nd >= 0:
                        g_node[i, r, q] = nd
                        g_coef[i, r, q] = cf
                        q += 1
        S = len(self.switches)
        n_ideal = sum(1 for s in self.switches if s["kind"] == SW_IDEAL)
        N = self.n_nodes
        nv = len(self.vsources)
        sw_row = -np.ones(S, np.int64)
        r = N + nv
        for i, s in enumerate(self.switches):
            if s["kind"] == SW_IDEAL:
                sw_row[i] = r
                r += 1
        return {
            "N": N, "n": N + nv + n_ideal, "node_shunt_s": self.node_shunt_s,
            "g_m": g_m, "g_node": g_node, "g_coef": g_coef, "g_K": g_K,
            "sw_kind": np.array([s["kind"] for s in self.switches], np.int64),
            "sw_a": np.array([s["a"] for s in self.switches], np.int64),
            "sw_b": np.array([s["b"] for s in self.switches], np.int64),
            "sw_gon": np.array([s["g_on"] for s in self.switches], float),
            "sw_goff": np.array([s["g_off"] for s in self.switches], float),
            "sw_row": sw_row,
            "sw_zero": np.array([s["open_at_zero"] for s in self.switches], np.int64),
            "vs_a": np.array([v["a"] for v in self.vsources], np.int64),
            "vs_b": np.array([v["b"] for v in self.vsources], np.int64),
            "vs_amp": np.array([v["amp"] for v in self.vsources], float),
            "vs_phase": np.array([v["phase"] for v in self.vsources], float),
            "inj_node": np.array(self.injections, np.int64).reshape(-1, 3),
        }


def system_matrix(c: dict, sw_closed: np.ndarray, extra_g: list[tuple[int, int, float]] = ()) -> np.ndarray:
    """MNA matrix for one topology: nodal G of all groups + switches + extra shunt conductances + source rows."""
    N, n = c["N"], c["n"]
    M = np.zeros((n, n))
    for g in range(len(c["g_m"])):
        m = c["g_m"][g]
        Gb = c["g_K"][g, K_G, :m, :m]
        for r in range(m):
            for q in range(4):
                i = c["g_node"][g, r, q]
                if i < 0:
                    continue
                for s in range(m):
                    for t in range(4):
                        k = c["g_node"][g, s, t]
                        if k < 0:
                            continue
                        M[i, k] += c["g_coef"][g, r, q] * Gb[r, s] * c["g_coef"][g, s, t]
    for i, j, gval in extra_g:
        M[i, j] += gval
    for i in range(N):
        M[i, i] += c.get("node_shunt_s", 0.0)
    for s in range(len(c["sw_kind"])):
        a, b = c["sw_a"][s], c["sw_b"][s]
        if c["sw_kind"][s] == SW_RESISTIVE:
            gs = c["sw_gon"][s] if sw_closed[s] else c["sw_goff"][s]
            for x, y, sg in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
                if x >= 0 and y >= 0:
                    M[x, y] += sg * gs
        else:
            row = c["sw_row"][s]
            if sw_closed[s]:
                for x, sg in ((a, 1.0), (b, -1.0)):
                    if x >= 0:
                        M[x, row] += sg
                        M[row, x] += sg
            else:
                M[row, row] = 1.0
    for r in range(len(c["vs_a"])):
        row = N + r
        for x, sg in ((c["vs_a"][r], 1.0), (c["vs_b"][r], -1.0)):
            if x >= 0:
                M[x, row] += sg
                M[row, x] += sg
    return M
