"""The one place that opens zenoh sessions and declares publishers with the right QoS.

Key expressions: hil/<run>/<node>/<signal>; liveliness tokens hil/<run>/alive/<node>.
Endpoints come from config ([bus] connect) or the environment variable HIL_ZENOH_CONNECT (comma-separated,
it wins over the config), so docker-compose and two-host setups only change the environment.
"""
from __future__ import annotations

import json
import os
import queue
import socket
import threading
import time

import zenoh

from hil.runtime import impair, security, wire
from hil.runtime.keys import (EXCHANGE_CHUNK, alive_key, is_exchange, key, keys_intersect, logical_key,  # noqa: F401
                              sub_key, wire_key)

ENV_CONNECT = "HIL_ZENOH_CONNECT"
ENV_LOWLATENCY = "HIL_ZENOH_LOWLATENCY"   # "1": [bus] lowlatency for this process (docker, external nodes)
ENV_MODE = "HIL_ZENOH_MODE"   # "client" | "peer": [bus] mode for this process (docker-compose: client of its router)
DEFAULT_ROUTER_PORT = 7447
DEFAULT_LEASE_MS = 60000   # [bus] lease_ms: how long a stalled process keeps its links (docs/architecture.md)


TAP_MAX = 64            # exchange messages per tap batch (a killed node loses at most these from the recording)
TAP_MAX_S = 0.05        # and at most this old [s]


def connect_endpoints(bus_cfg: dict, use_env: bool = True) -> list[str]:
    """[bus] connect, or HIL_ZENOH_CONNECT when set (use_env: not for the router, which connects only to other
    routers)."""
    env = os.environ.get(ENV_CONNECT, "").strip() if use_env else ""
    if env:
        return [e.strip() for e in env.split(",") if e.strip()]
    return list(bus_cfg.get("connect", []))


LOWLATENCY_MAX_PAYLOAD = 60000


def lowlatency(bus_cfg: dict) -> bool:
    """[bus] lowlatency, or HIL_ZENOH_LOWLATENCY=1 in the environment."""
    return bool(bus_cfg.get("lowlatency", False)) or os.environ.get(ENV_LOWLATENCY, "") == "1"


def session_mode(bus_cfg: dict, mode: str | None = None, use_env: bool = True) -> str:
    """The zenoh mode of this process' session: the caller's (the router's), else HIL_ZENOH_MODE when set, else
    [bus] mode (default peer). Why the variable: in containers a peer advertises only the addresses it listens on
    (tcp/127.0.0.1), which the others cannot reach, so compose makes every node a client of its router and leaves
    the config, which every node must resolve alike, untouched."""
    if mode:
        return mode
    env = os.environ.get(ENV_MODE, "").strip() if use_env else ""
    if env:
        if env not in ("peer", "client"):
            raise ValueError(f"{ENV_MODE}={env!r}: allowed 'peer' or 'client'; fix: export {ENV_MODE}=client (a node "
                             "behind a router) or unset it")
        return env
    return bus_cfg.get("mode", "peer")


