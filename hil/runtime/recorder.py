"""Recorder node: every message of a run (hil/<run>/**) into one MCAP file.

- message encoding `msgpack` (registered in the MCAP spec), one JSON schema (`jsonschema`) per message type with units;
- one channel per (key expression, message type); messages that fail validation are still recorded, on a channel
  without schema, and counted;
- log_time = the recorder's receive wall clock, publish_time = the publisher's header wall_ns (both ns since the Unix
  epoch); sequence = the header's per-publisher seq;
- zstd chunk compression; a metadata record `hil.run` with the resolved config, package versions and git revision.
The file is finished (summary and footer written) on a normal end, on SIGINT/SIGTERM, and when other nodes die.
"""
from __future__ import annotations

import json
import logging
import math
import os
import platform
import subprocess
import threading
import time
from importlib import metadata as importlib_metadata
from pathlib import Path

import msgpack
from mcap.writer import CompressionType, Writer

from hil.runtime import clock, integrity, mcapio, wire
from hil.validate import Field as Spec
from hil.runtime.node import NodeBase

log = logging.getLogger("hil.recorder")

PACKAGES = ("hil-cosim", "numpy", "scipy", "eclipse-zenoh", "msgpack", "mcap", "numba", "rerun-sdk")


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for p in PACKAGES:
        try:
            out[p] = importlib_metadata.version(p)
        except importlib_metadata.PackageNotFoundError:
            out[p] = "not installed"
    return out


def git_revision() -> str:
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5)
        if rev.returncode == 0:
            return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return "unknown"


class McapRecorder:
    """Writes raw bus samples to MCAP (plain class: no zenoh here, so the bench and tests can drive it directly)."""

    def __init__(self, path: str | Path, run_meta: dict[str, str], compression: str = "zstd", chunk_size: int = 1 << 20,
                 run_id: str = "", time_key: str = "", duration_s: float = float("inf")):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._w = Writer(self._f, compression=comp, chunk_size=chunk_size)
        self._w.start(profile="", library="hil-cosim")
        self._w.add_metadata("hil.run", run_meta)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self.count: dict[str, int] = {}
        self.invalid = 0
        self.last_t_s = 0.0     # simulated time: the t_s of the newest message on time_key (the clock's stats)
        self.closed = False
        # integrity: per key, the header seq of what was written (gaps), and every node's final stats
        self.run_id, self.time_key, self.duration_s = run_id, time_key, duration_s
        self._node_at = len(f"hil/{run_id}/")
        self.cover: dict[str, integrity.Cover] = {}
        self.final_stats: dict[str, dict] = {}

    def _channel(self, key: str, mtype: str | None) -> int:
        ck = (key, mtype or "")
        cid = self._channels.get(ck)
        if cid is None:
            sid = 0
            if mtype:
                sid = self._schemas.get(mtype)
                if sid is None:
                    schema = wire.MESSAGE_TYPES[mtype].json_schema()
                    sid = self._w.register_schema(name=mtype, encoding="jsonschema", data=json.dumps(schema).encode())
                    self._schemas[mtype] = sid
            cid = self._w.register_channel(topic=key, message_encoding="msgpack", schema_id=sid,
                                           metadata={"type": mtype or "", "valid": "true" if mtype else "false"})
            self._channels[ck] = cid
        return cid

    def write(self, key: str, payload: bytes, recv_ns: int, in_tap: bool = False) -> None:
        """Record one sample. Only the header is checked here (the type picks the channel and its schema): the
        recorder keeps up with the bus; consumers validate bodies. A tap (a node's exchange messages in one batch)
        is recorded as the messages it holds, each on hil/<run>/<node>/<signal>; a tap inside a tap (in_tap: this
        payload came out of one) is not opened but recorded as sent, counted invalid (a hostile sender nested them
        1,000 deep and the recursion ended the recorder). Whatever a message holds, it is recorded (as sent, on a
        channel without schema, when it cannot be read); only the file's own errors (a full disk) are raised."""
        try:
            obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
            mtype, pub_ns, seq, t_s = obj["type"], obj["wall_ns"], obj["seq"], obj["t_s"]
            if obj.get("v") != wire.SCHEMA_VERSION or mtype not in wire.MESSAGE_TYPES or not (
                    isinstance(pub_ns, int) and isinstance(seq, int) and isinstance(t_s, (int, float))
                    and math.isfinite(t_s)) or (mtype == "tap" and in_tap):
                raise ValueError(mtype)
            if self.run_id and obj.get("run") == self.run_id and obj.get("src") == key[self._node_at:].split("/", 1)[0]:
                self._track(key, mtype, obj, seq, float(t_s), payload)
        except Exception:  # anything undecodable or hostile: recorded as sent, on a channel without schema
            mtype, pub_ns, seq = None, recv_ns, 0
            self.invalid += 1
        if mtype == "tap":
            try:
                body = wire.decode(payload, expect_type="tap").body
                sigs = body["signals"].split(",") if body["signals"] else []
                if len(sigs) != len(body["payloads"]):
                    raise wire.WireError("bad_shape", f"{len(sigs)} signals for {len(body['payloads'])} payloads")
            except Exception:   # WireError, or anything else a hostile tap provokes
                mtype = None   # a broken tap: recorded as sent, without schema (below)
                self.invalid += 1
            else:
                base = key.rsplit("/", 1)[0]            # hil/<run>/<node>
                for sig, data in zip(sigs, body["payloads"]):
                    self.write(f"{base}/{sig}", data, recv_ns, in_tap=True)
                return
        if not (isinstance(pub_ns, int) and 0 <= pub_ns < 2 ** 63 and isinstance(seq, int)):
            pub_ns, seq = recv_ns, 0        # a header value MCAP cannot hold (a bool, a 70-bit time) is not used
        cid = self._channel(key, mtype)
        self._w.add_message(channel_id=cid, log_time=recv_ns, data=payload, publish_time=max(0, pub_ns),
                            sequence=seq & 0xFFFFFFFF)
        self.count[key] = self.count.get(key, 0) + 1

    def _track(self, key: str, mtype: str, obj: dict, seq: int, t_s: float, payload: bytes) -> None:
        """Integrity bookkeeping of a message from the node its key names: its seq, a final stats, the run time."""
        c = self.cover.get(key)
        if c is None:
            c = self.cover[key] = integrity.Cover()
        c.add(seq, t_s)
        if mtype == "stats":
            if key == self.time_key and 0.0 <= t_s <= self.duration_s:
                self.last_t_s = t_s
            body = obj.get("body")
            if isinstance(body, dict) and body.get("final") is True:
                try:
                    msg = wire.decode(payload, expect_type="stats", run=self.run_id)
                except wire.WireError:
                    return
                self.final_stats[msg.src] = msg.body | {"k": msg.k, "t_s": msg.t_s}

    def finish_integrity(self, cfg: dict, nodes_gone: set[str], continues: bool, interrupted: bool) -> dict:
        """Evaluate completeness against the nodes' final stats and write it as the `hil.completeness` record."""
        verdict = integrity.evaluate(self.cover, self.final_stats, cfg, nodes_gone, continues, interrupted)
        self._w.add_metadata(integrity.META, integrity.to_metadata(verdict))
        return verdict

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._w.finish()
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()


