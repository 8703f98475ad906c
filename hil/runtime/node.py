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
import os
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
    # runs with run.sched_fifo: SCHED_FIFO priority of every thread of the process (0: normal scheduling); the clock
    # above the nodes it waits for, nodes off the exchange loop (declared latencies, recorder) normal
    FIFO_PRIORITY = 0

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
    """Replies on one input key, by step index; the clock takes the newest with k <= the due step.

    Only the clock's thread touches it: it moves samples from the input's inbox (zenoh's channel) into `msgs`."""

    def __init__(self, inbox):
        self.inbox = inbox
        self.msgs: dict[int, object] = {}
        self.max_k = -1
        self.taken_k = -1      # newest step already used: anything at or before it is stale
        self.current_k = 0     # the clock's step: a reply cannot be for a later one

    def put(self, msg) -> bool:
        """Store a reply; False (and nothing stored) for a step already used or not yet requested."""
        if msg.k <= self.taken_k or msg.k > self.current_k:
            return False
        self.msgs[msg.k] = msg
        if msg.k > self.max_k:
            self.max_k = msg.k
        return True

    def take_upto(self, m: int):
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
    FIFO_PRIORITY = 20

    def inputs(self) -> list[Input]:
        return []

    def start(self, rt: "Runtime") -> None:
        """Called once every required node is alive, before step 0 (fetch models from other nodes here)."""

    def step(self, k: int, t_s: float, inputs: dict) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def run(self, rt: "Runtime") -> None:
        ctx = self.ctx
        ins = self.inputs()
        # every input is read from zenoh's channel by this thread: while it waits for a reply it blocks inside zenoh
        # (GIL released) and zenoh's receiving thread wakes it directly
        boxes = {i.key: _Mailbox(rt.bus.inbox(busmod.sub_key(ctx.run_id, i.key, i.mtype), expect_type=i.mtype))
                 for i in ins}
        held: dict[str, object] = {i.key: None for i in ins}
        from hil.runtime.wire import WireError

        latency_add = rt.stats.latency_us.add

        def _accept(box, item):
            key, msg, recv_ns = item
            latency_add((recv_ns - msg.wall_ns) / 1e3)
            if not box.put(msg):  # duplicate, out of order, or for a future step
                rt.bus.rejects.reject(WireError("bad_step", f"k={msg.k}, clock at step {box.current_k}, last used "
                                                            f"{box.taken_k}"), key)

        def _drain(box):
            get = box.inbox.get
            while (item := get(False)) is not None:
                _accept(box, item)

        waiting: list = [None]   # (inbox, since) while this thread blocks on an inbox

        def _wait_for(box, m, timeout_s, src) -> bool:
            """Wait for a reply with k >= m; False on timeout, stop, or when the source is no longer alive."""
            deadline = time.monotonic() + timeout_s
            _drain(box)
            while box.max_k < m:
                if rt.stop.is_set() or src in self.lost or time.monotonic() > deadline:
                    return False
                waiting[0] = (box.inbox, time.monotonic())
                item = box.inbox.get(True)   # None: woken (watchdog, node lost, stop)
                waiting[0] = None
                if item is not None:
                    _accept(box, item)
            return True

        watchdog_done = threading.Event()

        def _watchdog():
            # a wait that lasts is woken every 50 ms to check its timeout, a lost node and signals (Python runs
            # signal handlers only when this thread is back in the interpreter)
            while not watchdog_done.wait(0.05):
                w = waiting[0]
                if w is not None and time.monotonic() - w[1] > 0.04:
                    w[0].wake()

        self._pubs = rt.publishers(self.outputs())
        self.setup(rt)
        self.alive: set[str] = set()   # nodes whose liveliness token is present (updated by zenoh's thread)
        self.lost: set[str] = set()    # required nodes that were alive and are gone (read by step())

        def _wake_waiting():
            w = waiting[0]
            if w is not None:
                w[0].wake()

        def _on_alive(name, up):
            if up:
                self.alive.add(name)
                if name in self.lost:
                    self.lost.discard(name)
                    rt.event("warning", "node_back", f"node '{name}' is alive again")
                    _wake_waiting()
            else:
                self.alive.discard(name)
                if rt.stats.state == "run" and name in others:
                    self.lost.add(name)
                    rt.event("error", "node_lost", f"node '{name}' lost its liveliness token")
                    _wake_waiting()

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
            # every thread: zenoh's receiving thread is on the exchange path too. Lockstep as well: the exchange is a
            # serial chain clock -> TSA -> clock, and at normal priority the recorder and the off-loop nodes, which
            # wake on the same messages, delay each link of it (docs/performance.md)
            rt.fifo = clock.try_sched_fifo(self.FIFO_PRIORITY, all_threads=True)
        wd = threading.Thread(target=_watchdog, name="clock-watchdog", daemon=True)
        wd.start()
        try:
            reason = self._loop(rt, ins, boxes, held, pacer, realtime, _drain, _wait_for)
        finally:
            watchdog_done.set()
        rt.send_control("stop", reason)

    def _loop(self, rt, ins, boxes, held, pacer, realtime, _drain, _wait_for) -> str:
        ctx = self.ctx
        dly = {i.key: (i.delay if i.delay is not None else ctx.delay_steps) for i in ins}
        src_of = {i.key: i.key.split("/")[0] for i in ins}
        reply_timeout = ctx.cfg["run"]["reply_timeout_s"]
        max_timeouts = ctx.cfg["run"]["max_reply_timeouts"]
        misses: dict[str, int] = {}
        dt = ctx.exchange_period_s
        stats = rt.stats
        blist = list(boxes.values())
        perf_ns, mono_ns = time.perf_counter_ns, time.monotonic_ns
        pacer.start(0.001)
        for k in range(ctx.n_steps):
            if rt.stop.is_set():
                return "interrupted"
            if realtime:
                stats.lateness_us.add(pacer.wait(k) / 1e3)
            for box in blist:
                box.current_k = k
                _drain(box)
            for inp in ins:
                m = k - dly[inp.key]
                if m < 0:
                    continue
                due = m % inp.period == 0
                box = boxes[inp.key]
                src = src_of[inp.key]
                if due and not realtime and box.max_k < m and src not in self.lost and not _wait_for(
                        box, m, reply_timeout, src):
                    if rt.stop.is_set():
                        break
                    if src in self.lost:  # a lost node's inputs are held, not waited for
                        stats.stale_inputs += 1
                        continue
                    # alive but silent (it refused the request, or hangs): hold the input, count it, go on; a node
                    # that stays silent for max_reply_timeouts steps in a row ends the run
                    misses[inp.key] = misses.get(inp.key, 0) + 1
                    stats.stale_inputs += 1
                    rt.event("warning", "reply_timeout", f"no reply on {inp.key} for step {m} within {reply_timeout} s")
                    if misses[inp.key] >= max_timeouts:
                        raise NodeError(f"lockstep: no reply on {inp.key} for {misses[inp.key]} steps in a row "
                                        f"(each waited {reply_timeout} s); is node '{src}' alive and subscribed? "
                                        "(run.reply_timeout_s, run.max_reply_timeouts)")
                    continue
                misses[inp.key] = 0
                msg = box.take_upto(m) if box.msgs else None
                if msg is not None:
                    held[inp.key] = msg
                elif due and inp.required:
                    stats.stale_inputs += 1
            if rt.stop.is_set():
                return "interrupted"
            t0 = perf_ns()
            out = self.step(k, k * dt, held)
            rt.publish(self._pubs, out, k, k * dt)
            t1 = perf_ns()
            stats.compute_us.add((t1 - t0) / 1e3)
            stats.steps += 1
            stats.t_s = k * dt
            stats.run_end_ns = mono_ns()
            if k == 0:
                stats.run_start_ns = stats.run_end_ns
            if realtime and mono_ns() > pacer.deadline_ns(k + 1):
                stats.deadline_misses += 1
        return "duration reached"