def zenoh_config(bus_cfg: dict, mode: str | None = None, listen: list[str] | None = None,
                 use_env: bool = True) -> zenoh.Config:
    """Build a zenoh config: mode, endpoints, multicast scouting (off by default), lease and BLOCK wait."""
    conf = zenoh.Config()
    mode = session_mode(bus_cfg, mode, use_env)
    conf.insert_json5("mode", json.dumps(mode))
    eps = connect_endpoints(bus_cfg, use_env)
    if eps:
        conf.insert_json5("connect/endpoints", json.dumps(eps))
    lst = listen if listen is not None else list(bus_cfg.get("listen", []))
    if lst:
        conf.insert_json5("listen/endpoints", json.dumps(lst))
    elif mode == "peer":
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(bus_cfg.get("multicast_scouting", False))))
    user, pw = security.credentials(bus_cfg)
    if user:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": pw}))
    tls = tls_config(bus_cfg)
    if tls:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    if lowlatency(bus_cfg):
        # frames are written by the publishing thread itself (no queue, no transmission thread); needs QoS off on
        # every session of the run (zenoh refuses links between sessions that disagree)
        conf.insert_json5("transport/unicast/lowlatency", "true")
        conf.insert_json5("transport/unicast/qos/enabled", "false")
    # slowness is not loss: a process stopped for seconds (SIGSTOP, a page-out, a loaded machine) keeps its links and
    # its liveliness token for lease_ms, and a publisher blocked by a slow subscriber (BLOCK) waits as long before
    # zenoh closes the link (its default is 5 s, then the messages are gone); a process that dies is seen at once
    # anyway, its sockets close
    lease = int(bus_cfg.get("lease_ms", DEFAULT_LEASE_MS))
    conf.insert_json5("transport/link/tx/lease", str(lease))
    conf.insert_json5("transport/link/tx/keep_alive", "4")
    conf.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close", str(lease * 1000))
    # no shared memory: zenoh 1.x sends messages over 3 kB between processes of one host through a 16 MiB SHM pool by
    # default; when a subscriber falls behind (a stopped recorder, a loaded machine) the pool runs out and large
    # messages are lost, or reclaimed while still unread and arrive corrupted (measured: issue 14,
    # docs/performance.md). Over TCP, BLOCK back-pressure holds them instead
    conf.insert_json5("transport/shared_memory/enabled", "false")
    return conf


def tls_config(bus_cfg: dict) -> dict:
    """zenoh's transport/link/tls section from [bus] tls_* (empty: no TLS settings)."""
    out = {}
    if bus_cfg.get("tls_root_ca"):
        out["root_ca_certificate"] = bus_cfg["tls_root_ca"]
    if bus_cfg.get("tls_certificate"):
        out["listen_certificate"] = bus_cfg["tls_certificate"]
        out["listen_private_key"] = bus_cfg.get("tls_private_key", "")
    if bus_cfg.get("tls_mtls"):
        out.update(enable_mtls=True, connect_certificate=bus_cfg.get("tls_certificate", ""),
                   connect_private_key=bus_cfg.get("tls_private_key", ""))
    return out


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A currently free TCP port on host (for a per-run embedded router)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def wait_listening(endpoint: str, timeout_s: float = 15.0) -> bool:
    """Wait until a tcp/<host>:<port> endpoint accepts connections (a router that is still starting)."""
    host, port = endpoint.split("/", 1)[-1].rsplit(":", 1)
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def open_session(conf_fn, timeout_s: float = 10.0):
    """zenoh.open with retries: a router started a moment ago may not listen yet."""
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(conf_fn())
        except zenoh.ZError:
            if time.monotonic() > t_end:
                raise
            time.sleep(0.2)


class BusError(RuntimeError):
    """The bus could not be opened (no router at the endpoints, a refused link): the text names the endpoints, the
    session mode and the fix."""


class QueryError(RuntimeError):
    """A node's queryable answered with an error (Bus.serve): the text names the node, the signal and the cause."""


