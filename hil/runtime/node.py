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
import threading
import time
from dataclasses import dataclass

import numpy as np

from hil.runtime import bus as busmod
from hil.runtime import clock, messages  # noqa: F401  (messages registers the runtime types)
from hil.validate import Field as Spec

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
    say: object = None   # say(text): what the node's start-up is doing now (Runtime.phase); None outside a node process
    reads: dict | None = None   # the clock's process: {node: its kind's reads()} (ClockNode._wait_matched)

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
        self.waiting_for = ""    # lockstep clock: the input it is waiting for now ('' = none)
        self.waiting_since = 0.0  # monotonic time that wait began
        self.nondeterministic_from_k = -1   # lockstep clock: degraded continuation from this step (-1: none)
        self.lost: list[str] = []           # clock: nodes lost during the run (process gone or link closed)
        self.physics_ns = 0                 # CPU time of the physics object's calls (Stats.physics), and their count
        self.physics_calls = 0
        self.finals_recorded = ""           # recorder: the nodes whose final stats are in its file

    def physics(self, t0_ns: int) -> None:
        """Count one physics call that began at time.thread_time_ns() = t0_ns: its CPU time (not wall time, so a
        preempted call is not counted as physics), the physics share of the process's CPU per exchange."""
        self.physics_ns += time.thread_time_ns() - t0_ns
        self.physics_calls += 1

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
            "waiting_for": self.waiting_for,
            "waiting_s": time.monotonic() - self.waiting_since if self.waiting_for else 0.0,
            "nondeterministic_from_k": self.nondeterministic_from_k, "lost": ",".join(self.lost),
            "physics_us_total": self.physics_ns / 1e3, "physics_calls": self.physics_calls,
            **({"finals_recorded": self.finals_recorded} if self.finals_recorded else {}),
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
    # zenoh session mode of this kind's nodes (None: [bus] mode). Nodes off the exchange loop that take everything
    # (recorder, viewer) are clients: all their data passes the router on one link, the simplest place for
    # back-pressure (the first remedy tried for issue 14's lost messages, whose cause was zenoh's shared memory, now
    # off: docs/performance.md)
    BUS_MODE: str | None = None

    def __init__(self, name: str, params: dict, ctx: Context):
        self.name, self.params, self.ctx = name, params, ctx
        self.stats = Stats(ctx.mode)   # the Runtime publishes it; nodes count their physics calls in it

    @classmethod
    def check_params(cls, params: dict, source: str, section: str) -> None:
        """Cross-key checks of this kind's parameters; raise ConfigError naming the key and a fix."""

    @classmethod
    def check_run(cls, name: str, params: dict, cfg: dict, source: str) -> None:
        """Cross-node checks against the whole resolved config (cfg: run, bus, nodes, clock), after every node table
        passed check_params; raise ConfigError naming the file, the key, the bad value and a fix."""

    @classmethod
    def reads(cls, name: str, params: dict, cfg: dict) -> dict[str, str | None]:
        """What a node of this kind subscribes to, from its config alone: {'<node>/<signal>' (wildcards allowed):
        message type (None: any, and no exchange key)}. The clock's control and the liveliness tokens come on top.
        The generated access control list (hil acl) lets the node read these keys and nothing else."""
        return {}

    @classmethod
    def queries(cls, name: str, params: dict, cfg: dict) -> list[str]:
        """The queryables ('<node>/<signal>') a node of this kind gets from (hil acl)."""
        return []

    def outputs(self) -> dict[str, Output]:
        """Signals this node publishes: {signal: Output} (always under its own name: hil/<run>/<name>/...)."""
        return {}

    def starting(self, phase: str) -> None:
        """Say what a slow start-up step is doing ("loading the external equivalent", "compiling the EMT kernel"): the
        clock waits for a node that says it is starting, and `hil run` shows the phase."""
        log.info("starting: %s", phase)
        if self.ctx.say is not None:
            self.ctx.say(phase)

    def setup(self, rt: "Runtime") -> None:
        """Called before the node declares itself ready: declare queryables, extra publishers (rt.bus)."""

    def close(self) -> None:
        """Release resources at stop (files, threads)."""

    # run(rt) is implemented by ClockNode, Responder and special nodes (recorder)
    def run(self, rt: "Runtime") -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class _Mailbox:
    """Replies on one input key, by step index; the clock takes the newest with k <= the due step.

    Only the clock's thread touches it: it moves samples from the input's inbox (zenoh's channel) into `msgs`. A reply
    is kept only if it is one the clock asked for: from the input's node, for a step already requested and not yet
    used, on the input's period, with t_s = k T_x (at most one kept per step: bounded)."""

    def __init__(self, inbox, src: str = "", period: int = 1, dt_s: float = 0.0):
        self.inbox, self.src, self.period, self.dt_s = inbox, src, period, dt_s
        self.msgs: dict[int, object] = {}
        self.max_k = -1
        self.taken_k = -1      # newest step already used: anything at or before it is stale
        self.current_k = 0     # the clock's step: a reply cannot be for a later one

    def put(self, msg) -> str:
        """Store a reply; '' if kept, else why not (nothing stored)."""
        k = msg.k
        if k <= self.taken_k or k > self.current_k or k in self.msgs:
            return f"k={k}, clock at step {self.current_k}, last used {self.taken_k}"
        if k % self.period:
            return f"k={k} is not a step this input is requested at (every {self.period})"
        if self.dt_s and not _t_matches(msg.t_s, k, self.dt_s):
            return f"t_s={msg.t_s!r} is not k T_x = {k * self.dt_s!r}"
        if self.src and msg.src != self.src:
            return f"src={msg.src!r}, this input comes from {self.src!r}"
        self.msgs[k] = msg
        if k > self.max_k:
            self.max_k = k
        return ""

    def take_upto(self, m: int):
        """The newest reply with k <= m (None if there is none); it and the older ones are dropped."""
        if not self.msgs:
            return None
        ks = [k for k in self.msgs if k <= m]
        if not ks:
            return None
        top = max(ks)
        msg = self.msgs[top]
        for k in ks:
            del self.msgs[k]
        self.taken_k = top
        return msg


