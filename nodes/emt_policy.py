"""The EMT node's policies: what it does with late, lost, refused or swapped inputs, as plain objects (no bus).

- FdneSwap: the FDNE models in use, an FDNE update swapped in mid-run (checked against the model's structure), and
  the 60 Hz admittance the TSA must subtract (one boundary admittance for both nodes, docs/cosim.md).
- NortonSupply: the Norton currents of each exchange: the TSA's reply (corrected after a swap), held while the TSA
  is late, the fixed equivalent (initial power-flow currents) after tsa_fallback_s without a reply.
- PitchSupervisor: one turbine's pitch command: the controller node's (clamped to the servo's range), or the local
  safety controller's while that node is lost or silent for safety_timeout_s.

nodes/emt.py wires them to the bus; tests/test_emt_policy.py drives them step by step without one. Each reports what
it did through the two callables it is given: event(level, code, text) and reject(reason, rel_key, detail).
"""
from __future__ import annotations

import numpy as np

from hil.runtime.messages import phasor_rows as _rows
from hil.runtime.messages import rows_phasor as _cplx

VB_KEPT = 16   # boundary voltages sent in the last this many exchanges, for the correction of a late reply


def _ignore(*_args) -> None:
    pass


def fdne_rows(body: dict, bus_of: dict[int, str]) -> dict:
    """Per-boundary coefficient dicts of hil.emt.StudyArea.set_fdne from one FDNE model (a, b (n+1, N, N)), by
    hil.reduce's Fdne.emt_port_coeffs with the bus ids renamed to study-area boundary names (bus_of)."""
    from hil.reduce.equivalent import Fdne

    ports = [int(p) for p in body["ports"].split(",")]
    fd = Fdne(0.0, ports, body["a"], body["b"])
    rows = {}
    for bus in ports:
        c = fd.emt_port_coeffs(bus)
        for key in ("b_mutual", "b0_mutual"):
            if key in c:
                c[key] = {bus_of[int(q)]: v for q, v in c[key].items()}
        rows[bus_of[bus]] = c
    return rows