class Responder(NodeBase):
    """A node that reacts to messages. Subclasses define subscriptions() and handle(key, msg) -> {signal: body}."""

    def subscriptions(self) -> dict[str, str]:
        """{'<node>/<signal>' key (wildcards allowed): message type}."""
        return {}

    def handle(self, key: str, msg) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def run(self, rt: "Runtime") -> None:
        """Handle each message in the thread that takes it from zenoh's channel (one thread per subscription, blocked
        inside zenoh with the GIL released until zenoh's receiving thread hands it a sample), one at a time; the main
        thread only waits for the end of the run."""
        from hil.runtime.wire import WireError

        prefix = f"hil/{self.ctx.run_id}/"
        n_prefix = len(prefix)
        lock = threading.Lock()
        pubs: dict = {}
        stats = rt.stats

        def _on(key, msg, recv_ns):
            with lock:
                if rt.stop.is_set():
                    return
                stats.latency_us.add((recv_ns - msg.wall_ns) / 1e3)
                t0 = time.perf_counter_ns()
                try:
                    out = self.handle(key[n_prefix:], msg)
                except (ValueError, ArithmeticError) as e:  # bad content that passed the wire checks: count, go on
                    rt.bus.rejects.reject(WireError("handler", f"{type(e).__name__}: {e}"), key)
                    return
                rt.publish(pubs, out, msg.k, msg.t_s)
                stats.compute_us.add((time.perf_counter_ns() - t0) / 1e3)
                stats.steps += 1
                stats.t_s = msg.t_s

        def _worker(inbox):
            get = inbox.get
            while not rt.stop.is_set():
                item = get(True)
                if item is None:   # woken: the run is over
                    continue
                try:
                    _on(*item)
                except Exception as e:  # a handler bug must not end the thread silently
                    rt.bus.rejects.reject(WireError("handler", f"handler raised {type(e).__name__}: {e}"), item[0])

        pubs.update(rt.publishers(self.outputs()))
        inboxes = [rt.bus.inbox(busmod.sub_key(self.ctx.run_id, rel, mtype), expect_type=mtype)
                   for rel, mtype in self.subscriptions().items()]
        workers = [threading.Thread(target=_worker, args=(ib,), name=f"inbox-{j}", daemon=True)
                   for j, ib in enumerate(inboxes)]
        for th in workers:
            th.start()
        self.setup(rt)
        if self.ctx.cfg["run"]["sched_fifo"] and self.FIFO_PRIORITY > 0:
            # a node the clock waits for every exchange (TSA) is on the exchange path: real-time priority for its
            # reader threads and zenoh's, below the clock's (DESIGN 3: SCHED_FIFO when permitted), in both modes
            rt.fifo = clock.try_sched_fifo(self.FIFO_PRIORITY, all_threads=True)
        rt.declare_ready()
        rt.stats.state = "run"
        while not (rt.stop.wait(0.05) or rt.run_over.is_set()):
            pass
        with lock:  # a handler in progress finishes before the node reports and closes
            rt.stop.set()
        for ib in inboxes:
            ib.wake()
        for th in workers:
            th.join(timeout=1.0)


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
    try:   # zenoh's own warnings (a link closed, a lease expired) into the node's log; RUST_LOG overrides the level
        import zenoh

        zenoh.init_log_from_env_or("warn")
    except Exception:
        pass
    if name not in cfg["nodes"]:  # a kind names its node when exactly one node has that kind (docker services)
        of_kind = [n for n, p in cfg["nodes"].items() if p["kind"] == name]
        if len(of_kind) != 1:
            raise ConfigError(f"{cfg['source']}: no node named {name!r} and {len(of_kind)} nodes of that kind "
                              f"(nodes: {', '.join(cfg['nodes'])}); fix: give a node name")
        name = of_kind[0]
    ctx = Context.from_config(cfg)
    params = cfg["nodes"][name]
    if params.get("nice", 0) > 0:   # a node outside the exchange loop yields the CPU to it
        try:
            os.nice(params["nice"])
        except OSError:
            pass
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
            rt.bus.tap_flush()   # the last exchange copies, before the final stats count them
            rt.publish_stats(final=True)
        except Exception:
            pass
        node.close()
        time.sleep(0.05)
        rt.bus.close()
    return 0