class _Due:
    """Which of the clock's inputs are due at step k, and what the clock reads of them: the one schedule of ClockNode's
    loop and of the in-process harness (hil/runtime/harness.py), so that both read the same replies at the same steps.

    At step k an input reads the replies to step m = k - delay (delay: the input's, else run.delay_steps; nothing
    while m < 0); m is `due` when it is on the input's period (a request was sent at m, so its reply must be there in
    lockstep, or is stale in realtime); the clock takes the newest reply with k <= m (`read`), else holds its last."""

    def __init__(self, ins: list, boxes: dict, delay_steps: int):
        self.boxes = list(boxes.values())
        self.rows = [(i, boxes[i.key], i.key.split("/")[0], i.delay if i.delay is not None else delay_steps)
                     for i in ins]

    def begin(self, k: int) -> None:
        """The clock is at step k: a reply for a later step is refused from now on (_Mailbox.put)."""
        for box in self.boxes:
            box.current_k = k

    def at(self, k: int) -> list:
        """[(input, its mailbox, its node, m, due)] of the inputs that read at step k (m = k - delay >= 0)."""
        return [(inp, box, src, k - d, (k - d) % inp.period == 0) for inp, box, src, d in self.rows if k >= d]

    @staticmethod
    def read(box: "_Mailbox", m: int, held: dict, key: str):
        """The newest reply with k <= m into held[key] (returned); None and held[key] kept if there is none."""
        msg = box.take_upto(m)
        if msg is not None:
            held[key] = msg
        return msg


def _t_matches(t_s: float, k: int, dt_s: float) -> bool:
    """True when a message's t_s is its step's time k T_x (the clock publishes k * T_x; 1e-6 T_x of slack for
    nodes in other languages that compute it otherwise)."""
    return abs(t_s - k * dt_s) <= 1e-6 * dt_s + 1e-12 * abs(t_s)