class FdneSwap:
    """The FDNE models fetched at start and every update swapped in since, with their admittance at f0.

    An update (fdne_status with updated = true) is looked at once per status step. It is refused (counted, nothing
    reshaped, resized or half applied) when `index` is not one of the FDNEs fetched at start ('out_of_range') or
    a / b do not have that FDNE's shapes (sections S, order M, ports N: 'bad_shape'). An accepted one changes
    Y_fdne(f0), which the EMT then sends with every boundary message (y_rows) so the TSA's I_N = i_b - Y_fdne(f0) V_b
    subtracts the passive part the EMT now carries; and the fixed equivalent's currents follow:
    i_b0 - Y_new V_b0 = I_N0 + (Y_old - Y_new) V_b0."""

    def __init__(self, bodies: list[dict], ports: list[int], v_b0, f0_hz: float, bus_of: dict[int, str],
                 i_norton0: dict[str, complex], fdne_name: str = "fdne", reject=_ignore):
        from hil.reduce.equivalent import Fdne, fdne_admittance_f0

        self.bus_of, self.i_norton0, self.reject = bus_of, dict(i_norton0), reject
        self.rel = f"{fdne_name}/status"
        self.structure = {int(b["index"]): (b["ports"], np.shape(b["a"]), np.shape(b["b"])) for b in bodies}
        self.in_use = {int(b["index"]): Fdne(b["dt_s"], b["ports"].split(","), b["a"], b["b"]) for b in bodies}
        self.y_ports, self.f0_hz, self.v_b0 = [int(p) for p in ports], f0_hz, v_b0
        self.y0 = fdne_admittance_f0(self.in_use.values(), self.y_ports, f0_hz)   # the TSA computes the same
        self.y_rows = None            # Y_fdne(f0) as [re, im] rows, sent from the first update on
        self.y_from = [(0, self.y0)]  # (first step, Y_fdne(f0)) of every FDNE in use since the start
        self.vb_sent: dict[int, tuple] = {}   # k % VB_KEPT -> (k, V_b sent at step k)
        self.applied_k = None         # the status step whose update was last looked at
        self.i_norton_fallback = dict(self.i_norton0)   # the fixed equivalent's currents for the FDNE in use

    def update_rows(self, st) -> dict | None:
        """The set_fdne rows of an update message, or None (counted) when it does not fit the model fetched at start."""
        idx, a, b = st.body["index"], st.body["a"], st.body["b"]     # present when updated (wire: requires)
        if idx not in self.structure:
            self.reject("out_of_range", self.rel, f"FDNE update for index {idx}, the equivalent has "
                        f"{sorted(self.structure)}")
            return None
        ports, a_shape, b_shape = self.structure[idx]
        if np.shape(a) != a_shape or np.shape(b) != b_shape:
            self.reject("bad_shape", self.rel, f"FDNE update a {np.shape(a)}, b {np.shape(b)}; the model in use has "
                        f"a {a_shape}, b {b_shape}")
            return None
        try:
            return fdne_rows({"ports": ports, "a": a, "b": b}, self.bus_of)
        except (ValueError, ArithmeticError) as e:
            self.reject("handler", self.rel, f"FDNE update refused: {type(e).__name__}: {e}")
            return None

    def take(self, st, k: int) -> dict | None:
        """The rows to swap into the study area at step k for the status message st (None: nothing to swap)."""
        if st is None or not st.body["updated"] or st.k == self.applied_k:
            return None
        self.applied_k = st.k          # looked at once, applied or refused
        rows = self.update_rows(st)
        if rows:
            self.admittance_update(k, st.body)
        return rows or None

    def admittance_update(self, k: int, body: dict) -> None:
        """An accepted update, in use from step k: the new Y_fdne(f0) and the fixed equivalent's currents."""
        from hil.reduce.equivalent import Fdne, fdne_admittance_f0

        idx = int(body["index"])
        old = self.in_use[idx]
        self.in_use[idx] = Fdne(old.dt_s, old.ports, body["a"], body["b"])
        y = fdne_admittance_f0(self.in_use.values(), self.y_ports, self.f0_hz)
        self.y_rows = _rows(y)
        self.y_from.append((k, y))
        di = (self.y0 - y) @ self.v_b0
        self.i_norton_fallback = {self.bus_of[p]: self.i_norton0[self.bus_of[p]] + complex(d)
                                  for p, d in zip(self.y_ports, di)}

    def remember_vb(self, k: int, v_b) -> None:
        """The boundary voltages sent at step k (TSA port order), for correction()."""
        self.vb_sent[k % VB_KEPT] = (k, v_b)

    def correction(self, k_reply: int):
        """(Y_fdne(f0) the TSA subtracted in its reply to step k_reply - the one in use now) V_b(k_reply), per port
        (TSA order), or None when they are the same (no update in between: the reply is used as it is). The reply
        the first step with a new FDNE uses (and one held over an update) was computed for the old FDNE; without
        this its (Y_new - Y_old) V_b would be counted twice during the exchange latency."""
        if len(self.y_from) == 1:
            return None
        y_then = next(y for k0, y in reversed(self.y_from) if k0 <= k_reply)
        if y_then is self.y_from[-1][1]:
            return None
        kv = self.vb_sent.get(k_reply % VB_KEPT)
        if kv is None or kv[0] != k_reply:          # a reply older than VB_KEPT steps (realtime): the newest V_b
            kv = max(self.vb_sent.values(), key=lambda e: e[0])
        return (y_then - self.y_from[-1][1]) @ kv[1]