class RecorderNode(NodeBase):
    """Records hil/<run>/** until the run is over and every node's messages are in the file (their final stats say
    how many), or a stop signal arrives; then writes the completeness record (hil.runtime.integrity)."""

    KIND = "recorder"
    FIFO_PRIORITY = 1      # run.sched_fifo: below the exchange loop, above other jobs
    BUS_MODE = "client"    # everything through the router (NodeBase.BUS_MODE)
    PARAMS = {
        "path": Spec(str, "recordings/run.mcap", "MCAP file to write (its folder is created)"),
        "compression": Spec(str, "zstd", "chunk compression", choices=("zstd", "lz4", "none")),
        "chunk_size": Spec(int, 256 << 10, "MCAP chunk size [bytes]: what a killed recorder can lose at most",
                           lo=1024, hi=1 << 30),
        "queue_capacity": Spec(int, 1 << 16, "samples received and not yet written that the recorder holds; when "
                               "full, the publishers wait (BLOCK), nothing is dropped", lo=16, hi=1 << 24),
        "drain_s": Spec(float, 0.5, "after a stop signal (the launcher, Ctrl-C), keep recording this long for messages "
                        "in flight, once what is queued is written [s]",
                        lo=0.0, hi=60.0),
        "complete_wait_s": Spec(float, 30.0, "after the run is over and every node has sent its final stats, wait for "
                                "messages they counted and the file lacks at most this long with nothing arriving, "
                                "and 4 times this long in all (then the file says what is missing) [s]",
                                lo=0.0, hi=3600.0),
        "poll_s": Spec(float, 0.002, "with nothing queued, the recorder sleeps this long and then takes everything that "
                       "arrived (one wake-up per poll, not per message: it leaves the CPU to the exchange loop); "
                       "log_time is when a message was taken, within poll_s of its arrival [s]", lo=0.0002, hi=0.1),
    }

    @classmethod
    def reads(cls, name, params, cfg):
        return {"**": None}   # every key but the exchange's (their copies come in the loop nodes' taps)

    def run(self, rt) -> None:
        meta = {
            "run_id": self.ctx.run_id, "mode": self.ctx.mode, "seed": str(self.ctx.seed),
            "config_json": json.dumps({k: v for k, v in self.ctx.cfg.items()}, default=str),
            "versions_json": json.dumps(versions()), "git_revision": git_revision(),
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "log_time": "recorder receive wall clock, ns since Unix epoch",
            "publish_time": "publisher header wall_ns, ns since Unix epoch",
        }
        path = Path(self.params["path"])
        if path.exists() and not mcapio.is_finished(path):
            # a recorder of this run was killed: finish its file, continue in a new one next to it
            kept = mcapio.recover(path)
            i = 1
            while path.with_name(f"{path.stem}.{i}{path.suffix}").exists():
                i += 1
            cont = path.with_name(f"{path.stem}.{i}{path.suffix}")
            rt.event("warning", "recording_continued", f"{path} was unfinished: recovered {kept} messages; "
                     f"recording continues in {cont}")
            meta["continues"] = str(path)
            path = cont
        self.path = path
        ctx = self.ctx
        self.rec = McapRecorder(path, meta, self.params["compression"], self.params["chunk_size"], run_id=ctx.run_id,
                                time_key=f"hil/{ctx.run_id}/{ctx.clock}/stats", duration_s=ctx.duration_s)
        # samples wait in zenoh's channel until this thread takes them (no callback thread, no GIL hand-off per
        # sample); a full channel pushes back to the publishers (BLOCK), so nothing is lost
        inbox = rt.bus.raw_inbox(f"hil/{ctx.run_id}/**", capacity=self.params["queue_capacity"])
        alive: set[str] = set()
        gone: set[str] = set()        # nodes whose liveliness token went away
        lock = threading.Lock()

        def _alive(name, up):
            with lock:
                (alive.add if up else alive.discard)(name)
                if not up:
                    gone.add(name)

        rt.bus.watch_alive(_alive)
        if ctx.cfg["run"]["sched_fifo"]:
            # above every normal process (other jobs on a busy machine), below every node of the exchange loop: on
            # 2 cores a recorder at normal priority was starved by the loop and the competing jobs (issue 14)
            rt.fifo = clock.try_sched_fifo(self.FIFO_PRIORITY, all_threads=True)
        rt.declare_ready()
        rt.stats.state = "run"
        expected = {n for n, p in ctx.nodes.items() if n != self.name and p["kind"] not in ("recorder", "external")}
        end_at = None
        rec = self.rec
        write, get, stats = rec.write, inbox.get, rt.stats
        n_finals = 0
        poll_s, quiet_s = self.params["poll_s"], self.params["complete_wait_s"]
        idle_since = time.monotonic()   # when the channel was last found empty after a write
        own = f"hil/{ctx.run_id}/{self.name}/"
        reported_at = None      # when every node had sent its final stats (a deadline however busy the bus is)
        interrupted = False
        while True:
            # everything queued is written, then the recorder sleeps poll_s: at 2-3 messages per exchange a blocking
            # take would wake this process for every one of them, on the cores the exchange loop needs
            item = get(False)
            if item is not None:
                write(*item)
                if len(rec.final_stats) != n_finals:   # say whose final stats it holds: they may close now
                    n_finals = len(rec.final_stats)
                    stats.finals_recorded = ",".join(sorted(rec.final_stats))
                if not item[0].startswith(own):   # its own stats are no progress (they never stop coming)
                    stats.steps += 1
                    stats.t_s = rec.last_t_s
                    idle_since = 0.0
                continue
            # the end of the run is checked only with the channel empty
            now = time.monotonic()
            if idle_since == 0.0:
                idle_since = now
            if end_at is None:
                if rt.stop.is_set():      # asked to stop (the launcher, Ctrl-C): what is queued is written first
                    interrupted = not rt.run_over.is_set()
                    end_at = now + self.params["drain_s"]
                elif rt.run_over.is_set():
                    # the run is over: wait for every node's final stats (it counts what the node published) and for
                    # everything they count; a node that is gone without them is reported, not waited for
                    with lock:
                        pending = {n for n in expected if n not in rec.final_stats and n in alive}
                    if pending:
                        reported_at = None
                    elif reported_at is None:
                        reported_at = now   # every node has reported: from now on at most quiet_s more
                    if not pending and (integrity.all_recorded(rec.cover, rec.final_stats, ctx.run_id, "continues" in meta)
                                        or (now - idle_since > quiet_s or now - reported_at > 4 * quiet_s)):
                        end_at = now
            elif now >= end_at:
                break
            time.sleep(poll_s)
        with lock:
            gone_without = gone - set(rec.final_stats)
        self.verdict = rec.finish_integrity(ctx.cfg, gone_without, "continues" in meta, interrupted)
        if self.verdict["complete"]:
            log.info("recording complete: %s (%d messages)", path, sum(rec.count.values()))
        else:
            log.warning("recording INCOMPLETE: %s: %s", path, "; ".join(self.verdict["missing"][:5]))

    def close(self) -> None:
        rec = getattr(self, "rec", None)
        if rec is not None:
            rec.close()