class Publisher:
    """Publishes typed messages on one key with header fields filled in (run, src, seq, wall_ns)."""

    def __init__(self, bus: "Bus", signal: str, mtype: str, qos: str):
        self.bus, self.signal, self.type = bus, signal, mtype
        self.key = wire_key(bus.run, bus.node, signal, mtype)
        self.seq = 0
        # an exchange message goes to its one consumer only (one link per put: with the recorder as a second
        # destination every exchange paid a second socket write and a wake-up of the recorder, measured in
        # docs/performance.md); its copy reaches the recorder in the node's tap batches
        self._tap = bus.tap_add if is_exchange(mtype) else None
        if qos == "loop":  # boundary exchange and commands: low latency, never queued behind bulk data
            self._pub = bus.session.declare_publisher(
                self.key, congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.REAL_TIME,
                express=True)
        elif qos == "record":  # everything else: BLOCK so the recorder misses nothing
            self._pub = bus.session.declare_publisher(
                self.key, congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.DATA)
        else:
            raise ValueError(f"qos must be 'loop' or 'record', not {qos!r}")

    def matching(self) -> bool:
        """True when zenoh knows of a subscriber this publisher's messages reach (its matching status)."""
        return self._pub.matching_status.matching

    def send(self, body: dict, k: int, t_s: float) -> None:
        self.seq += 1
        data = wire.encode_parts(self.type, body, self.bus.run, self.bus.node, k, t_s, time.time_ns(), self.seq)
        if len(data) > self.bus.max_payload:
            raise ValueError(f"{self.key}: a {len(data)} B message does not fit zenoh's low-latency transport "
                             f"(at most {self.bus.max_payload} B, no fragmentation); fix: [bus] lowlatency = false, "
                             "or smaller messages")
        self._pub.put(data)
        pub = self.bus.published
        pub[self.signal] = pub.get(self.signal, 0) + 1
        if self._tap is not None:
            self._tap(self.signal, data, k, t_s)


