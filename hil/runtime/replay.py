"""Replaying recordings: on the bus with their original timing (`hil replay`), and as a clock node (`replay` kind)
that feeds recorded turbine measurements to a controller under test in lockstep (`hil regress`).
"""
from __future__ import annotations

import fnmatch
import json
import signal
import threading
import time

import msgpack
import numpy as np

from hil.runtime import bus as busmod
from hil.runtime import integrity, mcapio
from hil.validate import Field as Spec
from hil.validate import ValidationError as ConfigError
from hil.runtime.node import ClockNode, Input, Output


def _retarget(topic: str, payload: bytes, run_id: str | None) -> tuple[str, bytes]:
    """Move a recorded message to another run id (topic prefix and header `run`)."""
    if not run_id:
        return topic, payload
    parts = topic.split("/", 2)
    if len(parts) < 3 or parts[0] != "hil":
        return topic, payload
    new_topic = f"hil/{run_id}/{parts[2]}"
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
        if isinstance(obj, dict) and "run" in obj:
            obj["run"] = run_id
            payload = msgpack.packb(obj, use_bin_type=True)
    except Exception:
        pass  # not a valid message: replay it as it was recorded
    return new_topic, payload


def replay(path, bus_cfg: dict, speed: float = 1.0, asap: bool = False, topics: list[str] | None = None,
           loop: bool = False, run_id: str | None = None, stop: threading.Event | None = None,
           progress=None) -> dict:
    """Publish a recording's messages again with their original log-time spacing (scaled by 1/speed, or as fast as
    possible). Returns timing figures: count, inter-message timing error p50/p99/max [us], wall and recorded spans."""
    stop = stop or threading.Event()
    msgs = [(t, lt, data) for t, lt, data in mcapio.iter_messages(path, decode=False)
            if not topics or any(fnmatch.fnmatch(t, pat) for pat in topics)]
    if not msgs:
        raise mcapio.RecordingError(f"{path}: no messages match {topics or 'any topic'}")
    b = busmod.Bus(run_id or "replay", "replay", bus_cfg)
    if not asap:
        from hil.runtime import clock

        clock.lower_timer_slack()
    pubs: dict[str, object] = {}
    err_us: list[float] = []
    n = 0
    t_wall0 = time.monotonic_ns()
    try:
        while True:
            t0_log = msgs[0][1]
            start_ns = time.monotonic_ns()
            for topic, lt, data in msgs:
                if stop.is_set():
                    break
                topic, data = _retarget(topic, data, run_id)
                if not asap:
                    target = start_ns + int((lt - t0_log) / speed)
                    now = time.monotonic_ns()
                    while now < target:
                        time.sleep((target - now) / 1e9)
                        now = time.monotonic_ns()
                    err_us.append((now - target) / 1e3)
                pub = pubs.get(topic)
                if pub is None:
                    pub = pubs[topic] = b.session.declare_publisher(
                        topic, congestion_control=busmod.zenoh.CongestionControl.BLOCK, express=not asap)
                pub.put(data)
                n += 1
                if progress and n % 20000 == 0:
                    progress(n, len(msgs))
            if not loop or stop.is_set():
                break
    finally:
        time.sleep(0.2)
        b.close()
    wall_s = (time.monotonic_ns() - t_wall0) / 1e9
    span_s = (msgs[-1][1] - msgs[0][1]) / 1e9
    e = np.array(err_us) if err_us else np.zeros(1)
    return {"messages": n, "recorded_span_s": span_s, "wall_s": wall_s,
            "speedup_x": span_s / wall_s if wall_s > 0 else 0.0,
            "timing_error_us_p50": float(np.percentile(e, 50)), "timing_error_us_p99": float(np.percentile(e, 99)),
            "timing_error_us_max": float(e.max())}