class _ReplyWaiter:
    """How the clock's thread reads its inputs: moves replies from each input's inbox (zenoh's channel) into its
    mailbox, and in lockstep blocks for the reply to a step for as long as its node is alive (slowness is not loss),
    saying every run.reply_timeout_s whom it waits for. A blocked wait is woken every 50 ms by a watchdog thread, to
    check stop and lost nodes (Python runs signal handlers only when this thread is back in the interpreter), and at
    once by wake() when a node is lost or back."""

    WATCH_S = 0.05       # the watchdog's period [s]
    WAKE_AFTER_S = 0.04  # a wait blocked this long [s] is woken by the watchdog

    def __init__(self, rt: "Runtime", run_cfg: dict, lost: set[str]):
        from hil.runtime.wire import WireError

        self.rt, self.lost = rt, lost
        self.every_s, self.max_timeouts = run_cfg["reply_timeout_s"], run_cfg["max_reply_timeouts"]
        self._WireError = WireError
        self._latency_add = rt.stats.latency_us.add
        self._waiting = None      # (inbox, since) while the clock's thread blocks on an inbox
        self._done = threading.Event()

    def accept(self, box: "_Mailbox", item) -> None:
        """Keep a reply in its mailbox, or count why not (duplicate, out of order, for a future step, wrong node)."""
        key, msg, recv_ns = item
        why = box.put(msg)
        if why:
            self.rt.bus.rejects.reject(self._WireError("wrong_src" if why.startswith("src") else "bad_step", why), key)
        else:
            self._latency_add((recv_ns - msg.wall_ns) / 1e3)

    def drain(self, box: "_Mailbox") -> None:
        """Everything the input's inbox holds now, without blocking."""
        get = box.inbox.get
        while (item := get(False)) is not None:
            self.accept(box, item)

    def wait_for(self, box: "_Mailbox", m: int, key: str, src: str) -> bool:
        """Lockstep: wait for the reply to step m; False on stop or when its node is lost. NodeError after
        run.max_reply_timeouts x run.reply_timeout_s (0: wait as long as it takes)."""
        self.drain(box)
        if box.max_k >= m:
            return True
        rt, stats = self.rt, self.rt.stats
        t_wait = time.monotonic()
        every, n_said = self.every_s, 0
        next_say = min(1.0, every)       # first after 1 s, then every reply_timeout_s
        give_up = every * self.max_timeouts or float("inf")
        stats.waiting_for, stats.waiting_since = f"{key}@{m}", t_wait
        try:
            while box.max_k < m:
                if rt.stop.is_set() or src in self.lost:
                    return False
                waited = time.monotonic() - t_wait
                if waited >= next_say:
                    n_said += 1
                    next_say = every * n_said
                    rt.event("warning", "waiting", f"lockstep: waiting {waited:.1f} s for {key} of step {m} "
                             f"(node '{src}' is alive; the run goes on when it answers)")
                if waited >= give_up:
                    raise NodeError(f"lockstep: no reply on {key} for step {m} after {waited:.1f} s although "
                                    f"node '{src}' is alive (run.max_reply_timeouts = {self.max_timeouts} x "
                                    f"run.reply_timeout_s = {every} s); fix: look at its log, or set "
                                    "run.max_reply_timeouts = 0 to wait as long as it takes")
                self._waiting = (box.inbox, time.monotonic())
                item = box.inbox.get(True)   # None: woken (watchdog, node lost, stop)
                self._waiting = None
                if item is not None:
                    self.accept(box, item)
            return True
        finally:
            if n_said:
                rt.event("info", "waited", f"lockstep: {key} of step {m} arrived after "
                         f"{time.monotonic() - t_wait:.1f} s")
            stats.waiting_for = ""

    def wake(self) -> None:
        """Make a blocked wait look again now (a node lost or back)."""
        w = self._waiting
        if w is not None:
            w[0].wake()

    def start(self) -> None:
        threading.Thread(target=self._watchdog, name="clock-watchdog", daemon=True).start()

    def stop(self) -> None:
        self._done.set()

    def _watchdog(self) -> None:
        while not self._done.wait(self.WATCH_S):
            w = self._waiting
            if w is not None and time.monotonic() - w[1] > self.WAKE_AFTER_S:
                w[0].wake()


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

    def __init__(self, name: str, params: dict, ctx: Context):
        super().__init__(name, params, ctx)
        self.alive: set[str] = set()   # nodes whose liveliness token is present (updated by zenoh's thread)
        self.lost: set[str] = set()    # required nodes that were alive and are gone (read by step())
        self._lost_seen: set[str] = set()   # lost nodes the loop has acted on (_lost_in_lockstep)
        self._others: set[str] = set()      # the required nodes this clock waits for
        self._waiter: _ReplyWaiter | None = None

    def run(self, rt: "Runtime") -> None:
        ctx = self.ctx
        ins = self.inputs()
        # every input is read from zenoh's channel by this thread: while it waits for a reply it blocks inside zenoh
        # (GIL released) and zenoh's receiving thread wakes it directly
        boxes = {i.key: _Mailbox(rt.bus.inbox(busmod.sub_key(ctx.run_id, i.key, i.mtype), expect_type=i.mtype),
                                 i.key.split("/")[0], i.period, ctx.exchange_period_s)
                 for i in ins}
        held: dict[str, object] = {i.key: None for i in ins}
        run_cfg = ctx.cfg["run"]
        self._waiter = _ReplyWaiter(rt, run_cfg, self.lost)
        self._pubs = rt.publishers(self.outputs())
        self.setup(rt)
        self._others = {n for n, p in ctx.nodes.items() if n != self.name and p.get("required", True)}
        rt.bus.watch_alive(lambda name, up: self._on_alive(rt, name, up))
        rt.declare_ready()
        self._wait_for_start(rt, self._others)
        if rt.stop.is_set():
            rt.send_control("stop", "interrupted")
            return
        self._wait_matched(rt)
        self.start(rt)
        rt.stats.state = "run"
        realtime = ctx.mode == "realtime"
        pacer = clock.Pacer(ctx.exchange_period_s)
        if realtime:
            clock.lower_timer_slack()
        if run_cfg["sched_fifo"]:
            # every thread: zenoh's receiving thread is on the exchange path too. Lockstep as well: the exchange is a
            # serial chain clock -> TSA -> clock, and at normal priority the recorder and the off-loop nodes, which
            # wake on the same messages, delay each link of it (docs/performance.md)
            rt.fifo = clock.try_sched_fifo(self.FIFO_PRIORITY, all_threads=True)
        self._waiter.start()
        try:
            reason = self._loop(rt, ins, boxes, held, pacer, realtime)
        finally:
            self._waiter.stop()
        rt.send_control("stop", reason)

    def _on_alive(self, rt, name: str, up: bool) -> None:
        """A liveliness token came or went (zenoh's thread): track who is alive; a required node gone during the run
        is lost (the loop ends the run or goes on degraded), and a blocked wait is woken to notice it."""
        if up:
            self.alive.add(name)
            if name in self.lost:
                self.lost.discard(name)
                rt.event("warning", "node_back", f"node '{name}' is alive again")
                self._waiter.wake()
        else:
            self.alive.discard(name)
            if rt.stats.state == "run" and name in self._others:
                self.lost.add(name)
                if name not in rt.stats.lost:
                    rt.stats.lost.append(name)
                rt.event("error", "node_lost", f"node '{name}' lost its liveliness token (its process is gone "
                         "or its link closed)")
                self._waiter.wake()

    def _consumed_outputs(self) -> dict[str, list[str]]:
        """{signal: [the required nodes that read it]} of this clock's outputs, from every node kind's reads() (given
        by the node's process in ctx.reads)."""
        ctx, out = self.ctx, {}
        keys = {sig: pub.key for sig, pub in self._pubs.items()}
        for n in sorted(self._others):
            for rel, mtype in (ctx.reads or {}).get(n, {}).items():
                want = busmod.sub_key(ctx.run_id, rel, mtype)
                for sig, ke in keys.items():
                    if busmod.keys_intersect(want, ke):
                        out.setdefault(sig, []).append(n)
        return out

    def _wait_matched(self, rt) -> None:
        """Before step 0: wait until every output a required node reads has a matching subscriber (zenoh's matching
        status), so that no first message goes to nobody. A token seen does not promise it: a node's subscription may
        reach this session over another link than its token. NodeError naming the signals and their readers after
        run.start_timeout_s."""
        wanted = self._consumed_outputs()
        timeout = self.ctx.cfg["run"]["start_timeout_s"]
        t_end = time.monotonic() + timeout
        while not rt.stop.is_set():
            missing = {sig: who for sig, who in wanted.items() if not self._pubs[sig].matching()}
            if not missing:
                return
            if time.monotonic() > t_end:
                what = "; ".join(f"{sig} (read by {', '.join(who)})" for sig, who in sorted(missing.items()))
                raise NodeError(f"timed out after {timeout} s waiting for the subscribers of {what}: their nodes are "
                                "alive but their subscriptions never reached this node; fix: check that every node "
                                "is on the same bus and run, and that the access control list lets them read it "
                                "(hil acl CONFIG)")
            time.sleep(0.002)

    def _wait_for_start(self, rt, others: set[str]) -> None:
        """Wait until every node in `others` is alive (its liveliness token). A node still starting (importing,
        loading its equivalent, compiling numba kernels) publishes stats and 'starting' events before it is ready: it
        is waited for as long as it does, run.start_timeout_s counting from its last word (from the start of the wait
        for a node not heard from). NodeError naming the node, its last phase and the setting otherwise."""
        from hil.runtime import wire

        timeout = self.ctx.cfg["run"]["start_timeout_s"]
        t0 = time.monotonic()
        heard: dict[str, float] = {}    # node -> when it last said something (stats or event), monotonic
        phase: dict[str, str] = {}      # node -> its last 'starting' event

        def _on(sample):
            try:
                msg = wire.decode(sample.payload.to_bytes(), run=self.ctx.run_id)
            except wire.WireError:
                return
            if msg.src in others and str(sample.key_expr).split("/")[2] == msg.src:
                heard[msg.src] = time.monotonic()
                if msg.type == "event" and msg.body["code"] == "starting":
                    phase[msg.src] = msg.body["text"]

        # only while waiting (a bus with access control may not let the clock read them: then the timeout counts
        # from the start of the wait, as it did before nodes said they were starting)
        subs = []
        for sig in ("stats", "event"):
            try:
                subs.append(rt.bus.session.declare_subscriber(f"hil/{self.ctx.run_id}/*/{sig}", _on))
            except Exception:
                pass
        try:
            while not rt.stop.is_set():
                missing = others - self.alive
                if not missing:
                    return
                now = time.monotonic()
                late = sorted(n for n in missing if now - heard.get(n, t0) > timeout)
                if late:
                    raise NodeError(self._start_timeout_text(late, missing, heard, phase, timeout))
                time.sleep(0.05)
        finally:
            for sub in subs:
                try:
                    sub.undeclare()
                except Exception:
                    pass

    def _start_timeout_text(self, late, missing, heard, phase, timeout) -> str:
        """The start-up timeout's message: per late node what was heard from it, and the fixes."""
        why = []
        for n in late:
            if n in heard:
                why.append(f"'{n}' was starting ({phase.get(n, 'no phase said')}) and has said nothing for "
                           f"{time.monotonic() - heard[n]:.1f} s: its process died, hangs or is stopped (its log "
                           "says which)")
            else:
                why.append(f"nothing heard from '{n}' (its process is not running, is on another bus, or has not "
                           "got as far as opening its bus)")
        alive = sorted(self.alive & set(self.ctx.nodes) - {self.name})
        return (f"timed out after {timeout} s waiting for node(s) {', '.join(late)} to be alive on run "
                f"'{self.ctx.run_id}' (still starting: {', '.join(sorted(missing - set(late))) or 'none'}; alive: "
                f"{', '.join(alive) or 'none'}): {'; '.join(why)}; fix: give start-up longer (--set "
                f"run.start_timeout_s=120), start it (`hil node NAME --config ...`), or check the bus endpoint "
                f"([bus] connect, {busmod.ENV_CONNECT})")

    def _lost_in_lockstep(self, rt, k: int) -> None:
        """Lockstep with a node lost: end the run naming it, or (run.keep_going) go on marked non-deterministic."""
        new = sorted(n for n in rt.stats.lost if n not in self._lost_seen)
        if not new:
            return
        self._lost_seen.update(new)
        names = ", ".join(f"'{n}'" for n in new)
        if not self.ctx.cfg["run"]["keep_going"]:
            raise NodeError(f"lockstep: node {names} lost at step {k} (its process is gone or its link closed); a "
                            "lockstep run cannot go on deterministically without it; fix: find why in its log and run "
                            "again, or set run.keep_going = true for a degraded continuation")
        if rt.stats.nondeterministic_from_k < 0:
            rt.stats.nondeterministic_from_k = k
        rt.event("error", "nondeterministic", f"lockstep: node {names} lost at step {k}; going on (run.keep_going) "
                 f"with its inputs held: this run is not deterministic from step {k}")

    def _loop(self, rt, ins, boxes, held, pacer, realtime) -> str:
        ctx = self.ctx
        drain, wait_reply = self._waiter.drain, self._wait_reply
        due_at, read = (sched := _Due(ins, boxes, ctx.delay_steps)).at, sched.read
        dt = ctx.exchange_period_s
        stats = rt.stats
        blist = sched.boxes
        perf_ns, mono_ns = time.perf_counter_ns, time.monotonic_ns
        pacer.start(0.001)
        for k in range(ctx.n_steps):
            if rt.stop.is_set():
                return "interrupted"
            if realtime:
                stats.lateness_us.add(pacer.wait(k) / 1e3)
            elif len(stats.lost) > len(self._lost_seen):
                self._lost_in_lockstep(rt, k)
            sched.begin(k)
            for box in blist:
                drain(box)
            for inp, box, src, m, due in due_at(k):
                if due and not realtime and not wait_reply(rt, box, m, inp.key, src, k):
                    break
                if read(box, m, held, inp.key) is None and due and inp.required:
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
        if not realtime:
            self._await_last_replies(rt, sched, ctx.n_steps)
        return "duration reached"

    def _wait_reply(self, rt, box, m: int, key: str, src: str, k: int) -> bool:
        """Lockstep at step k: block until the reply to step m is in its mailbox (unless it is there or its node is
        lost). False when the run is stopped; a node lost while waiting ends the run, or goes on degraded."""
        if box.max_k >= m or src in self._lost_seen or self._waiter.wait_for(box, m, key, src):
            return True
        if rt.stop.is_set():
            return False
        self._lost_in_lockstep(rt, k)
        return True

    def _await_last_replies(self, rt, sched: "_Due", k_end: int) -> None:
        """Lockstep, after the last step: wait for the replies that step k_end would read (the answers to the last
        requests) before the stop goes out. Without it a reply raced the stop, and two runs of the same config could
        differ by the last TSA or controller message in their recordings."""
        sched.begin(k_end)
        for box in sched.boxes:
            self._waiter.drain(box)
        for inp, box, src, m, due in sched.at(k_end):
            if due and not self._wait_reply(rt, box, m, inp.key, src, k_end):
                return


