"""Node base classes and the lifecycle every node process runs: configure -> ready -> run -> stop.

Two node shapes share all code for both modes:
- ClockNode (one per run, the EMT node as the RTDS is): steps k = 0..N-1 at the exchange period; step k uses the
  replies to step k-d. In `lockstep` it waits for them; in `realtime` it is paced to the wall clock and never waits:
  a reply that has not arrived is a stale input (the last value is held and the miss is counted).
- Responder: reacts to messages; its reply to a message of step k carries the same k.

Adapters (nodes/) subclass one of them and stay thin: they translate messages to a physics object's calls.
"""
from __future__ import annotations

import array
import logging
import signal
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from hil.runtime import bus as busmod
from hil.runtime import clock, messages  # noqa: F401  (messages registers the runtime types)
from hil.runtime.config import ConfigError, Spec

log = logging.getLogger("hil.node")


class NodeError(RuntimeError):
    """A node cannot go on; the message says what is missing and how to fix it."""


@dataclass(frozen=True)
class Context:
    """What every node knows of its run."""

    run_id: str
    mode: str
    exchange_period_s: float
    delay_steps: int
    duration_s: float
    seed: int
    nodes: dict          # resolved [nodes] tables, by node name
    clock: str           # the clock node's name
    cfg: dict            # the whole resolved config

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.exchange_period_s))

    @classmethod
    def from_config(cls, cfg: dict) -> "Context":
        r = cfg["run"]
        return cls(r["id"], r["mode"], r["exchange_period_s"], r["delay_steps"], r["duration_s"], r["seed"],
                   cfg["nodes"], cfg["clock"], cfg)


@dataclass(frozen=True)
class Input:
    """An input of the clock node: replies on `key` ('<node>/<signal>') to requests sent every `period` steps.

    The reply to step m is due at step m + delay (delay None: the run's delay_steps)."""

    key: str
    mtype: str
    period: int = 1
    delay: int | None = None
    required: bool = True


@dataclass(frozen=True)
class Output:
    """A published signal of a node: message type and QoS ('loop' for exchange traffic, 'record' otherwise)."""

    mtype: str
    qos: str = "record"


class _Samples:
    """Append-only float samples with percentile summaries (thread-safe enough under the GIL: copies on read)."""

    def __init__(self):
        self.a = array.array("d")

    def add(self, x: float) -> None:
        self.a.append(x)

    def summary(self, last: int | None = None) -> tuple[float, float, float, int]:
        data = self.a[-last:] if last else self.a[:]
        if len(data) == 0:
            return 0.0, 0.0, 0.0, 0
        v = np.frombuffer(data, dtype=np.float64)
        p50, p99 = np.percentile(v, [50, 99])
        return float(p50), float(p99), float(v.max()), len(v)


class Stats:
    """Per-node timing and health figures, published as `stats` messages (see messages.STATS)."""

    WINDOW = 2000  # samples behind the periodic (non-final) percentiles

    def __init__(self, mode: str):
        self.mode = mode
        self.state = "configure"
        self.steps = 0
        self.compute_us = _Samples()
        self.latency_us = _Samples()
        self.lateness_us = _Samples()
        self.deadline_misses = 0
        self.stale_inputs = 0
        self.t_s = 0.0          # simulated time of the last step (clock) or of the last handled message
        self.run_start_ns = 0   # monotonic time of the first step / message, for run_wall_s
        self.run_end_ns = 0

    def body(self, bus: busmod.Bus, final: bool) -> dict:
        last = None if final else self.WINDOW
        c50, c99, cmax, _ = self.compute_us.summary(last)
        l50, l99, _, _ = self.latency_us.summary(last)
        z50, z99, zmax, _ = self.lateness_us.summary(last)
        return {
            "state": self.state, "mode": self.mode, "final": final, "steps": self.steps,
            "compute_us_p50": c50, "compute_us_p99": c99, "compute_us_max": cmax,
            "latency_us_p50": l50, "latency_us_p99": l99,
            "lateness_us_p50": z50, "lateness_us_p99": z99, "lateness_us_max": zmax,
            "deadline_misses": self.deadline_misses, "stale_inputs": self.stale_inputs,
            "rejected": dict(bus.rejects.counts), "published": dict(bus.published), "received": dict(bus.received),
            "impaired": dict(bus.impaired),
            "run_wall_s": (self.run_end_ns - self.run_start_ns) / 1e9 if self.run_start_ns else 0.0,
        }