class Bus:
    """A node's zenoh session: typed publishers, validated subscriptions, liveliness."""

    def __init__(self, run: str, node: str, bus_cfg: dict, mode: str | None = None):
        self.run, self.node = run, node
        user, _ = security.credentials(bus_cfg)
        if security.auth_on(bus_cfg) or user is not None:
            # with access control every message passes the router, which enforces it (no direct peer links)
            mode = "client"
            if user is None:
                raise security.SecurityError(
                    f"{node}: the run's bus has authentication on but this process has no credentials; fix: "
                    f"{security.ENV_CREDENTIALS}=<file with this node's user:password line> (`hil run` gives its "
                    f"nodes theirs; `hil secrets CONFIG DIR` writes one per node), or {security.ENV_USER} and "
                    f"{security.ENV_PASSWORD}")
        try:
            session_mode(bus_cfg, mode)       # a bad HIL_ZENOH_MODE is this error too, not a traceback
        except ValueError as e:
            raise BusError(str(e)) from None
        try:
            self.session = open_session(lambda: zenoh_config(bus_cfg, mode=mode))
        except zenoh.ZError as e:
            eps = connect_endpoints(bus_cfg)
            raise BusError(f"cannot open the bus as a {session_mode(bus_cfg, mode)} connected to "
                           f"{', '.join(eps) or 'no endpoint'} ({str(e).split('!')[0]}); fix: start the router first "
                           f"(docker-compose: the 'router' service; `hil router`), or point {ENV_CONNECT} (or [bus] "
                           "connect) at a running one") from None
        self.rejects = wire.RejectCounter(node)
        self.published: dict[str, int] = {}
        self.received: dict[str, int] = {}
        self._subs = []
        self._token = None
        self._lock = threading.Lock()
        self.impair_rules = list(bus_cfg.get("impair", []))
        # zenoh's low-latency transport does not fragment: a message larger than one batch (64 KiB) would break the
        # link, so publishing refuses it
        self.max_payload = LOWLATENCY_MAX_PAYLOAD if lowlatency(bus_cfg) else 1 << 62
        self.impaired: dict[str, int] = {}
        self._tap_sig: list[str] = []
        self._tap_data: list[bytes] = []
        self._tap_t0 = 0.0
        self._tap_last = (0, 0.0)
        self._tap_pub = None
        self._tap_lock = threading.Lock()

    # --- the tap: copies of this node's exchange messages, in batches, for the recorder
    def tap_add(self, signal: str, data: bytes, k: int, t_s: float) -> None:
        with self._tap_lock:
            if not self._tap_data:
                self._tap_t0 = time.monotonic()
            self._tap_sig.append(signal)
            self._tap_data.append(data)
            self._tap_last = (k, t_s)
            if len(self._tap_data) >= TAP_MAX or time.monotonic() - self._tap_t0 >= TAP_MAX_S:
                self._tap_flush(k, t_s)

    def tap_flush(self) -> None:
        """Send what the tap holds (at the end of the node, before its session closes)."""
        with self._tap_lock:
            if self._tap_data:
                self._tap_flush(*self._tap_last)

    def _tap_flush(self, k: int, t_s: float) -> None:
        if self._tap_pub is None:
            self._tap_pub = Publisher(self, "tap", "tap", "record")
        body = {"signals": ",".join(self._tap_sig), "payloads": self._tap_data}
        self._tap_sig, self._tap_data = [], []
        self._tap_pub.send(body, k, t_s)

    # --- publishing
    def publisher(self, signal: str, mtype: str, qos: str = "record") -> Publisher:
        return Publisher(self, signal, mtype, qos)

    def count_published(self, signal: str) -> None:
        self.published[signal] = self.published.get(signal, 0) + 1

    # --- subscribing
    def subscribe(self, keyexpr: str, callback, expect_type: str | None = None) -> None:
        """Call callback(key, msg, recv_ns) for every valid message; invalid ones are counted and dropped."""

        def _on_sample(sample):
            recv_ns = time.time_ns()
            k = logical_key(str(sample.key_expr))
            try:
                msg = wire.decode(sample.payload.to_bytes(), expect_type=expect_type, run=self.run)
            except wire.WireError as e:
                self.rejects.reject(e, k)
                return
            with self._lock:
                self.received[k] = self.received.get(k, 0) + 1
            try:
                callback(k, msg, recv_ns)
            except Exception as e:  # a handler bug must not kill zenoh's thread silently
                self.rejects.reject(wire.WireError("handler", f"handler raised {type(e).__name__}: {e}"), k)

        rule = impair.matching(self.impair_rules, self.run, keyexpr)
        if rule is not None:  # robustness tests: the bus misbehaves on this link
            imp = impair.Impairment(rule, self.impaired, self._lock)
            self._subs.append(self.session.declare_subscriber(keyexpr, lambda s: imp(_on_sample, s)))
            return
        self._subs.append(self.session.declare_subscriber(keyexpr, _on_sample))

    def inbox(self, keyexpr: str, expect_type: str | None = None, capacity: int = 4096) -> "Inbox":
        """A validated subscription read by the thread that uses it (Inbox.get): no Python callback thread and no
        GIL hand-off per sample on the exchange path."""
        return Inbox(self, keyexpr, expect_type, capacity)

    def raw_inbox(self, keyexpr: str, capacity: int = 1 << 16) -> "RawInbox":
        """An undecoded subscription read by the thread that uses it (the recorder)."""
        return RawInbox(self, keyexpr, capacity)

    def subscribe_raw(self, keyexpr: str, callback) -> None:
        """Call callback(sample) for every sample, undecoded (the recorder)."""
        self._subs.append(self.session.declare_subscriber(keyexpr, callback))

    # --- queries (models served once, e.g. the FDNE model the EMT node fetches at start)
    def serve(self, signal: str, mtype: str, make_body) -> None:
        """Answer gets on hil/<run>/<node>/<signal> with a message whose body is make_body() (or one message per
        body when it returns a list). If make_body raises, the answer is an error reply (zenoh reply_err) whose
        UTF-8 text names this node, the signal and the exception, so the caller sees why (Bus.query raises it)."""
        k = key(self.run, self.node, signal)

        def _on_query(query):
            try:
                bodies = make_body()
                data = [wire.encode(wire.Message(type=mtype, body=body, run=self.run, src=self.node,
                                                 wall_ns=time.time_ns()))
                        for body in (bodies if isinstance(bodies, list) else [bodies])]
                for d in data:
                    query.reply(k, d)
            except Exception as e:  # a failing model must not kill zenoh's thread: the caller gets the error
                self.rejects.reject(wire.WireError("handler", f"serving {signal}: {type(e).__name__}: {e}"), k)
                try:
                    query.reply_err(f"node '{self.node}' could not answer {self.node}/{signal}: "
                                    f"{type(e).__name__}: {e}".encode())
                except Exception:   # the session is closing
                    pass

        self._subs.append(self.session.declare_queryable(k, _on_query))

    def query(self, node: str, signal: str, expect_type: str, timeout_s: float = 10.0) -> list:
        """Get the messages another node's queryable answers (retrying until timeout_s); [] if nobody answered.
        QueryError (with the serving node's text) if it answered with an error."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            got, errors = [], []
            for reply in self.session.get(key(self.run, node, signal), timeout=min(2.0, timeout_s)):
                if reply.ok is None:   # an error reply: the serving node's (Bus.serve), or zenoh's own 'Timeout'
                    text = reply.err.payload.to_bytes().decode("utf-8", "replace")
                    if text != "Timeout":
                        errors.append(text)
                    continue
                try:
                    got.append(wire.decode(reply.ok.payload.to_bytes(), expect_type=expect_type, run=self.run))
                except wire.WireError as e:
                    self.rejects.reject(e, key(self.run, node, signal))
                except Exception:
                    continue
            if got:
                return got
            if errors:
                raise QueryError("; ".join(dict.fromkeys(errors)))
            time.sleep(0.1)
        return []

    # --- liveliness
    def declare_alive(self) -> None:
        self._token = self.session.liveliness().declare_token(alive_key(self.run, self.node))

    def alive_nodes(self) -> set[str]:
        """Names of the nodes of this run whose liveliness token is present now."""
        names = set()
        for reply in self.session.liveliness().get(alive_key(self.run), timeout=1.0):
            try:
                names.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
            except Exception:
                pass
        return names

    def watch_alive(self, callback) -> None:
        """callback(node_name, alive: bool) on every token change, with the current ones first."""

        def _on(sample):
            callback(str(sample.key_expr).rsplit("/", 1)[-1], sample.kind == zenoh.SampleKind.PUT)

        self._subs.append(self.session.liveliness().declare_subscriber(alive_key(self.run), _on, history=True))

    def wait_alive(self, names: set[str], timeout_s: float) -> set[str]:
        """Wait until all `names` are alive; return the set still missing at the timeout (empty on success)."""
        present: set[str] = set()
        ev = threading.Event()

        def _on(name, alive):
            (present.add if alive else present.discard)(name)
            if names <= present:
                ev.set()

        self.watch_alive(_on)
        ev.wait(timeout_s)
        return names - present

    def close(self) -> None:
        try:
            self.tap_flush()
        except Exception:
            pass
        try:
            if self._token is not None:
                self._token.undeclare()
            self.session.close()
        except Exception:
            pass


WAKE = b"hil-wake"   # attachment of the session-local sample that wakes a thread blocked on an inbox


class RawInbox:
    """Samples of one subscription, queued in zenoh's own bounded FIFO channel until the consuming thread takes them.

    Taking blocks inside zenoh with the GIL released and is woken by zenoh's receiving thread directly: one thread
    wake-up per sample instead of two (callback thread, then the consumer) and no GIL hand-off between them. A full
    channel blocks zenoh's receiving thread, which pushes back to the publishers (BLOCK): nothing is dropped.
    wake() makes a blocked get() return None (a session-local sample that never leaves the process)."""

    def __init__(self, bus: "Bus", keyexpr: str, capacity: int):
        self.bus, self.keyexpr = bus, keyexpr
        self._sub = bus.session.declare_subscriber(keyexpr, zenoh.handlers.FifoChannel(capacity))
        bus._subs.append(self._sub)
        self._wake_key = keyexpr.replace("**", "_wake").replace("*", "_wake")

    def wake(self) -> None:
        try:
            self.bus.session.put(self._wake_key, b"", attachment=WAKE, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except Exception:  # the session is closing: nobody is waiting any more
            pass

    def _sample(self, block: bool):
        """The next sample; None when woken (block) or when the channel is empty (not block: wake samples left in
        the channel are skipped)."""
        while True:
            try:
                s = self._sub.recv() if block else self._sub.try_recv()
            except Exception:  # the subscriber was undeclared (session closed)
                return None
            if s is None:
                return None
            att = s.attachment
            if att is not None and att.to_bytes() == WAKE:
                if block:
                    return None
                continue
            return s

    def get(self, block: bool = True):
        """(key, payload bytes, recv_ns) of the next sample; None when woken (or, with block=False, when empty)."""
        s = self._sample(block)
        if s is None:
            return None
        return str(s.key_expr), s.payload.to_bytes(), time.time_ns()


class Inbox(RawInbox):
    """A validated subscription (see RawInbox): get() returns (key, Message, recv_ns); invalid samples are counted
    as rejections and skipped, as Bus.subscribe does. An impaired link (robustness tests) goes through the
    impairment's callback and a Python queue instead."""

    def __init__(self, bus: "Bus", keyexpr: str, expect_type: str | None, capacity: int):
        self.expect_type = expect_type
        rule = impair.matching(bus.impair_rules, bus.run, keyexpr)
        self._q = None
        if rule is None:
            super().__init__(bus, keyexpr, capacity)
            return
        self.bus, self.keyexpr = bus, keyexpr
        self._q = queue.SimpleQueue()
        imp = impair.Impairment(rule, bus.impaired, bus._lock)
        bus._subs.append(bus.session.declare_subscriber(keyexpr, lambda s: imp(self._q.put, s)))

    def wake(self) -> None:
        if self._q is not None:
            self._q.put(None)
        else:
            super().wake()

    def get(self, block: bool = True):
        while True:
            if self._q is not None:
                try:
                    s = self._q.get(block)
                except queue.Empty:
                    return None
                if s is None and not block:   # a wake left in the queue
                    continue
            else:
                s = self._sample(block)
            if s is None:
                return None
            recv_ns = time.time_ns()
            k = logical_key(str(s.key_expr))
            try:
                msg = wire.decode(s.payload.to_bytes(), expect_type=self.expect_type, run=self.bus.run)
            except wire.WireError as e:
                self.bus.rejects.reject(e, k)
                continue
            with self.bus._lock:
                self.bus.received[k] = self.bus.received.get(k, 0) + 1
            return k, msg, recv_ns


