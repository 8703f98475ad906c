"""The TSA side of the external equivalent, driven by the co-simulation TSA node.

`TsaEquivalent(eq)` integrates the aggregated machines on the Kron-reduced network with hil.grid.tsa's engine. The
boundary voltages V_b come from the EMT node and are imposed exactly: the boundary buses are not TSA unknowns, the
engine's network is Y_rr (retained non-boundary buses) and V_b enters as the injections -Y_rb V_b, held over the
exchange interval. The boundary current into the external area is i_b = Y_bb V_b + Y_br V_r; the Norton source
current returned to EMT is I_N = i_b - Y_fdne(f0) V_b, so that EMT's FDNE (which carries Y_fdne) plus I_N gives the
TSA's i_b at fundamental frequency: the passive part is counted once (docs/reduction.md).

Interface "current" (`TsaEquivalent(eq, interface="current")`): the boundary buses are TSA unknowns (the engine's
network is the whole Y_red) and the EMT boundary current phasors i_b are injected there instead; the TSA solves
V_b itself and returns I_N = i_b - Y_fdne(f0) V_b. In the steady state both interfaces agree; during an external
event they differ in what a stale (DFT-delayed) input does: an imposed V_b acts as a stiff source at the boundary
for the input's delay, an injected i_b does not (docs/results.md, hybrid-interface validation).

`reduced_simulator(eq)` builds the reduced model with the study area modelled in the TSA too (for validation against
the full case in the same engine).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hil.grid.tsa import LoadSpec, MachineSpec, Network, TransientSimulator

from .partition import ReductionError


def _machines(eq):
    ms = [MachineSpec(m["name"], m["bus"], m["machine"], m.get("exciter"), m.get("governor"), m.get("pss"))
          for m in eq.machines]
    s = [complex(m["s_pu"]) for m in eq.machines]
    return ms, s


def _loads(eq):
    return [LoadSpec(b, p, q, tuple(zp), tuple(zq)) for b, p, q, zp, zq in eq.loads]


@dataclass
class ExchangeResult:
    """One exchange: Norton currents and boundary currents per boundary bus (complex system pu, into the external
    area), retained-bus voltages (complex pu), machine speeds (pu) and rotor angles (rad), time (s)."""
    t_s: float
    i_norton_pu: dict
    i_boundary_pu: dict
    v_retained_pu: dict
    speed_pu: dict
    delta_rad: dict
    p_e_pu: dict = field(default_factory=dict)       # electrical power of each machine (system base)
    efd_pu: dict = field(default_factory=dict)       # field voltage of each machine (0 for a classical model)


class TsaEquivalent:
    """Advance the TSA equivalent one exchange interval at a time (see module docstring).

    eq: Equivalent (hil.reduce.equivalent). dt_s: TSA integration step. excitation/pss/load_model: as
    hil.grid.tsa.TransientSimulator (defaults from the equivalent's options)."""

    def __init__(self, eq, dt_s: float | None = None, excitation: str | None = None, pss: str | None = None,
                 interface: str = "voltage"):
        if interface not in ("voltage", "current"):
            raise ReductionError(f"interface={interface!r}; allowed 'voltage' (V_b imposed), 'current' (i_b injected)")
        self.eq = eq
        self.interface = interface
        ids = list(eq.retained)
        nb = len(eq.boundary)
        self.boundary = list(eq.boundary)
        self.inner = ids[nb:]
        Y = np.asarray(eq.y_red, dtype=complex)
        self.y_bb, self.y_br = Y[:nb, :nb], Y[:nb, nb:]
        self.y_rb = Y[nb:, :nb]
        opts = eq.tsa_options
        v0 = np.asarray(eq.v0, dtype=complex)
        self.vb0 = v0[:nb].copy()
        if interface == "voltage":
            net, v_start = Network(Y[nb:, nb:], self.inner, eq.base_mva, eq.f_hz), v0[nb:]
        else:
            net, v_start = Network(Y, ids, eq.base_mva, eq.f_hz), v0
        ms, s = _machines(eq)
        self.sim = TransientSimulator(net, ms, _loads(eq), v_start, s, dt_s=dt_s or opts.get("dt_s", 0.001),
                                      excitation=excitation or opts.get("excitation", "case"),
                                      pss=pss or opts.get("pss", "case"))
        self.y_fdne0 = eq.y_fdne_f0()          # hil.reduce.equivalent.fdne_admittance_f0: the EMT's function too
        self._vb = self.vb0.copy()
        self.ib0 = self.y_bb @ self.vb0 + self.y_br @ v0[nb:]      # power-flow boundary current
        self._ib = self.ib0.copy()
        self.sim.set_injections(self._inj(self.vb0) if interface == "voltage" else self._inj_current(self.ib0))

    def _inj_current(self, ib):
        return {b: complex(x) for b, x in zip(self.boundary, ib)}

    def _inner_voltages(self) -> np.ndarray:
        V = self.sim.bus_voltages()
        return V if self.interface == "voltage" else V[len(self.boundary):]

    def _inj(self, vb):
        c = -self.y_rb @ vb
        return {b: complex(x) for b, x in zip(self.inner, c)}

    def _vb_array(self, v_boundary) -> np.ndarray:
        if isinstance(v_boundary, dict):
            missing = [b for b in self.boundary if b not in v_boundary]
            if missing:
                raise ReductionError(f"boundary voltages missing for buses {missing} (need {self.boundary})")
            return np.array([complex(v_boundary[b]) for b in self.boundary])
        v = np.asarray(v_boundary, dtype=complex).reshape(-1)
        if v.size != len(self.boundary):
            raise ReductionError(f"{v.size} boundary voltages given, need {len(self.boundary)} ({self.boundary})")
        return v

    def boundary_current(self, v_boundary=None) -> np.ndarray:
        """i_b = Y_bb V_b + Y_br V_r (system pu, into the external area) at the present state."""
        vb = self._vb if v_boundary is None else self._vb_array(v_boundary)
        return self.y_bb @ vb + self.y_br @ self._inner_voltages()

    def norton_current(self, v_boundary=None) -> np.ndarray:
        """I_N = i_b - Y_fdne(f0) V_b (system pu)."""
        vb = self._vb if v_boundary is None else self._vb_array(v_boundary)
        return self.boundary_current(vb) - self.y_fdne0 @ vb

    def advance(self, v_boundary, dt_s: float, i_boundary=None, result: bool = True) -> ExchangeResult | None:
        """Over the next dt_s seconds: interface "voltage": impose the boundary voltages (dict bus -> complex pu, or
        array in boundary order); "current": inject the boundary currents i_boundary (same forms; current from the
        study area into the external network; v_boundary is then not used). Integrate; returns the state at the end
        of the interval (result=False: nothing; norton_now() is what the exchange needs)."""
        if self.interface == "voltage":
            vb = self._vb_array(v_boundary)
            self._vb = vb
            self.sim.set_injections(self._inj(vb))
        else:
            if i_boundary is None:
                raise ReductionError("interface 'current' needs the boundary currents (i_boundary)")
            self._ib = self._vb_array(i_boundary)
            self.sim.set_injections(self._inj_current(self._ib))
        self.sim.advance(dt_s=dt_s)
        if self.interface == "current":
            self._vb = self.sim.bus_voltages()[:len(self.boundary)].copy()
        return self.result() if result else None

    def norton_now(self, y_fdne=None) -> np.ndarray:
        """I_N at the present state, in boundary order (system pu): what result().i_norton_pu holds, without the rest.
        y_fdne: the N x N Y_fdne(f0) the EMT uses now (after an FDNE update: the boundary message's y_fdne_pu), so
        that the passive part is subtracted exactly once; None: the equivalent's own, y_fdne0."""
        ib = self.boundary_current() if self.interface == "voltage" else self._ib
        return ib - (self.y_fdne0 if y_fdne is None else y_fdne) @ self._vb

    def result(self) -> ExchangeResult:
        ib = self.boundary_current() if self.interface == "voltage" else self._ib
        iN = ib - self.y_fdne0 @ self._vb
        V = self._inner_voltages()
        st = self.sim.machine_states()
        return ExchangeResult(self.sim.t_s, dict(zip(self.boundary, map(complex, iN))),
                              dict(zip(self.boundary, map(complex, ib))),
                              {b: complex(v) for b, v in zip(self.inner, V)},
                              *({n: d[key] for n, d in st.items()} for key in ("omega_pu", "delta_rad", "pe_pu",
                                                                               "efd_pu")))

    # events on retained buses
    def apply_event(self, ev: dict):
        """Event dict as hil.grid.tsa (fault / clear_fault / load_step) on a retained non-boundary bus."""
        b = ev.get("bus")
        if b is not None and b in self.boundary:
            raise ReductionError(f"event on boundary bus {b}: the boundary voltage is imposed by EMT; apply it there")
        if b is not None and b not in self.inner:
            raise ReductionError(f"event bus {b} is not retained in the equivalent (retained: {self.inner}); add it "
                                 f"to retained_buses in the reduction config")
        if ev.get("type") in ("trip_line", "trip_branch"):
            raise ReductionError("branch trips inside the reduced external area are not representable")
        self.sim.apply_event(ev)

    def apply_fault(self, bus, r_pu: float = 0.0, x_pu: float = 0.0):
        self.apply_event({"type": "fault", "bus": bus, "r_pu": r_pu, "x_pu": x_pu})

    def clear_fault(self, bus=None):
        self.sim.clear_fault(bus)


def reduced_simulator(eq, case, dt_s: float = 0.001, **kw) -> TransientSimulator:
    """The reduced model with the study area in the TSA too: Network over retained buses + study-area buses (the
    case's study-area branches, shunts, loads and wind farms), aggregated machines, ZIP loads at retained buses."""
    ids = list(eq.retained) + list(eq.study)
    idx = {b: i for i, b in enumerate(ids)}
    n = len(ids)
    Y = np.zeros((n, n), dtype=complex)
    nr = len(eq.retained)
    Y[:nr, :nr] = np.asarray(eq.y_red)
    base = case.base_mva
    S = set(eq.study)
    stamps = []
    for br in case.branches:
        if not br.in_service or not (br.from_bus in S or br.to_bus in S):
            continue
        ys = 1.0 / complex(br.r_pu, br.x_pu)
        tap = br.ratio * np.exp(1j * np.deg2rad(br.shift_deg))
        bc = 1j * br.b_pu / 2.0
        st = np.array([[(ys + bc) / (tap * np.conj(tap)), -ys / np.conj(tap)], [-ys / tap, ys + bc]])
        i, j = idx[br.from_bus], idx[br.to_bus]
        Y[np.ix_([i, j], [i, j])] += st
        stamps.append((br.from_bus, br.to_bus, st))
    for b in case.buses:
        if b.id in S and (b.gs_mw or b.bs_mvar):
            Y[idx[b.id], idx[b.id]] += complex(b.gs_mw, b.bs_mvar) / base
    loads = _loads(eq)
    loads += [LoadSpec(ld.bus, ld.p_mw, ld.q_mvar, ld.zip_p, ld.zip_q) for ld in case.loads if ld.bus in S]
    loads += [LoadSpec(w.bus, -w.p_mw, -w.q_mvar, w.zip, w.zip) for w in case.wind_farms if w.bus in S]
    v0 = np.r_[np.asarray(eq.v0, dtype=complex), [complex(eq.v_study[b]) for b in eq.study]]
    ms, s = _machines(eq)
    opts = dict(excitation=eq.tsa_options.get("excitation", "case"), pss=eq.tsa_options.get("pss", "case"))
    opts.update(kw)
    return TransientSimulator(Network(Y, ids, base, eq.f_hz, stamps), ms, loads, v0, s, dt_s=dt_s, **opts)
