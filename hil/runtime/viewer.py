"""Views in rerun: live from the bus (`hil view --live`, `hil run --view`) or from a recording (`hil view FILE.mcap`).

rerun cannot plot msgpack MCAP channels itself, so messages are converted here into scalar time series, one entity
per curve, grouped by panel (entity path = panel/curve), on the timeline `sim_time` (the messages' t_s):

  /rotor_speed/<wtg>, /rotor_speed/<wtg>_ref, /rotor_speed/limit_1.25   rotor speed [pu] with the 1.25 pu limit
  /active_power/<wtg>, /active_power/<wtg>_rated                        P_e [MW] with the rating
  /pitch/<wtg>, /pitch/<wtg>_cmd ; /pitch_rate/<wtg>                    pitch [deg] and its rate [deg/s]
  /mech_torque/<wtg> ; /voltage/<wtg>_pcc, /voltage/<wtg>_boundary      T_mech [pu]; voltages [pu]
  /str_gains/<wtg>_kp|ki|kd ; /str_model/<wtg>_a1|a2|b1|b2               controller telemetry
  /tsa_speed/<machine>, /tsa_voltage/bus<id>                            TSA machine speeds, retained-bus voltages
  /timing/<node>/<figure>                                               latency, lateness, stale inputs, misses
  /other/<node>/<signal>/<field>                                        every other numeric field

Batched with send_columns (every `flush_s`, 20-50 ms live); never called from a real-time loop.
"""
from __future__ import annotations

import math
import queue
import time

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from hil.runtime import mcapio, wire
from hil.validate import Field as Spec
from hil.runtime.node import NodeBase

TIMELINE = "sim_time"
OMEGA_LIMIT_PU = 1.25
PANELS = [
    ("rotor_speed", "Rotor speed [pu] (limit 1.25)"), ("active_power", "Active power [MW]"),
    ("pitch", "Pitch angle [deg]"), ("pitch_rate", "Pitch rate [deg/s]"), ("mech_torque", "Mechanical torque [pu]"),
    ("voltage", "PCC and boundary voltage [pu]"), ("tsa_speed", "TSA machine speeds [pu]"),
    ("tsa_voltage", "Retained-bus voltages [pu]"),
    ("str_gains", "Controller gains"), ("str_model", "Identified model"), ("timing", "Timing per node"),
]
TIMING_FIELDS = ("latency_us_p50", "latency_us_p99", "lateness_us_p99", "compute_us_p99", "stale_inputs",
                 "deadline_misses")


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(rrb.Grid(*[rrb.TimeSeriesView(origin=f"/{p}", name=name) for p, name in PANELS]),
                         collapse_panels=True)


class Converter:
    """Turns decoded bus messages into batched rerun scalar columns (plain class: no bus here)."""

    def __init__(self, rec: rr.RecordingStream):
        self.rec = rec
        self.buf: dict[str, tuple[list, list]] = {}
        self._last_pitch: dict[str, tuple[float, float]] = {}
        self.samples: dict[str, int] = {}
        self._last_limit_t = None

    def _put(self, entity: str, t_s: float, value) -> None:
        try:
            v = float(value)
        except (TypeError, ValueError):
            return
        if not math.isfinite(v):
            return
        ts, vs = self.buf.setdefault(entity, ([], []))
        ts.append(t_s)
        vs.append(v)

    def add(self, topic: str, msg: wire.Message) -> None:
        parts = topic.split("/")
        if len(parts) < 4:
            return
        node, signal = parts[2], "/".join(parts[3:])
        t, b = msg.t_s, msg.body
        if msg.type == "turbine":
            w = signal.rsplit("/", 1)[-1]
            self._put(f"/rotor_speed/{w}", t, b.get("omega_r_pu"))
            if t != self._last_limit_t:  # one limit sample per time, whatever the number of turbines
                self._put(f"/rotor_speed/limit_{OMEGA_LIMIT_PU}", t, OMEGA_LIMIT_PU)
                self._last_limit_t = t
            self._put(f"/active_power/{w}", t, b.get("p_e_mw"))
            self._put(f"/active_power/{w}_rated", t, b.get("rated_mw"))
            self._put(f"/pitch/{w}", t, b.get("pitch_deg"))
            self._put(f"/mech_torque/{w}", t, b.get("t_mech_pu"))
            self._put(f"/voltage/{w}_pcc", t, b.get("v_pcc_pu"))
            self._put(f"/voltage/{w}_boundary", t, b.get("v_b_mag_pu"))
            last = self._last_pitch.get(w)
            if last is not None and t > last[0]:
                self._put(f"/pitch_rate/{w}", t, (b["pitch_deg"] - last[1]) / (t - last[0]))
            self._last_pitch[w] = (t, b.get("pitch_deg", 0.0))
        elif msg.type == "pitch_cmd":
            self._put(f"/pitch/{signal.rsplit('/', 1)[-1]}_cmd", t, b.get("pitch_cmd_deg"))
        elif msg.type == "controller_telemetry":
            w = signal.rsplit("/", 1)[-1]
            self._put(f"/rotor_speed/{w}_ref", t, b.get("omega_ref_pu"))
            for g in ("kp", "ki", "kd"):
                self._put(f"/str_gains/{w}_{g}", t, b.get(g))
            for g in ("a1", "a2", "b1", "b2"):
                self._put(f"/str_model/{w}_{g}", t, b.get(g))
        elif msg.type == "tsa_machines":
            for n, w in zip(b["names"].split(","), b["speed_pu"]):
                self._put(f"/tsa_speed/{n.replace('+', '_')}", t, w)
            for n, pe, efd in zip(b["names"].split(","), b["p_e_pu"], b.get("efd_pu", ())):
                self._put(f"/tsa_pe/{n.replace('+', '_')}", t, pe)
                self._put(f"/tsa_efd/{n.replace('+', '_')}", t, efd)
        elif msg.type == "tsa_buses":
            for n, v in zip(b["names"].split(","), b["v_mag_pu"]):
                self._put(f"/tsa_voltage/bus{n}", t, v)
        elif msg.type == "stats":
            for f in TIMING_FIELDS:
                self._put(f"/timing/{node}/{f}", t, b.get(f))
        else:
            root = f"/tsa/{signal}" if node == "tsa" else f"/other/{node}/{signal}"
            for f, v in b.items():
                if isinstance(v, np.ndarray) and v.ndim == 1 and v.size <= 64:
                    for i, x in enumerate(v):
                        self._put(f"{root}/{f}_{i}", t, x)
                elif isinstance(v, (int, float)) and not isinstance(v, bool):
                    self._put(f"{root}/{f}", t, v)

    def flush(self) -> None:
        for entity, (ts, vs) in self.buf.items():
            if not ts:
                continue
            self.rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(ts))],
                                  columns=rr.Scalars.columns(scalars=np.asarray(vs)))
            self.samples[entity] = self.samples.get(entity, 0) + len(ts)
            ts.clear()
            vs.clear()


