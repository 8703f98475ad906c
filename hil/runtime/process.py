"""One node's process: `hil node NAME --config CONFIG` (what the launcher and docker-compose run). It opens the bus,
builds the node of its kind from the registry, runs it, and closes only once the recorders hold its final stats."""
from __future__ import annotations

import logging
import os
import sys
import threading
import time
from dataclasses import replace

from hil.runtime import acl, registry, security
from hil.runtime.node import Context, Runtime, stop_on_signals
from hil.validate import ValidationError as ConfigError

log = logging.getLogger("hil.node")


def _reads(cfg: dict) -> dict:
    """{node: what its kind reads} for every node whose kind this process can import (the clock's start-up waits for
    the subscriptions of these, ClockNode._wait_matched)."""
    out = {}
    for n, table in cfg["nodes"].items():
        try:
            out[n] = registry.resolve(table["kind"]).reads(n, table, cfg)
        except Exception:   # another language's node, a module not on this host: nothing to wait for
            continue
    return out


def run_node(name: str, cfg: dict) -> int:
    """Run one node of a resolved config in this process until the run is over or a signal arrives."""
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
    # the bus first, then the node: building it can take long (loading its equivalent, compiling numba kernels on a
    # fresh machine), and the clock waits for a node whose stats say it is still starting (ClockNode._wait_for_start)
    rt = Runtime(name, ctx, cls.BUS_MODE)
    node = None
    period = cfg["run"]["stats_period_s"]
    done = threading.Event()

    def _stats_loop():
        while not done.wait(period):
            try:
                rt.publish_stats()
            except Exception:  # the session may be closing
                return

    th = threading.Thread(target=_stats_loop, name="stats", daemon=True)
    recorders = {n for n, p in cfg["nodes"].items() if p["kind"] == "recorder" and n != name}
    confirm_s = max((cfg["nodes"][r]["complete_wait_s"] for r in recorders), default=0.0)
    try:
        rt.follow_recorders(recorders)
        if recorders:   # nothing is published before the recorder listens: a complete recording counts from message 1
            missing = rt.bus.wait_alive(recorders, cfg["run"]["start_timeout_s"])
            if missing:
                log.warning("recorder %s not alive after %s s; going on (its file will miss this node's first "
                            "messages)", ", ".join(sorted(missing)), cfg["run"]["start_timeout_s"])
            time.sleep(0.05)   # its subscription reaches this session's routing before the first message
        th.start()
        node = cls(name, params, replace(ctx, say=rt.phase, reads=_reads(cfg) if cls.CLOCK else None))   # configure
        if security.auth_on(cfg["bus"]):
            acl.check_reads(node, cfg)   # with the ACL, a key the kind does not declare would bring nothing
        node.stats = rt.stats
        rt.node = node
        stop_on_signals(rt.stop)
        node.run(rt)                                   # ready -> run
    finally:
        done.set()
        if th.is_alive():
            th.join(timeout=1.0)
        rt.stats.state = "stop"
        try:
            rt.bus.tap_flush()   # the last exchange copies, before the final stats count them
            rt.publish_stats(final=True)
            unconfirmed = rt.wait_recorded(recorders, confirm_s)
            if unconfirmed:
                log.warning("recorder %s did not confirm this node's final stats; closing anyway",
                            ", ".join(sorted(unconfirmed)))
        except Exception:
            pass
        if node is not None:
            node.close()
        time.sleep(0.05)
        rt.bus.close()
    return 0
