"""Partition of a case into study area, boundary and external area, and the passive external network.

Definitions (docs/reduction.md):
- study area S: the buses named in the config (modelled in detail by the EMT node);
- boundary buses B: buses outside S with a branch into S (ports of the FDNE, in ascending id order unless the config
  orders them); everything attached to a boundary bus (loads, shunts, machines, other branches) is external;
- external area E: all buses outside S. A branch belongs to the study area iff at least one end is in S.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hil.grid.case import Case


class ReductionError(ValueError):
    """A reduction input is invalid; the message names the item and a fix."""


@dataclass
class Partition:
    study: list                 # study-area bus ids
    boundary: list              # boundary bus ids (FDNE port order)
    external: list              # all external bus ids (boundary included), case order
    retained: list              # extra retained external buses (not boundary), e.g. monitored / fault buses
    study_branches: list = field(default_factory=list)     # Branch objects with an end in the study area
    external_branches: list = field(default_factory=list)  # Branch objects fully in the external area


def partition(case: Case, study_buses, retained_buses=(), boundary_order=None) -> Partition:
    """Split `case` by the study-area bus list; boundary buses follow from the topology."""
    ids = case.bus_ids()
    S = set(int(b) for b in study_buses)
    unknown = sorted(S - set(ids))
    if unknown:
        raise ReductionError(f"study-area buses {unknown} are not in case {case.name!r} (buses {ids})")
    if not S:
        raise ReductionError("study_area.buses is empty: name at least one study-area bus")
    sb, eb, B = [], [], set()
    for br in case.branches:
        if not br.in_service:
            continue
        fin, tin = br.from_bus in S, br.to_bus in S
        if fin or tin:
            sb.append(br)
            if fin != tin:
                B.add(br.to_bus if fin else br.from_bus)
        else:
            eb.append(br)
    if not B:
        raise ReductionError(f"study area {sorted(S)} has no branch to the rest of case {case.name!r}: no boundary")
    if boundary_order:
        bo = [int(b) for b in boundary_order]
        if set(bo) != B:
            raise ReductionError(f"boundary_order {bo} differs from the topological boundary {sorted(B)}")
        boundary = bo
    else:
        boundary = sorted(B)
    for g in case.generators:
        if g.in_service and g.bus in S:
            raise ReductionError(f"generator {g.name} at bus {g.bus} is inside the study area; the study area holds "
                                 f"only the EMT-modelled part (wind farm, PCC): remove bus {g.bus} from study_area.buses")
    retained = []
    for b in retained_buses:
        b = int(b)
        if b not in ids:
            raise ReductionError(f"retained bus {b} is not in case {case.name!r}")
        if b in S:
            raise ReductionError(f"retained bus {b} is in the study area; retained buses are external buses")
        if b not in B and b not in retained:
            retained.append(b)
    external = [b for b in ids if b not in S]
    return Partition(sorted(S), boundary, external, retained, sb, eb)


# ---------------------------------------------------------------------------------------------- passive elements
def machine_impedance_pu(machine: dict, base_mva: float) -> complex:
    """Stator impedance the machine shows at network frequency when its EMF is shorted, system pu:
    ra + j x''d (GENROU), ra + j x'd (two-axis, classical)."""
    mscale = float(machine.get("mbase_mva", base_mva)) / base_mva
    model = machine.get("model", "genrou")
    ra = float(machine.get("ra_pu", 0.0) or 0.0)
    x = float(machine["xd2_pu"]) if model in ("genrou", "sixth_order") else float(machine["xd1_pu"])
    return complex(ra, x) / mscale


@dataclass
class Shunt:
    """Passive shunt at a bus. kind: 'rl' (series r + j x w/w0), 'rc' (series r - j x w0/w), 'gb' (g + j b w/w0)."""
    bus: int
    kind: str
    r: float = 0.0
    x: float = 0.0
    g: float = 0.0
    b: float = 0.0
    what: str = ""

    def admittance(self, w_ratio):
        """Admittance (system pu) at w/w0 = w_ratio (scalar or array)."""
        w_ratio = np.asarray(w_ratio, dtype=float)
        if self.kind == "rl":
            return 1.0 / (self.r + 1j * self.x * w_ratio)
        if self.kind == "rc":
            return 1.0 / (self.r - 1j * self.x / w_ratio)
        return self.g + 1j * self.b * w_ratio


REACTOR_R_OVER_X = 0.01   # series resistance given to shunt reactors so the admittance stays finite at DC