class _StreamGate:
    """What a Responder accepts on one key of the clock's streams: the next message of the stream, and nothing else.

    The clock publishes a stream at k = 0, P, 2P, ... with t_s = k T_x, in order (P: the stream's period). Lockstep:
    exactly the next one (k = last + P, starting at 0), so no message from outside (old, repeated, future k, t_s
    far away) changes what the node computes. Realtime: any later k on the period (messages can be lost on impaired
    links), but none beyond where the clock can be by now: it is paced and started after this node was ready, so
    k <= (now - ready) / T_x (plus, for a node that joined a running run, how far the run was when it joined); a
    message from the future cannot make the node refuse the real ones. Its state is three numbers whatever arrives."""

    def __init__(self, src: str, period: int | None, ctx: Context, lockstep: bool, t_ready: float):
        self.src, self.period, self.lockstep = src, period, lockstep
        self.dt_s, self.n_steps = ctx.exchange_period_s, ctx.n_steps
        self.last_k = -(period or 1)
        self.t_ready, self.joined_k = t_ready, None

    def admit(self, msg) -> str:
        """'' (and the message becomes the stream's last) or why it is refused."""
        k, P = msg.k, self.period
        if msg.src != self.src:
            return f"src={msg.src!r}, this stream comes from {self.src!r}"
        if not 0 <= k <= self.n_steps or (P and k % P):
            return f"k={k} is not a step of this stream (0..{self.n_steps}, every {P or 1})"
        if not _t_matches(msg.t_s, k, self.dt_s):
            return f"t_s={msg.t_s!r} is not k T_x = {k * self.dt_s!r}"
        if self.lockstep and P:
            if k != self.last_k + P:
                return f"k={k}, the next step of this stream is {self.last_k + P}"
        elif k <= self.last_k:
            return f"k={k}, already at step {self.last_k}"
        elif not self.lockstep:   # realtime: the clock is paced, it cannot be ahead of the wall clock
            reach = (time.monotonic() - self.t_ready) / self.dt_s
            if self.joined_k is None:      # the first message: how far the run already was when this node joined
                self.joined_k = max(0.0, k - reach)
            elif k > reach + self.joined_k + 2 * (P or 1) + 1:
                return f"k={k} is ahead of where the clock can be by now (step {reach + self.joined_k:.0f})"
        self.last_k = k
        return ""


