"""An in-process harness: a config's clock node and responders driven step by step in one process, without zenoh.

The node objects are the real ones (built from the registry, as `hil node` builds them); only the bus is replaced by
a router of plain function calls that keeps lockstep's order: the clock steps k, its outputs are encoded and decoded
as on the wire and handed to every responder that reads them, whose replies go back the same way into the clock's
mailboxes, read on ClockNode's own schedule (_Mailbox and _Due of hil/runtime/node.py: the newest reply with k <= the
due step, at each input's period and declared latency). A lockstep run in the harness therefore gives the payloads
of a lockstep run over the bus, bit for bit (tests/test_harness.py checks it against `hil run`), in a fraction of the
time and with no process to start: node logic can be tested step by step, while the integration tests keep real
processes and real zenoh sessions.

A node lost (its process gone) is `lose(name)`, and `back(name)` when it returns: the clock is told as by its
liveliness token, and goes on (run.keep_going) or ends the run as in lockstep over the bus.

Not modelled: realtime pacing, lost or late messages, liveliness tokens themselves, the Responders' stream gates
(_StreamGate), the recorder and the viewer (their nodes are skipped), nodes of other languages (kind `external`: give
the harness a stand-in node of yours instead).
"""
from __future__ import annotations

import fnmatch
import time
from dataclasses import replace

from hil.runtime import messages  # noqa: F401  (registers the runtime's message types)
from hil.runtime import registry, wire
from hil.runtime.node import ClockNode, Context, NodeError, Responder, Stats, _Due, _Mailbox

SKIPPED_KINDS = ("recorder", "viewer", "external")


class HarnessError(RuntimeError):
    """A node refused a message or a query could not be answered in the harness; the text names the node and why."""


class _NoWait:
    """The clock's reply waiter where nothing blocks: the harness never waits for a reply (ClockNode._on_alive wakes
    it when a node is lost or back)."""

    def wake(self) -> None:
        pass


class _Rejects:
    """Counts refusals by reason, as the bus's RejectCounter does (the harness also keeps the details)."""

    def __init__(self):
        self.counts: dict[str, int] = {}
        self.details: list[tuple[str, str, str]] = []

    def reject(self, err, key: str) -> None:
        self.counts[err.reason] = self.counts.get(err.reason, 0) + 1
        self.details.append((err.reason, key, str(err)))


class _Publisher:
    def __init__(self, h: "Harness", node: str, signal: str, mtype: str):
        self.h, self.node, self.signal, self.type, self.seq = h, node, signal, mtype, 0

    def send(self, body: dict, k: int, t_s: float) -> None:
        self.seq += 1
        data = wire.encode_parts(self.type, body, self.h.ctx.run_id, self.node, k, t_s, 0, self.seq)
        self.h._deliver(f"{self.node}/{self.signal}", self.type, data)


class _Bus:
    """What the nodes use of hil.runtime.bus.Bus: their queryables, queries, refusal counts."""

    def __init__(self, h: "Harness", node: str):
        self.h, self.node, self.rejects = h, node, _Rejects()

    def serve(self, signal: str, mtype: str, make_body) -> None:
        self.h._queryables[(self.node, signal)] = (mtype, make_body)

    def query(self, node: str, signal: str, expect_type: str, timeout_s: float = 10.0) -> list:
        if (node, signal) not in self.h._queryables:
            return []
        mtype, make_body = self.h._queryables[(node, signal)]
        bodies = make_body()
        run = self.h.ctx.run_id
        return [wire.decode(wire.encode(wire.Message(type=mtype, body=b, run=run, src=node)), expect_type, run)
                for b in (bodies if isinstance(bodies, list) else [bodies])]