def passive_shunts(case: Case, v_pu: dict, buses) -> list:
    """Loads (as impedances at the power-flow voltage), bus shunts and machines (stator impedance) at `buses`."""
    bs = set(buses)
    base = case.base_mva
    out = []
    for ld in case.loads:
        if ld.bus not in bs or (ld.p_mw == 0 and ld.q_mvar == 0):
            continue
        vm2 = abs(v_pu[ld.bus]) ** 2
        z = vm2 / (complex(ld.p_mw, -ld.q_mvar) / base)   # Z = |V|^2 / conj(S)
        if z.imag >= 0:
            out.append(Shunt(ld.bus, "rl", r=z.real, x=z.imag, what="load"))
        else:
            out.append(Shunt(ld.bus, "rc", r=z.real, x=-z.imag, what="load"))
    for b in case.buses:
        if b.id not in bs or not (b.gs_mw or b.bs_mvar):
            continue
        g, bb = b.gs_mw / base, b.bs_mvar / base
        if bb >= 0:
            out.append(Shunt(b.id, "gb", g=g, b=bb, what="shunt"))
        else:
            x = 1.0 / -bb
            out.append(Shunt(b.id, "rl", r=REACTOR_R_OVER_X * x, x=x, what="reactor"))
            if g:
                out.append(Shunt(b.id, "gb", g=g, what="shunt"))
    for gen in case.generators:
        if gen.in_service and gen.bus in bs:
            z = machine_impedance_pu(gen.machine, base)
            out.append(Shunt(gen.bus, "rl", r=z.real, x=z.imag, what=f"machine {gen.name}"))
    return out


def branch_stamp(br, w_ratio, distributed: bool = True) -> np.ndarray:
    """2x2 admittance stamp (from, to) of a branch at angular-frequency ratio w/w0. Lines with charging are exact
    distributed-parameter two-ports (Y = [[Yc coth(th), -Yc csch(th)], ...], th = sqrt(Z Y)) unless distributed=False
    (pi section). Transformers: series r + j x w/w0 with the off-nominal tap (MATPOWER convention)."""
    w_ratio = np.asarray(w_ratio, dtype=float)
    z = br.r_pu + 1j * br.x_pu * w_ratio
    ysh = 1j * br.b_pu * w_ratio
    tap = br.ratio * np.exp(1j * np.deg2rad(br.shift_deg))
    if distributed and br.b_pu > 0 and br.kind == "line":
        th = np.sqrt(z * ysh)
        yc = np.sqrt(ysh / z)
        yser = yc / np.sinh(th)                 # equivalent series admittance of the exact pi
        yend = yc * np.tanh(th / 2.0)           # each end shunt
    else:
        yser = 1.0 / z
        yend = ysh / 2.0
    st = np.array([[(yser + yend) / (tap * np.conj(tap)), -yser / np.conj(tap)],
                   [-yser / tap, yser + yend]])
    return np.moveaxis(st, (0, 1), (-2, -1))    # (..., 2, 2)


class PassiveExternal:
    """The external area with every source deactivated, as a frequency-dependent multi-port seen from the boundary."""

    def __init__(self, case: Case, part: Partition, v_pu: dict, distributed: bool = True):
        self.case = case
        self.part = part
        self.f0_hz = case.f_hz
        self.distributed = distributed
        self.buses = list(part.external)
        self.idx = {b: i for i, b in enumerate(self.buses)}
        self.shunts = passive_shunts(case, v_pu, self.buses)
        self.bpos = [self.idx[b] for b in part.boundary]
        self.epos = [i for i in range(len(self.buses)) if i not in set(self.bpos)]

    def ybus(self, f_hz) -> np.ndarray:
        """External-area bus admittance matrices at frequencies f_hz, shape (F, n, n), system pu."""
        w = np.maximum(np.atleast_1d(np.asarray(f_hz, dtype=float)), 1e-6) / self.f0_hz
        n = len(self.buses)
        Y = np.zeros((w.size, n, n), dtype=complex)
        for br in self.part.external_branches:
            i, j = self.idx[br.from_bus], self.idx[br.to_bus]
            st = branch_stamp(br, w, self.distributed)
            Y[:, i, i] += st[:, 0, 0]; Y[:, i, j] += st[:, 0, 1]
            Y[:, j, i] += st[:, 1, 0]; Y[:, j, j] += st[:, 1, 1]
        for sh in self.shunts:
            k = self.idx[sh.bus]
            Y[:, k, k] += sh.admittance(w)
        return Y

    def admittance(self, f_hz, chunk: int = 4096) -> np.ndarray:
        """Boundary admittance matrix Y(j 2 pi f) (system pu), shape (len(f), N, N); current into the external area."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        out = np.zeros((f.size, len(self.bpos), len(self.bpos)), dtype=complex)
        b, e = self.bpos, self.epos
        for s in range(0, f.size, chunk):
            Y = self.ybus(f[s:s + chunk])
            if e:
                out[s:s + chunk] = Y[:, b][:, :, b] - Y[:, b][:, :, e] @ np.linalg.solve(Y[:, e][:, :, e], Y[:, e][:, :, b])
            else:
                out[s:s + chunk] = Y[:, b][:, :, b]
        return out