def open_stream(sink: str, path: str | None = None, web_port: int = 9090) -> rr.RecordingStream:
    """A rerun recording stream with the blueprint: sink 'save' (an .rrd file), 'spawn' (a viewer window) or 'web'."""
    rec = rr.RecordingStream("hil-cosim")
    bp = blueprint()
    if sink == "save":
        rec.save(path, default_blueprint=bp)
    elif sink == "spawn":
        rec.spawn(default_blueprint=bp)
    elif sink == "web":
        uri = rec.serve_grpc(default_blueprint=bp)
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
    else:
        raise ValueError(f"sink must be save, spawn or web, not {sink!r}")
    return rec


def convert(mcap_path, rrd_path) -> dict[str, int]:
    """Convert a recording into an .rrd with the blueprint; return samples per entity."""
    rec = open_stream("save", str(rrd_path))
    conv = Converter(rec)
    n = 0
    for topic, _, msg in mcapio.iter_messages(mcap_path):
        conv.add(topic, msg)
        n += 1
        if n % 50_000 == 0:
            conv.flush()
    conv.flush()
    rec.flush()
    rec.disconnect()
    return conv.samples


class ViewerNode(NodeBase):
    """Live view: subscribes to hil/<run>/**, converts in batches every flush_s, streams to rerun."""

    KIND = "viewer"
    BUS_MODE = "client"    # everything through the router (NodeBase.BUS_MODE)
    PARAMS = {
        "sink": Spec(str, "spawn", "spawn: a viewer window; web: rerun's web viewer (docker); save: an .rrd file",
                     choices=("spawn", "web", "save")),
        "path": Spec(str, "recordings/live.rrd", "the .rrd file for sink = save"),
        "web_port": Spec(int, 9090, "web viewer port for sink = web", lo=1, hi=65535),
        "flush_s": Spec(float, 0.033, "batching period [s] (20-50 ms)", lo=0.005, hi=1.0),
    }

    @classmethod
    def reads(cls, name, params, cfg):
        return {"**": None}   # every key but the exchange's (their copies come in the loop nodes' taps)

    def run(self, rt) -> None:
        p = self.params
        self.rec = open_stream(p["sink"], p["path"], p["web_port"])
        conv = Converter(self.rec)
        q: queue.SimpleQueue = queue.SimpleQueue()
        rt.bus.subscribe_raw(f"hil/{self.ctx.run_id}/**", lambda s: q.put((str(s.key_expr), s.payload.to_bytes())))
        rt.declare_ready()
        rt.stats.state = "run"
        next_flush = time.monotonic() + p["flush_s"]
        while not (rt.stop.is_set() or (rt.run_over.is_set() and q.empty())):
            try:
                topic, payload = q.get(timeout=0.01)
                try:
                    msg = wire.decode(payload)
                except wire.WireError as e:
                    if e.reason != "unknown_type":
                        continue
                    msg = wire.decode_unchecked(payload)
                conv.add(topic, msg)
                rt.stats.steps += 1
            except queue.Empty:
                pass
            except Exception:  # a malformed sample must not end the view
                continue
            if time.monotonic() >= next_flush:
                conv.flush()
                next_flush = time.monotonic() + p["flush_s"]
        conv.flush()

    def close(self) -> None:
        rec = getattr(self, "rec", None)
        if rec is not None:
            rec.flush()
            rec.disconnect()


def rrd_entity_counts(path) -> dict[str, int]:
    """Samples per entity in an .rrd (read back with rerun's chunk API)."""
    from rerun.chunk import RrdReader

    out: dict[str, int] = {}
    for ch in RrdReader(str(path)).stream():
        if ch.is_static:
            continue
        ent = ch.entity_path() if callable(ch.entity_path) else ch.entity_path
        n = ch.num_rows() if callable(ch.num_rows) else ch.num_rows
        out[str(ent)] = out.get(str(ent), 0) + n
    return out
