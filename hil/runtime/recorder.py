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
import os
import platform
import subprocess
import threading
import time
from importlib import metadata as importlib_metadata
from pathlib import Path

import msgpack
from mcap.writer import CompressionType, Writer

from hil.runtime import mcapio, wire
from hil.runtime.config import Spec
from hil.runtime.node import NodeBase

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

    def __init__(self, path: str | Path, run_meta: dict[str, str], compression: str = "zstd", chunk_size: int = 1 << 20):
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
        self.last_t_s = 0.0
        self.closed = False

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

    def write(self, key: str, payload: bytes, recv_ns: int) -> None:
        """Record one sample. Only the header is checked here (the type picks the channel and its schema): the
        recorder keeps up with the bus; consumers validate bodies. A tap (a node's exchange messages in one batch)
        is recorded as the messages it holds, each on hil/<run>/<node>/<signal>."""
        try:
            obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
            mtype, pub_ns, seq, t_s = obj["type"], obj["wall_ns"], obj["seq"], obj["t_s"]
            if obj.get("v") != wire.SCHEMA_VERSION or mtype not in wire.MESSAGE_TYPES or not (
                    isinstance(pub_ns, int) and isinstance(seq, int) and isinstance(t_s, (int, float))):
                raise ValueError(mtype)
            self.last_t_s = max(self.last_t_s, float(t_s))
        except Exception:  # anything undecodable: recorded as sent, on a channel without schema
            mtype, pub_ns, seq = None, recv_ns, 0
            self.invalid += 1
        if mtype == "tap":
            try:
                body = wire.decode(payload, expect_type="tap").body
                sigs = body["signals"].split(",") if body["signals"] else []
                if len(sigs) != len(body["payloads"]):
                    raise wire.WireError("bad_shape", f"{len(sigs)} signals for {len(body['payloads'])} payloads")
            except wire.WireError:
                mtype = None   # a broken tap: recorded as sent, without schema (below)
                self.invalid += 1
            else:
                base = key.rsplit("/", 1)[0]            # hil/<run>/<node>
                for sig, data in zip(sigs, body["payloads"]):
                    self.write(f"{base}/{sig}", data, recv_ns)
                return
        cid = self._channel(key, mtype)
        self._w.add_message(channel_id=cid, log_time=recv_ns, data=payload, publish_time=max(0, pub_ns),
                            sequence=seq & 0xFFFFFFFF)
        self.count[key] = self.count.get(key, 0) + 1

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._w.finish()
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()


class RecorderNode(NodeBase):
    """Records hil/<run>/** until the run is over (and the other nodes have gone) or a stop signal arrives."""

    KIND = "recorder"
    PARAMS = {
        "path": Spec(str, "recordings/run.mcap", "MCAP file to write (its folder is created)"),
        "compression": Spec(str, "zstd", "chunk compression", choices=("zstd", "lz4", "none")),
        "chunk_size": Spec(int, 256 << 10, "MCAP chunk size [bytes]: what a killed recorder can lose at most",
                           lo=1024, hi=1 << 30),
        "queue_capacity": Spec(int, 1 << 16, "samples received and not yet written that the recorder holds; when "
                               "full, the publishers wait (BLOCK), nothing is dropped", lo=16, hi=1 << 24),
        "drain_s": Spec(float, 0.5, "after the run is over, keep recording this long for messages in flight [s]",
                        lo=0.0, hi=60.0),
        "poll_s": Spec(float, 0.002, "with nothing queued, the recorder sleeps this long and then takes everything that "
                       "arrived (one wake-up per poll, not per message: it leaves the CPU to the exchange loop); "
                       "log_time is when a message was taken, within poll_s of its arrival [s]", lo=0.0002, hi=0.1),
    }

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
        self.rec = McapRecorder(path, meta, self.params["compression"], self.params["chunk_size"])
        # samples wait in zenoh's channel until this thread takes them (no callback thread, no GIL hand-off per
        # sample); a full channel pushes back to the publishers (BLOCK), so nothing is lost
        inbox = rt.bus.raw_inbox(f"hil/{self.ctx.run_id}/**", capacity=self.params["queue_capacity"])
        alive: set[str] = set()
        lock = threading.Lock()

        def _alive(name, up):
            with lock:
                (alive.add if up else alive.discard)(name)

        rt.bus.watch_alive(_alive)
        rt.declare_ready()
        rt.stats.state = "run"
        end_at = None
        write, get, stats = self.rec.write, inbox.get, rt.stats
        poll_s = self.params["poll_s"]
        while True:
            # everything queued is written, then the recorder sleeps poll_s: at 2-3 messages per exchange a blocking
            # take would wake this process for every one of them, on the cores the exchange loop needs
            item = get(False)
            if item is not None:
                write(*item)
                stats.steps += 1
                stats.t_s = self.rec.last_t_s
                continue
            # the end of the run is checked only with the channel empty
            now = time.monotonic()
            if end_at is None:
                if rt.stop.is_set():
                    end_at = now + self.params["drain_s"]
                elif rt.run_over.is_set():
                    with lock:
                        others = alive - {self.name}
                    if not others:
                        end_at = now + self.params["drain_s"]
                    elif not hasattr(self, "_wait_others"):
                        self._wait_others = now + 10.0
                    elif now > self._wait_others:
                        end_at = now
            elif now >= end_at:
                break
            time.sleep(poll_s)

    def close(self) -> None:
        rec = getattr(self, "rec", None)
        if rec is not None:
            rec.close()