class NodeBase:
    """Base of every node kind. Subclasses set KIND, PARAMS (config keys of their [nodes.<name>] table) and CLOCK."""

    KIND = ""
    CLOCK = False
    EXTERNAL = False     # True: the launcher does not start it (someone else's process takes the name)
    PARAMS: dict[str, Spec] = {}

    def __init__(self, name: str, params: dict, ctx: Context):
        self.name, self.params, self.ctx = name, params, ctx

    @classmethod
    def check_params(cls, params: dict, source: str, section: str) -> None:
        """Cross-key checks of this kind's parameters; raise ConfigError naming the key and a fix."""

    def outputs(self) -> dict[str, Output]:
        """Signals this node publishes: {signal: Output}."""
        return {}

    def setup(self, rt: "Runtime") -> None:
        """Called before the node declares itself ready: declare queryables, extra publishers (rt.bus)."""

    def close(self) -> None:
        """Release resources at stop (files, threads)."""

    # run(rt) is implemented by ClockNode, Responder and special nodes (recorder)
    def run(self, rt: "Runtime") -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class _Mailbox:
    """Replies on one input key, by step index; the clock takes the newest with k <= the due step."""

    def __init__(self):
        self.cond = threading.Condition()
        self.msgs: dict[int, object] = {}
        self.max_k = -1
        self.taken_k = -1      # newest step already used: anything at or before it is stale
        self.current_k = 0     # the clock's step: a reply cannot be for a later one

    def put(self, msg) -> bool:
        """Store a reply; False (and nothing stored) for a step already used or not yet requested."""
        with self.cond:
            if msg.k <= self.taken_k or msg.k > self.current_k:
                return False
            self.msgs[msg.k] = msg
            self.max_k = max(self.max_k, msg.k)
            self.cond.notify_all()
            return True

    def wait_for(self, m: int, timeout_s: float, stop: threading.Event, alive=lambda: True) -> bool:
        """Wait for a reply with k >= m; False on timeout, stop, or when the source is no longer alive."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while self.max_k < m:
                if stop.is_set() or not alive():
                    return False
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(min(left, 0.05))
            return True

    def take_upto(self, m: int):
        with self.cond:
            ks = [k for k in self.msgs if k <= m]
            if not ks:
                return None
            top = max(ks)
            msg = self.msgs[top]
            for k in ks:
                del self.msgs[k]
            self.taken_k = top
            return msg


class ClockNode(NodeBase):
    """The clock node. Subclasses define inputs(), outputs() and step(k, t_s, inputs) -> {signal: body or None}."""

    CLOCK = True

    def inputs(self) -> list[Input]:
        return []

    def start(self, rt: "Runtime") -> None:
        """Called once every required node is alive, before step 0 (fetch models from other nodes here)."""

    def step(self, k: int, t_s: float, inputs: dict) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def run(self, rt: "Runtime") -> None:
        ctx = self.ctx
        ins = self.inputs()
        boxes = {i.key: _Mailbox() for i in ins}
        held: dict[str, object] = {i.key: None for i in ins}
        from hil.runtime.wire import WireError

        def _on_reply(key, msg, recv_ns, box):
            rt.stats.latency_us.add((recv_ns - msg.wall_ns) / 1e3)
            if not box.put(msg):  # duplicate, out of order, or for a future step
                rt.bus.rejects.reject(WireError("bad_step", f"k={msg.k}, clock at step {box.current_k}, last used "
                                                            f"{box.taken_k}"), key)

        for inp in ins:
            rt.bus.subscribe(f"hil/{ctx.run_id}/{inp.key}",
                             lambda key, msg, recv_ns, b=boxes[inp.key]: _on_reply(key, msg, recv_ns, b),
                             expect_type=inp.mtype)
        pubs = rt.publishers(self.outputs())
        self.setup(rt)
        self.alive: set[str] = set()   # nodes whose liveliness token is present (updated by zenoh's thread)
        self.lost: set[str] = set()    # required nodes that were alive and are gone (read by step())

        def _on_alive(name, up):
            if up:
                self.alive.add(name)
                if name in self.lost:
                    self.lost.discard(name)
                    rt.event("warning", "node_back", f"node '{name}' is alive again")
                    for b in boxes.values():  # wake a waiting step
                        with b.cond:
                            b.cond.notify_all()
            else:
                self.alive.discard(name)
                if rt.stats.state == "run" and name in others:
                    self.lost.add(name)
                    rt.event("error", "node_lost", f"node '{name}' lost its liveliness token")
                    for b in boxes.values():
                        with b.cond:
                            b.cond.notify_all()

        others = {n for n, p in ctx.nodes.items() if n != self.name and p.get("required", True)}
        rt.bus.watch_alive(_on_alive)
        rt.declare_ready()
        missing = rt.bus.wait_alive(others, ctx.cfg["run"]["start_timeout_s"])
        if missing:
            raise NodeError(
                f"timed out after {ctx.cfg['run']['start_timeout_s']} s waiting for node(s) {', '.join(sorted(missing))} "
                f"to be alive on run '{ctx.run_id}' (alive: {', '.join(sorted(others - missing)) or 'none'}); fix: start "
                f"them (`hil node NAME --config ...`) or check the bus endpoint ({busmod.ENV_CONNECT})")
        time.sleep(0.2)  # let the others' subscriptions settle on every link
        self.start(rt)
        rt.stats.state = "run"
        realtime = ctx.mode == "realtime"
        pacer = clock.Pacer(ctx.exchange_period_s)
        if realtime:
            clock.lower_timer_slack()
            if ctx.cfg["run"]["sched_fifo"]:
                rt.fifo = clock.try_sched_fifo()
        dly = {i.key: (i.delay if i.delay is not None else ctx.delay_steps) for i in ins}
        reply_timeout = ctx.cfg["run"]["reply_timeout_s"]
        misses: dict[str, int] = {}
        dt = ctx.exchange_period_s
        pacer.start(0.001)
        reason = "duration reached"
        for k in range(ctx.n_steps):
            if rt.stop.is_set():
                reason = "interrupted"
                break
            if realtime:
                rt.stats.lateness_us.add(pacer.wait(k) / 1e3)
            for box in boxes.values():
                box.current_k = k
            for inp in ins:
                m = k - dly[inp.key]
                if m < 0:
                    continue
                due = m % inp.period == 0
                box = boxes[inp.key]
                src = inp.key.split("/")[0]
                if due and not realtime and src not in self.lost and not box.wait_for(
                        m, reply_timeout, rt.stop, lambda s=src: s not in self.lost):
                    if rt.stop.is_set():
                        break
                    if src in self.lost:  # a lost node's inputs are held, not waited for
                        rt.stats.stale_inputs += 1
                        continue
                    # alive but silent (it refused the request, or hangs): hold the input, count it, go on; a node
                    # that stays silent for max_reply_timeouts steps in a row ends the run
                    misses[inp.key] = misses.get(inp.key, 0) + 1
                    rt.stats.stale_inputs += 1
                    rt.event("warning", "reply_timeout", f"no reply on {inp.key} for step {m} within {reply_timeout} s")
                    if misses[inp.key] >= ctx.cfg["run"]["max_reply_timeouts"]:
                        raise NodeError(f"lockstep: no reply on {inp.key} for {misses[inp.key]} steps in a row "
                                        f"(each waited {reply_timeout} s); is node '{src}' alive and subscribed? "
                                        "(run.reply_timeout_s, run.max_reply_timeouts)")
                    continue
                misses[inp.key] = 0
                msg = box.take_upto(m)
                if msg is not None:
                    held[inp.key] = msg
                elif due and inp.required:
                    rt.stats.stale_inputs += 1
            if rt.stop.is_set():
                reason = "interrupted"
                break
            t0 = time.perf_counter_ns()
            out = self.step(k, k * dt, held)
            rt.publish(pubs, out, k, k * dt)
            t1 = time.perf_counter_ns()
            rt.stats.compute_us.add((t1 - t0) / 1e3)
            rt.stats.steps += 1
            rt.stats.t_s = k * dt
            rt.stats.run_end_ns = time.monotonic_ns()
            if k == 0:
                rt.stats.run_start_ns = rt.stats.run_end_ns
            if realtime and time.monotonic_ns() > pacer.deadline_ns(k + 1):
                rt.stats.deadline_misses += 1
        rt.send_control("stop", reason)


class Responder(NodeBase):
    """A node that reacts to messages. Subclasses define subscriptions() and handle(key, msg) -> {signal: body}."""

    def subscriptions(self) -> dict[str, str]:
        """{'<node>/<signal>' key (wildcards allowed): message type}."""
        return {}

    def handle(self, key: str, msg) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def run(self, rt: "Runtime") -> None:
        """Handle each message in the subscriber's callback (no thread hand-off on the exchange path), one at a
        time; the main thread only waits for the end of the run."""
        prefix = f"hil/{self.ctx.run_id}/"
        lock = threading.Lock()
        pubs: dict = {}

        def _on(key, msg, recv_ns):
            with lock:
                if rt.stop.is_set():
                    return
                rt.stats.latency_us.add((recv_ns - msg.wall_ns) / 1e3)
                t0 = time.perf_counter_ns()
                try:
                    out = self.handle(key[len(prefix):], msg)
                except (ValueError, ArithmeticError) as e:  # bad content that passed the wire checks: count, go on
                    from hil.runtime.wire import WireError

                    rt.bus.rejects.reject(WireError("handler", f"{type(e).__name__}: {e}"), key)
                    return
                rt.publish(pubs, out, msg.k, msg.t_s)
                rt.stats.compute_us.add((time.perf_counter_ns() - t0) / 1e3)
                rt.stats.steps += 1
                rt.stats.t_s = msg.t_s

        pubs.update(rt.publishers(self.outputs()))
        for rel, mtype in self.subscriptions().items():
            rt.bus.subscribe(prefix + rel, _on, expect_type=mtype)
        self.setup(rt)
        rt.declare_ready()
        rt.stats.state = "run"
        while not (rt.stop.wait(0.05) or rt.run_over.is_set()):
            pass
        with lock:  # a handler in progress finishes before the node reports and closes
            rt.stop.set()


class Runtime:
    """What the framework gives a running node: its bus, stats, stop events and publishing helpers."""

    def __init__(self, node: NodeBase, ctx: Context):
        self.node, self.ctx = node, ctx
        self.bus = busmod.Bus(ctx.run_id, node.name, ctx.cfg["bus"])
        self.stats = Stats(ctx.mode)
        self.stop = threading.Event()       # this process was asked to stop (signal)
        self.run_over = threading.Event()   # the clock node said the run is over
        self.fifo = False
        self._stats_pub = self.bus.publisher("stats", "stats", "record")
        self._control_pub = self.bus.publisher("control", "control", "record")
        self._event_pub = self.bus.publisher("event", "event", "record")
        self.bus.subscribe(f"hil/{ctx.run_id}/*/control", self._on_control, expect_type="control")

    def _on_control(self, key, msg, recv_ns):
        if msg.body["cmd"] == "stop":
            self.run_over.set()

    def publishers(self, outputs: dict[str, Output]) -> dict:
        return {sig: (self._event_pub if sig == "event" else self.bus.publisher(sig, o.mtype, o.qos))
                for sig, o in outputs.items()}

    def event(self, level: str, code: str, text: str) -> None:
        """Publish an event (recorded; the launcher shows warnings and errors)."""
        log.log(logging.ERROR if level == "error" else logging.WARNING if level == "warning" else logging.INFO,
                "event %s: %s", code, text)
        self._event_pub.send({"level": level, "code": code, "text": text}, self.stats.steps, self.stats.t_s)

    def publish(self, pubs: dict, out: dict | None, k: int, t_s: float) -> None:
        for sig, body in (out or {}).items():
            if body is not None:
                pubs[sig].send(body, k, t_s)

    def send_control(self, cmd: str, reason: str) -> None:
        self._control_pub.send({"cmd": cmd, "reason": reason}, self.stats.steps, self.stats.t_s)

    def declare_ready(self) -> None:
        self.stats.state = "ready"
        self.bus.declare_alive()

    def publish_stats(self, final: bool = False) -> None:
        self._stats_pub.send(self.stats.body(self.bus, final), self.stats.steps, self.stats.t_s)


def run_node(name: str, cfg: dict) -> int:
    """Run one node of a resolved config in this process until the run is over or a signal arrives."""
    from hil.runtime import registry

    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {name} %(levelname)s %(message)s", stream=sys.stderr)
    if name not in cfg["nodes"]:  # a kind names its node when exactly one node has that kind (docker services)
        of_kind = [n for n, p in cfg["nodes"].items() if p["kind"] == name]
        if len(of_kind) != 1:
            raise ConfigError(f"{cfg['source']}: no node named {name!r} and {len(of_kind)} nodes of that kind "
                              f"(nodes: {', '.join(cfg['nodes'])}); fix: give a node name")
        name = of_kind[0]
    ctx = Context.from_config(cfg)
    params = cfg["nodes"][name]
    cls = registry.resolve(params["kind"])
    node = cls(name, params, ctx)                      # configure
    rt = Runtime(node, ctx)

    def _on_signal(signum, frame):
        rt.stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    period = cfg["run"]["stats_period_s"]
    done = threading.Event()

    def _stats_loop():
        while not done.wait(period):
            try:
                rt.publish_stats()
            except Exception:  # the session may be closing
                return

    th = threading.Thread(target=_stats_loop, name="stats", daemon=True)
    th.start()
    try:
        node.run(rt)                                   # ready -> run
    finally:
        done.set()
        th.join(timeout=1.0)
        rt.stats.state = "stop"
        try:
            rt.publish_stats(final=True)
        except Exception:
            pass
        node.close()
        time.sleep(0.05)
        rt.bus.close()
    return 0