def run_router(listen: list[str], bus_cfg: dict | None = None, stop: threading.Event | None = None,
               users_file: str = "", acl_file: str = "") -> None:
    """The embedded router: a zenoh-python session in router mode, until `stop` is set (or forever). With a users
    file it authenticates every session (usrpwd); with an ACL file (zenoh's access_control JSON5) it enforces it."""
    cfg = {k: v for k, v in (bus_cfg or {}).items() if k not in ("users_file", "acl_file")}
    cfg["connect"] = list(cfg.get("connect", []))   # other routers (another host's), never HIL_ZENOH_CONNECT
    conf = zenoh_config(cfg, mode="router", listen=listen, use_env=False)
    if users_file:
        conf.insert_json5("transport/auth/usrpwd", json.dumps(
            {"user": "router", "password": security.read_users(users_file).get("router", ""), "dictionary_file": users_file}))
    if acl_file:
        conf.insert_json5("access_control", open(acl_file).read())
    session = zenoh.open(conf)
    stop = stop or threading.Event()
    try:
        while not stop.wait(0.5):
            pass
    finally:
        close_within(session, ROUTER_CLOSE_S)


ROUTER_CLOSE_S = 5.0   # a router asked to stop closes its session within this, or is left to the process's exit


def close_within(session, timeout_s: float) -> bool:
    """Close a zenoh session, waiting at most timeout_s [s]; False if it did not finish (a close can wait on links
    to peers that are stopped or dying with it: the router of a killed `hil run` must still go)."""
    th = threading.Thread(target=session.close, name="zenoh-close", daemon=True)
    th.start()
    th.join(timeout_s)
    return not th.is_alive()