class Responder(NodeBase):
    """A node that reacts to messages. Subclasses define subscriptions() and handle(key, msg) -> {signal: body}."""

    def subscriptions(self) -> dict[str, str]:
        """{'<node>/<signal>' key (wildcards allowed): message type}: what the kind reads (NodeBase.reads)."""
        return self.reads(self.name, self.params, self.ctx.cfg)

    def stream_period(self, rel: str) -> int | None:
        """Period [exchange steps] of the clock's stream on subscription key `rel`, if the node knows it: in lockstep
        its messages must then come exactly in turn (_StreamGate). None: not known (every message of the clock's
        streams is still checked for its source, k, t_s and order)."""
        return None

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
        lockstep = self.ctx.mode == "lockstep"
        gates: dict[str, _StreamGate | None] = {}
        t_ready = time.monotonic()    # (re)set just before the node declares itself ready
        periods = {rel: self.stream_period(rel) for rel in self.subscriptions()}

        def _gate(rel):
            """The gate of a concrete key (one per key; only keys of this node's subscriptions reach here)."""
            if rel not in gates:
                import fnmatch

                pat = next((p for p in periods if fnmatch.fnmatchcase(rel, p.replace("**", "*"))), None)
                src = rel.split("/", 1)[0]
                P = periods.get(pat)
                gates[rel] = _StreamGate(src, P, self.ctx, lockstep, t_ready) if P or src == self.ctx.clock else None
            return gates[rel]

        def _on(key, msg, recv_ns):
            with lock:
                if rt.stop.is_set():
                    return
                rel = key[n_prefix:]
                gate = _gate(rel)
                if gate is not None:
                    before = gate.last_k
                    why = gate.admit(msg)
                    if why:   # not the message this stream expects now: counted, dropped, nothing changed
                        rt.bus.rejects.reject(WireError("wrong_src" if why.startswith("src") else "bad_step", why),
                                              key)
                        return
                stats.latency_us.add((recv_ns - msg.wall_ns) / 1e3)
                t0 = time.perf_counter_ns()
                try:
                    out = self.handle(rel, msg)
                except (ValueError, ArithmeticError) as e:  # bad content that passed the wire checks: count, go on
                    if gate is not None:   # the step is still the stream's next: the genuine message can take it
                        gate.last_k = before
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
        t_ready = time.monotonic()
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

    def __init__(self, name: str, ctx: Context, bus_mode: str | None = None):
        # opened before the node is built (run_node), so that a slow start-up is seen on the bus: stats in state
        # 'configure' every stats period and 'starting' events (phase)
        self.node: NodeBase | None = None
        self.ctx = ctx
        self.bus = busmod.Bus(ctx.run_id, name, ctx.cfg["bus"], mode=bus_mode)
        self.stats = Stats(ctx.mode)      # the node's (run_node hands it over once the node is built)
        self.stop = threading.Event()       # this process was asked to stop (signal)
        self.run_over = threading.Event()   # the clock node said the run is over
        self.fifo = False
        self._stats_pub = self.bus.publisher("stats", "stats", "record")
        self._control_pub = self.bus.publisher("control", "control", "record")
        self._event_pub = self.bus.publisher("event", "event", "record")
        # only the clock ends a run: a stop on another node's key, or in the clock's name from elsewhere, is refused
        self.bus.subscribe(f"hil/{ctx.run_id}/{ctx.clock}/control", self._on_control, expect_type="control")

    def _on_control(self, key, msg, recv_ns):
        from hil.runtime.wire import WireError

        if msg.src != self.ctx.clock:
            self.bus.rejects.reject(WireError("wrong_src", f"control from {msg.src!r}, only the clock "
                                                           f"{self.ctx.clock!r} ends a run"), key)
        elif msg.body["cmd"] == "stop":
            self.run_over.set()

    def publishers(self, outputs: dict[str, Output]) -> dict:
        return {sig: (self._event_pub if sig == "event" else self.bus.publisher(sig, o.mtype, o.qos))
                for sig, o in outputs.items()}

    def event(self, level: str, code: str, text: str) -> None:
        """Publish an event (recorded; the launcher shows warnings and errors)."""
        log.log(logging.ERROR if level == "error" else logging.WARNING if level == "warning" else logging.INFO,
                "event %s: %s", code, text)
        self._event_pub.send({"level": level, "code": code, "text": text}, self.stats.steps, self.stats.t_s)

    def phase(self, text: str) -> None:
        """Say what start-up is doing (an info event 'starting'; NodeBase.starting): the clock and `hil run` show it."""
        self.event("info", "starting", text)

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

    def follow_recorders(self, names: set[str]) -> None:
        """Follow the recorders' stats (which nodes' final stats they hold) and liveliness, for wait_recorded."""
        self._recorded: dict[str, set[str]] = {}
        self._recorders_alive: set[str] = set()
        for r in names:
            self.bus.subscribe(busmod.key(self.ctx.run_id, r, "stats"), self._on_recorder_stats, expect_type="stats")

        def _alive(name, up):
            if name in names:
                (self._recorders_alive.add if up else self._recorders_alive.discard)(name)
        self.bus.watch_alive(_alive)

    def _on_recorder_stats(self, key, msg, recv_ns):
        if key.split("/")[2] == msg.src:
            self._recorded[msg.src] = set(filter(None, msg.body.get("finals_recorded", "").split(",")))

    def wait_recorded(self, names: set[str], timeout_s: float) -> set[str]:
        """After this node's final stats: wait until every live recorder says it holds them (zenoh drops what is
        still queued when a session closes: on a loaded machine a node's last messages were lost that way, and its
        recording flagged incomplete). Returns the recorders that did not confirm (gone ones are not waited for)."""
        name = self.bus.node
        t_end = time.monotonic() + timeout_s
        while True:
            pending = {r for r in names if r in self._recorders_alive and name not in self._recorded.get(r, ())}
            if not pending or time.monotonic() > t_end:
                return pending
            time.sleep(0.02)


def stop_on_signals(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set `stop`. The handlers take no lock: a handler runs in the main thread between two
    bytecodes, possibly inside Event.set or Event.wait holding the event's lock (a second signal during the first
    handler did that: the node hung forever); a plain append is safe, and a small thread turns it into the event."""
    signalled: list[int] = []

    def _watch():
        while not signalled and not stop.is_set():
            time.sleep(0.02)
        stop.set()

    signal.signal(signal.SIGINT, lambda signum, frame: signalled.append(signum))
    signal.signal(signal.SIGTERM, lambda signum, frame: signalled.append(signum))
    threading.Thread(target=_watch, name="signals", daemon=True).start()