class NortonSupply:
    """The Norton currents the study area's boundaries get at each exchange.

    The TSA's reply is used as it comes (corrected for an FDNE swap since it was computed), held while the TSA is
    late, and replaced by the fixed equivalent (the initial power-flow currents for the FDNE in use) once no fresh
    reply came for tsa_fallback_s of simulated time; the TSA's next reply ends the fallback. A reply with the wrong
    number of ports is refused once (counted) and the last good one held."""

    def __init__(self, tsa_name: str, port_order: list[str], fallback_s: float, swap: FdneSwap, event=_ignore,
                 reject=_ignore):
        self.tsa, self.port_order, self.fallback_s, self.swap = tsa_name, list(port_order), fallback_s, swap
        self.event, self.reject = event, reject
        self.rel = f"{tsa_name}/norton"
        self.good = None           # the last reply of the right shape
        self.bad_k = None          # the step of the last refused reply (counted once)
        self.last_k, self.last_t = -1, 0.0   # the last fresh reply's step, and when it came [s]
        self.fallback = False

    def currents(self, nort, t_s: float) -> dict[str, complex] | None:
        """{boundary: I_N [pu]} for this exchange from the newest reply `nort` (None before the first one)."""
        if nort is not None and np.shape(nort.body["i_norton_pu"]) != (len(self.port_order), 2):
            if nort.k != self.bad_k:
                self.bad_k = nort.k
                self.reject("bad_shape", self.rel, f"i_norton_pu shape {np.shape(nort.body['i_norton_pu'])}, the "
                            f"boundary has {len(self.port_order)} ports")
            nort = self.good
        elif nort is not None:
            self.good = nort
        fresh = nort is not None and nort.k != self.last_k
        if fresh:
            self.last_k, self.last_t = nort.k, t_s
            if self.fallback:
                self.fallback = False
                self.event("warning", "tsa_back", f"TSA node '{self.tsa}' answers again at {t_s:.3f} s")
        elif not self.fallback and t_s - self.last_t > self.fallback_s and t_s > self.fallback_s:
            self.fallback = True   # held long enough: fall back to the fixed (power-flow) equivalent
            self.event("error", "tsa_fallback", f"no Norton currents from '{self.tsa}' for "
                       f"{t_s - self.last_t:.3f} s: fixed equivalent (initial Norton currents)")
        if self.fallback:
            return dict(self.swap.i_norton_fallback)
        if nort is None:
            return None
        i_n = _cplx(nort.body["i_norton_pu"])    # fresh, or held while the TSA is late or lost
        di = self.swap.correction(nort.k)
        if di is not None:
            i_n = i_n + di
        return {b: complex(v) for b, v in zip(self.port_order, i_n)}


class PitchSupervisor:
    """One turbine's pitch command [deg]: the controller node's, or the local safety controller's.

    A command outside the servo's angle range is clamped and flagged (an event at most once a second). No fresh
    command for safety_timeout_s of simulated time, or the controller node lost, switches to the local controller
    (reset at the switch; it sees the measurements the remote one would have seen); the controller's next fresh
    command while it is alive hands back (the servo's rate limit makes the change smooth)."""

    def __init__(self, wtg: str, controller_name: str, safety, safety_name: str, timeout_s: float,
                 limits_deg: tuple[float, float], initial_deg: float, event=_ignore):
        self.wtg, self.controller, self.safety, self.safety_name = wtg, controller_name, safety, safety_name
        self.timeout_s, self.limits_deg, self.event = timeout_s, limits_deg, event
        self.cmd_deg = float(initial_deg)
        self.safety_on = False
        self.last_k, self.last_t = -1, 0.0    # the last fresh command's step, and when it came [s]
        self.clamped = 0
        self._last_clamp_event_t = -1e9

    def take(self, m, t_s: float, controller_lost: bool) -> None:
        """The newest command message m (None before the first) at simulated time t_s."""
        fresh = m is not None and m.k != self.last_k
        if fresh:
            self.last_k, self.last_t = m.k, t_s
        gone = controller_lost or t_s - self.last_t > self.timeout_s
        if self.safety_on and fresh and not controller_lost:
            self.safety_on = False
            self.event("warning", "safety_pitch_off", f"{self.wtg}: controller '{self.controller}' back at {t_s:.3f} s")
        elif not self.safety_on and gone and t_s > self.timeout_s:
            self.safety_on = True
            self.safety.reset()
            self.event("error", "safety_pitch_on", f"{self.wtg}: no command from '{self.controller}' for "
                       f"{t_s - self.last_t:.3f} s; local {self.safety_name} pitch control")
        if fresh and not self.safety_on:
            self.cmd_deg = self.clamp(m.body["pitch_cmd_deg"], t_s)

    def clamp(self, cmd_deg: float, t_s: float) -> float:
        lo, hi = self.limits_deg
        if lo <= cmd_deg <= hi:
            return cmd_deg
        self.clamped += 1
        if t_s - self._last_clamp_event_t >= 1.0:
            self._last_clamp_event_t = t_s
            self.event("warning", "command_clamped", f"{self.wtg}: pitch command {cmd_deg:.2f} deg outside "
                       f"[{lo}, {hi}] deg, clamped ({self.clamped} so far)")
        return min(max(cmd_deg, lo), hi)

    def local_step(self, meas: dict, t_s: float) -> None:
        """While the safety controller is on: its command for these measurements (the turbine message's fields)."""
        if self.safety_on:
            self.cmd_deg = float(self.safety.step(meas, t_now_s=t_s)["pitch_cmd_deg"])