class _Runtime:
    """What a node uses of hil.runtime.node.Runtime: its bus, stats, events and publishing helpers."""

    def __init__(self, h: "Harness", node: str):
        self.h, self.name = h, node
        self.bus = _Bus(h, node)
        self.stats = Stats(h.ctx.mode)
        self.events: list[tuple[int, str, str, str]] = []   # (step, level, code, text)

    def event(self, level: str, code: str, text: str) -> None:
        self.events.append((self.h.k, level, code, text))

    def phase(self, text: str) -> None:
        pass

    def publishers(self, outputs: dict) -> dict:
        return {sig: _Publisher(self.h, self.name, sig, o.mtype) for sig, o in outputs.items()}

    def publish(self, pubs: dict, out: dict | None, k: int, t_s: float) -> None:
        for sig, body in (out or {}).items():
            if body is not None:
                pubs[sig].send(body, k, t_s)


class Harness:
    """A config's nodes in this process (lockstep only). `run(n)` steps the clock n exchanges; `messages` holds every
    message published, by '<node>/<signal>' (decoded), `events` every node's events, `rejects` its refusals."""

    def __init__(self, cfg: dict, nodes: dict | None = None):
        """cfg: a resolved config (hil.runtime.config.load). nodes: {name: node object} to use instead of building
        that node from its kind (a stand-in for an external node, or an instrumented one)."""
        if cfg["run"]["mode"] != "lockstep":
            raise HarnessError("the harness runs lockstep only; fix: --set run.mode=\"lockstep\" (or load the config "
                               "with that override)")
        self.cfg, self.ctx = cfg, Context.from_config(cfg)
        self.k = 0
        self._queryables: dict = {}
        self.messages: dict[str, list] = {}
        self.rt: dict[str, _Runtime] = {}
        self.nodes = {}
        reads = {}
        for name, table in cfg["nodes"].items():
            if nodes and name in nodes:
                self.nodes[name] = nodes[name]
                continue
            if table["kind"] in SKIPPED_KINDS:
                continue
            cls = registry.resolve(table["kind"], source=f"[nodes.{name}] kind")
            reads[name] = cls.reads(name, table, cfg)
            self.nodes[name] = cls(name, table, replace(self.ctx, reads=reads))
        self.clock = self.nodes.get(cfg["clock"])
        if not isinstance(self.clock, ClockNode):
            raise HarnessError(f"the clock node {cfg['clock']!r} is not a ClockNode in this process")
        self.responders = {n: node for n, node in self.nodes.items() if isinstance(node, Responder)}
        self._routes = {n: list(node.subscriptions()) for n, node in self.responders.items()}
        self._pubs = {}
        for name, node in self.nodes.items():
            rt = self.rt[name] = _Runtime(self, name)
            node.stats = rt.stats
            self._pubs[name] = rt.publishers(node.outputs())
            node.setup(rt)
        ins = self.clock.inputs()
        self._boxes = {i.key: _Mailbox(None, i.key.split("/")[0], i.period, self.ctx.exchange_period_s) for i in ins}
        self._due = _Due(ins, self._boxes, self.ctx.delay_steps)   # ClockNode's own schedule of its inputs
        self._held = {i.key: None for i in ins}
        self._started = False
        self.lost: set[str] = set()        # nodes made lost (lose()): they get nothing and answer nothing
        # what the clock's process gives it (ClockNode.run): the required nodes it watches, a waiter to wake
        self.clock._others = {n for n in self.nodes if n != self.clock.name
                              and cfg["nodes"][n].get("required", True)}
        self.clock._waiter = _NoWait()

    @property
    def events(self) -> dict[str, list]:
        return {n: rt.events for n, rt in self.rt.items()}

    @property
    def rejects(self) -> dict[str, dict[str, int]]:
        return {n: dict(rt.bus.rejects.counts) for n, rt in self.rt.items()}

    def _deliver(self, rel: str, mtype: str, data: bytes) -> None:
        """A message published on '<node>/<signal>': recorded, to the clock's mailbox if it is one of its inputs, and
        handled by every responder that reads it (their replies are delivered in turn, depth first)."""
        run = self.ctx.run_id
        msg = wire.decode(data, expect_type=mtype, run=run)
        self.messages.setdefault(rel, []).append(msg)
        box = self._boxes.get(rel)
        if box is not None:
            why = box.put(msg)
            if why:
                self.rt[self.clock.name].bus.rejects.reject(wire.WireError("bad_step", why), f"hil/{run}/{rel}")
        for name, pats in self._routes.items():
            if name in self.lost:
                continue
            if any(fnmatch.fnmatchcase(rel, p.replace("**", "*")) for p in pats):
                node, rt = self.responders[name], self.rt[name]
                got = wire.decode(data, expect_type=mtype, run=run)   # each reader its own copy, as on the bus
                try:
                    out = node.handle(rel, got)
                except (ValueError, ArithmeticError) as e:
                    rt.bus.rejects.reject(wire.WireError("handler", f"{type(e).__name__}: {e}"), f"hil/{run}/{rel}")
                    continue
                rt.stats.steps += 1
                rt.stats.t_s = got.t_s
                rt.publish(self._pubs[name], out, got.k, got.t_s)

    def start(self) -> None:
        """The clock's start(): it fetches what it needs from the responders' queryables."""
        if not self._started:
            for rt in self.rt.values():
                rt.stats.state = "run"
            self.clock.start(self.rt[self.clock.name])
            self._started = True

    def lose(self, name: str) -> None:
        """Node `name` is gone, as when its process dies: from now on it gets no message and answers nothing, and the
        clock is told as by its liveliness token (its `node_lost` event). As in a lockstep run over the bus, the next
        step then ends the run naming it (NodeError), unless run.keep_going: the clock goes on with its inputs held,
        marked not deterministic from that step, and never waits for that node again."""
        if name not in self.nodes or name == self.clock.name:
            raise HarnessError(f"lose({name!r}): not a responder of this harness (nodes: {', '.join(self.nodes)})")
        self.start()
        self.lost.add(name)
        self.clock._on_alive(self.rt[self.clock.name], name, False)

    def back(self, name: str, node=None) -> None:
        """Node `name` alive again (its `node_back` event): it gets the clock's messages again. node: a new object
        for it (a restarted process starts afresh), else the same one goes on."""
        if name not in self.lost:
            raise HarnessError(f"back({name!r}): not a lost node (lost: {', '.join(sorted(self.lost)) or 'none'})")
        if node is not None:
            rt = self.rt[name] = _Runtime(self, name)
            node.stats = rt.stats
            rt.stats.state = "run"
            self.nodes[name] = self.responders[name] = node
            self._routes[name] = list(node.subscriptions())
            self._pubs[name] = rt.publishers(node.outputs())
            node.setup(rt)
        self.lost.discard(name)
        self.clock._on_alive(self.rt[self.clock.name], name, True)

    def step(self) -> dict:
        """One exchange k of the clock (inputs due at k, its step, its outputs delivered); returns its outputs."""
        self.start()
        k, dt = self.k, self.ctx.exchange_period_s
        rt = self.rt[self.clock.name]
        clk = self.clock
        if len(rt.stats.lost) > len(clk._lost_seen):
            clk._lost_in_lockstep(rt, k)     # ends the run naming the node, or goes on degraded (run.keep_going)
        self._due.begin(k)
        for inp, box, src, m, due in self._due.at(k):
            if due and box.max_k < m and src not in clk._lost_seen:
                raise HarnessError(f"step {k}: no reply on {inp.key} for step {m} (its node did not answer the "
                                   f"request; its refusals: {self.rejects.get(src)})")
            if self._due.read(box, m, self._held, inp.key) is None and due and inp.required:
                rt.stats.stale_inputs += 1
        t0 = time.perf_counter_ns()
        out = self.clock.step(k, k * dt, self._held)
        rt.stats.compute_us.add((time.perf_counter_ns() - t0) / 1e3)
        rt.stats.steps += 1
        rt.stats.t_s = k * dt
        self.k += 1
        rt.publish(self._pubs[self.clock.name], out, k, k * dt)
        return out

    def run(self, n_steps: int | None = None) -> "Harness":
        """n_steps exchanges (default: the rest of run.duration_s)."""
        n = self.ctx.n_steps - self.k if n_steps is None else n_steps
        for _ in range(n):
            self.step()
        return self

    def close(self) -> None:
        for node in self.nodes.values():
            try:
                node.close()
            except Exception as e:   # a node's cleanup must not hide another's
                raise NodeError(f"closing: {e}") from e