class ReplayClockNode(ClockNode):
    """Clock node that replays a recording's turbine measurements step by step, in lockstep with the controller
    under test (name it like the recorded node, usually 'emt'). Its replies are recorded for `hil regress`."""

    KIND = "replay"
    PARAMS = {
        "path": Spec(str, None, "the recording (MCAP) whose measurements are replayed", required=True),
        "source": Spec(str, "emt", "recorded node whose turbine measurements are replayed"),
        "controller": Spec(str, "controller", "node answering with pitch commands"),
    }

    @classmethod
    def check_params(cls, params, source, section):
        """`path` names a recording whose summary can be read; errors in the common shape in [section]."""
        import os

        from hil.validate import check_value

        def unreadable(path) -> str | None:
            if not os.path.isfile(path):
                return "names no file"
            try:
                mcapio.channel_counts(path)
            except mcapio.RecordingError as e:
                return f"is not a readable recording ({str(e).removeprefix(f'{path}: ')})"
            except Exception as e:      # a corrupt file can fail inside the MCAP reader (e.g. struct.error)
                return f"is not a readable recording ({type(e).__name__}: {e})"
            return None

        recording = Spec(str, None, cls.PARAMS["path"].doc, test=unreadable,
                         allowed_text="a finished MCAP recording (`hil run --record`)")
        try:
            check_value(recording, params["path"], "path", "`hil recover FILE` finishes one the recorder did not")
        except ConfigError as e:
            raise e.within(source, section) from None

    def __init__(self, name, params, ctx):
        super().__init__(name, params, ctx)
        self.by_step: dict[int, dict[str, dict]] = {}
        wtgs: dict[str, list[int]] = {}
        prefix = f"/{params['source']}/turbine/"
        for topic, _, msg in mcapio.iter_messages(params["path"], topics=f"hil/*{prefix}*"):
            wtg = topic.rsplit("/", 1)[-1]
            self.by_step.setdefault(msg.k, {})[wtg] = msg.body
            wtgs.setdefault(wtg, []).append(msg.k)
        if not wtgs:
            raise ConfigError(f"{params['path']}: no turbine measurements of node '{params['source']}' to replay")
        ks = next(iter(wtgs.values()))
        self.period = int(np.median(np.diff(ks))) if len(ks) > 1 else 1
        self.wtgs = sorted(wtgs)

    @classmethod
    def reads(cls, name, params, cfg):
        return {f"{params['controller']}/pitch/*": "pitch_cmd"}

    def inputs(self):
        return [Input(f"{self.params['controller']}/pitch/{w}", "pitch_cmd", period=self.period) for w in self.wtgs]

    def outputs(self):
        return {f"turbine/{w}": Output("turbine", "loop") for w in self.wtgs}

    def step(self, k, t_s, inputs):
        rec = self.by_step.get(k)
        if not rec:
            return {}
        return {f"turbine/{w}": body for w, body in rec.items()}


def cmd_replay(args) -> int:
    import sys

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    bus_cfg = {"connect": [args.connect] if args.connect else [], "mode": "peer"}
    if not busmod.connect_endpoints(bus_cfg):
        bus_cfg["connect"] = [f"tcp/127.0.0.1:{busmod.DEFAULT_ROUTER_PORT}"]
    try:
        integrity.require(args.file, force=getattr(args, "force", False), what="hil replay")
        res = replay(args.file, bus_cfg, speed=args.speed, asap=args.asap, topics=args.topics, loop=args.loop,
                     run_id=args.run_id, stop=stop,
                     progress=lambda n, total: print(f"  {n} of {total} messages", file=sys.stderr))
    except mcapio.RecordingError as e:
        print(f"hil replay: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res))
    else:
        print(f"replayed {res['messages']} messages spanning {res['recorded_span_s']:.2f} s in {res['wall_s']:.2f} s "
              f"({res['speedup_x']:.1f}x); timing error p50 {res['timing_error_us_p50']:.0f} us, "
              f"p99 {res['timing_error_us_p99']:.0f} us", file=sys.stderr)
    return 0
