"""CLI commands of the runtime: run, node, router, kinds, and `hil bench bus`."""
from __future__ import annotations

import json
import os
import sys


def _load(args):
    from hil.runtime import config

    overrides = list(args.set or [])
    for flag, key in (("mode", "run.mode"), ("duration", "run.duration_s"), ("seed", "run.seed"),
                      ("record", "run.record"), ("run_id", "run.id"), ("listen", "bus.router_listen")):
        v = getattr(args, flag, None)
        if v is not None:
            overrides.append(f"{key}={json.dumps(v)}")
    view = getattr(args, "view", None)
    if view:
        sink, path = ("save", view[5:]) if view.startswith("save:") else (view, "")
        # saving to a file: the clock waits for the viewer (the .rrd holds the whole run); a window may come late
        req = "true" if sink == "save" else "false"
        overrides.append(f'nodes.viewer={{kind="viewer", required={req}, sink="{sink}", path="{path}"}}')
    ctrl = getattr(args, "controller", None)
    if ctrl is None and hasattr(args, "controller"):
        ctrl = os.environ.get("HIL_CONTROLLER") or None   # docker-compose passes the choice to every service
        if ctrl not in (None, "str", "pi", "none", "external"):
            raise __import__("hil.runtime.config", fromlist=["x"]).ConfigError(
                f"HIL_CONTROLLER={ctrl!r}: allowed str, pi, none, external")
    if ctrl == "external":
        overrides.append('nodes.controller={kind="external", hint="e.g. python nodes/controller_template.py"}')
    elif ctrl:
        overrides.append(f"nodes.controller.controller={json.dumps(ctrl)}")
    return config.load(args.config, overrides)


def cmd_run(args) -> int:
    from hil.runtime import launcher
    from hil.runtime.config import ConfigError

    try:
        cfg = _load(args)
    except ConfigError as e:
        print(f"hil run: {e}", file=sys.stderr)
        return 2
    return launcher.launch(cfg, echo=args.verbose, json_summary=args.json,
                           keep_secrets=getattr(args, "keep_secrets", False))


def cmd_node(args) -> int:
    from hil.runtime import bus, node, process, security
    from hil.runtime.config import ConfigError
    from hil.runtime.security import SecurityError

    try:
        cfg = _load(args)

        for w in security.warnings(cfg["bus"], [*bus.connect_endpoints(cfg["bus"]), *cfg["bus"]["listen"]]):
            print(f"hil node {args.name}: WARNING {w}", file=sys.stderr)
        return process.run_node(args.name, cfg)
    except (ConfigError, node.NodeError, SecurityError, bus.BusError) as e:
        print(f"hil node {args.name}: ERROR {e}", file=sys.stderr)
        return 2


def cmd_router(args) -> int:
    import threading

    from hil.runtime import bus
    from hil.runtime.node import stop_on_signals

    stop = threading.Event()
    stop_on_signals(stop)
    print(f"hil router: listening on {', '.join(args.listen)} (Ctrl-C to stop)", file=sys.stderr)
    from hil.runtime import security

    for w in security.warnings({"users_file": args.users or "", "acl_file": args.acl or ""}, args.listen):
        print(f"hil router: WARNING {w}", file=sys.stderr)
    try:
        tls = {"tls_root_ca": args.tls_ca or "", "tls_certificate": args.tls_cert or "",
               "tls_private_key": args.tls_key or "", "tls_mtls": args.tls_mtls}
        bus.run_router(args.listen, {"lease_ms": args.lease_ms, "lowlatency": args.lowlatency,
                                     "connect": args.connect or [], **tls}, stop,
                       users_file=args.users or "", acl_file=args.acl or "")
    except Exception as e:   # zenoh.ZError: the endpoint is taken or not this host's
        print(f"hil router: ERROR cannot open a router on {', '.join(args.listen)}: {e}; fix: another endpoint "
              "(--listen tcp/127.0.0.1:0 picks a free port)", file=sys.stderr)
        return 2
    sys.stdout.flush(), sys.stderr.flush()
    os._exit(0)   # whatever zenoh still holds (a close that did not finish): a stopped router is gone


def cmd_status(args) -> int:
    """Which nodes of a run are alive on the bus (exit 1 if a named node is not): docker health checks use it."""
    from hil.runtime import bus

    cfg = {"connect": [args.connect] if args.connect else [], "mode": "client"}
    if not bus.connect_endpoints(cfg):
        cfg["connect"] = [f"tcp/127.0.0.1:{bus.DEFAULT_ROUTER_PORT}"]
    try:
        b = bus.Bus(args.run, "status", cfg, mode="client")
    except Exception as e:
        print(f"hil status: cannot reach the bus at {bus.connect_endpoints(cfg)} ({e})", file=sys.stderr)
        return 1
    try:
        alive = b.alive_nodes()
    finally:
        b.close()
    if args.json:
        print(json.dumps({"run": args.run, "alive": sorted(alive)}))
    else:
        print(f"run '{args.run}': alive: {', '.join(sorted(alive)) or 'none'}")
    missing = [n for n in args.node or [] if n not in alive]
    if missing:
        print(f"hil status: not alive: {', '.join(missing)}", file=sys.stderr)
        return 1
    return 0


def cmd_recover(args) -> int:
    from hil.runtime import mcapio

    try:
        if mcapio.is_finished(args.file):
            print(f"{args.file}: finished already, nothing to do")
            return 0
        n = mcapio.recover(args.file, args.out)
    except (mcapio.RecordingError, OSError) as e:
        print(f"hil recover: {e}", file=sys.stderr)
        return 2
    print(f"{args.out or args.file}: {n} messages kept, file finished")
    return 0


def cmd_kinds(args) -> int:
    from hil.runtime import registry

    for k in registry.kinds():
        print(f"{k:<12} {registry.NODE_KINDS[k]}")
    return 0


def cmd_protocol(args) -> int:
    from hil.runtime import protocol_doc

    if args.write:
        protocol_doc.write(args.write)
        print(f"updated the message tables in {args.write}")
    else:
        print(protocol_doc.markdown(), end="")
    return 0


def _common(p, record=True):
    p.add_argument("--config", "-c", required=True, help="scenario TOML file (configs/...)")
    p.add_argument("--mode", choices=("realtime", "lockstep"), help="override run.mode")
    p.add_argument("--duration", type=float, metavar="S", help="override run.duration_s")
    p.add_argument("--seed", type=int, help="override run.seed")
    if record:
        p.add_argument("--record", metavar="FILE.mcap", help="record every message to this MCAP file")
    p.add_argument("--run-id", help="override run.id")
    p.add_argument("--controller", choices=("str", "pi", "none", "external"), help="pitch controller")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any config key, e.g. run.mode=realtime")


def register(sub):
    p = sub.add_parser("run", help="run a scenario: router + every node as its own process")
    p.add_argument("config", help="scenario TOML file (configs/...), or a recording (.mcap) to re-run its config and seed")
    p.add_argument("--mode", choices=("realtime", "lockstep"), help="override run.mode")
    p.add_argument("--duration", type=float, metavar="S", help="override run.duration_s")
    p.add_argument("--seed", type=int, help="override run.seed")
    p.add_argument("--record", metavar="FILE.mcap", help="record every message to this MCAP file")
    p.add_argument("--run-id", help="override run.id")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any config key, e.g. run.mode=realtime")
    p.add_argument("--controller", choices=("str", "pi", "none", "external"),
                   help="pitch controller of the [nodes.controller] node; external: start your own")
    p.add_argument("--listen", metavar="ENDPOINT", help="where the embedded router listens (bus.router_listen), e.g. "
                   "tcp/127.0.0.1:7447; default a free port, or 7447 when the run has an external node")
    p.add_argument("--view", nargs="?", const="spawn", metavar="spawn|web|save:FILE.rrd",
                   help="live rerun view: a window (default), the web viewer (docker) or an .rrd file")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--verbose", "-v", action="store_true", help="echo every node's log lines")
    p.add_argument("--keep-secrets", action="store_true", help="with bus.auth: keep the run's identities in its log "
                   "folder after the run (removed by default)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("node", help="run a single node of a scenario (docker-compose, external setups)")
    p.add_argument("name", help="node name in the config's [nodes] (e.g. emt, tsa, controller, recorder), or a kind that one node has")
    _common(p)
    p.set_defaults(func=cmd_node)

    p = sub.add_parser("router", help="the embedded zenoh router (a zenoh-python session in router mode)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on (default tcp/0.0.0.0:7447); repeatable")
    p.add_argument("--lease-ms", type=int, default=60000,   # bus.DEFAULT_LEASE_MS (no zenoh import here)
                   help="link lease [ms] (a stalled peer keeps its link this long; a dead one is seen at once)")
    p.add_argument("--users", metavar="FILE", help="authenticate sessions: `user:password` lines (zenoh usrpwd)")
    p.add_argument("--acl", metavar="FILE.json5", help="enforce this zenoh access_control config")
    p.add_argument("--lowlatency", action="store_true", help="zenoh's low-latency transport, QoS off ([bus] lowlatency: "
                   "every session of the run must use it)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="another router to link to (the other host's, e.g. tls/hostb:7448); repeatable")
    p.add_argument("--tls-ca", metavar="CA.pem", help="TLS: the CA certificate that signed the other side's")
    p.add_argument("--tls-cert", metavar="CERT.pem", help="TLS: this router's certificate (to listen on tls/...)")
    p.add_argument("--tls-key", metavar="KEY.pem", help="TLS: the private key of --tls-cert")
    p.add_argument("--tls-mtls", action="store_true", help="TLS: mutual authentication (both sides present certificates)")
    p.set_defaults(func=lambda a: cmd_router(_default_listen(a)))

    p = sub.add_parser("protocol", help="print the message types (fields, kinds, units) as Markdown")
    p.add_argument("--write", metavar="DOC.md", help="replace the generated tables in this file (docs/protocol.md)")
    p.set_defaults(func=cmd_protocol)

    p = sub.add_parser("replay", help="publish a recording's messages on the bus again, with their original timing")
    p.add_argument("file", help="recording (MCAP)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speed", type=float, default=1.0, help="time scale (2 = twice as fast)")
    g.add_argument("--asap", action="store_true", help="as fast as possible")
    p.add_argument("--topics", nargs="+", metavar="PATTERN", help="only topics matching these glob patterns")
    p.add_argument("--loop", action="store_true", help="start again at the end (Ctrl-C stops)")
    p.add_argument("--run-id", help="publish under this run id instead of the recorded one")
    p.add_argument("--connect", help="zenoh endpoint (default HIL_ZENOH_CONNECT or tcp/127.0.0.1:7447)")
    p.add_argument("--json", action="store_true", help="print the timing figures as one JSON object")
    p.add_argument("--force", action="store_true", help="read a recording that is unfinished, has gaps or misses "
                   "messages anyway (flagged); without it such a recording is refused (hil.runtime.integrity)")
    p.set_defaults(func=lambda a: __import__("hil.runtime.replay", fromlist=["x"]).cmd_replay(a))

    p = sub.add_parser("regress", help="replay a recording's measurements into a controller under test, compare commands")
    p.add_argument("file", help="recording (MCAP) of a run with a controller")
    p.add_argument("--controller", choices=("str", "pi", "none"), help="controller under test (default: the recorded one)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override, e.g. nodes.controller.params.kp_fallback=20")
    p.add_argument("--out", default="recordings/regress", help="folder for the new recording and the figure")
    p.add_argument("--json", action="store_true", help="print the comparison as one JSON object")
    p.add_argument("--force", action="store_true", help="read a recording that is unfinished, has gaps or misses "
                   "messages anyway (flagged); without it such a recording is refused (hil.runtime.integrity)")
    p.set_defaults(func=lambda a: __import__("hil.runtime.regress", fromlist=["x"]).cmd_regress(a))

    p = sub.add_parser("view", help="rerun views: convert a recording to .rrd, or watch a run live")
    p.add_argument("file", nargs="?", help="recording (MCAP) to convert")
    p.add_argument("--live", action="store_true", help="subscribe to a running scenario (needs --config)")
    p.add_argument("--config", "-c", help="scenario config of the live run")
    p.add_argument("--run-id", help="run id of the live run (default: the config's)")
    p.add_argument("--save", metavar="FILE.rrd", help="write an .rrd file instead of opening a viewer")
    p.add_argument("--web", action="store_true", help="serve rerun's web viewer (port 9090) instead of a window")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("metrics", help="the paper's comparison figures per turbine and the timing figures of a run")
    p.add_argument("file", help="recording (MCAP)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--force", action="store_true", help="read a recording that is unfinished, has gaps or misses "
                   "messages anyway (flagged); without it such a recording is refused (hil.runtime.integrity)")
    p.set_defaults(func=lambda a: __import__("hil.metrics", fromlist=["x"]).cmd_metrics(a))

    p = sub.add_parser("report", help="compare pitch controllers: the paper's figures and a metrics table")
    p.add_argument("files", nargs="*", help="recordings (MCAP), one per controller")
    p.add_argument("--config", help="or: run this scenario once per controller first")
    p.add_argument("--controllers", default="str,pi,none", help="with --config: comma-separated controllers")
    p.add_argument("--duration", type=float, help="with --config: override run.duration_s")
    p.add_argument("--mode", choices=("lockstep", "realtime"), help="with --config: override run.mode")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="with --config: config overrides")
    p.add_argument("--out", required=True, help="output folder (report.md, PNG figures, metrics.json)")
    p.add_argument("--force", action="store_true", help="read a recording that is unfinished, has gaps or misses "
                   "messages anyway (flagged); without it such a recording is refused (hil.runtime.integrity)")
    p.set_defaults(func=lambda a: __import__("hil.report", fromlist=["x"]).cmd_report(a))

    p = sub.add_parser("status", help="the nodes of a run alive on the bus (health checks)")
    p.add_argument("--run", required=True, help="run id")
    p.add_argument("--node", action="append", help="exit 1 unless this node is alive (repeatable)")
    p.add_argument("--connect", help="zenoh endpoint (default HIL_ZENOH_CONNECT or tcp/127.0.0.1:7447)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("recover", help="finish an unfinished recording (its recorder was killed)")
    p.add_argument("file", help="recording (MCAP)")
    p.add_argument("--out", help="write the finished copy here instead of in place")
    p.set_defaults(func=cmd_recover)

    p = sub.add_parser("kinds", help="list the registered node kinds")
    p.set_defaults(func=cmd_kinds)

    for name, func, help_ in (
            ("acl", cmd_acl, "print the bus access control list generated from a config (docs/security.md)"),
            ("secrets", cmd_secrets, "write one random identity per node, the router's users file and the ACL")):
        p = sub.add_parser(name, help=help_)
        p.add_argument("config", help="scenario TOML file")
        if name == "secrets":
            p.add_argument("dir", help="folder to write (mode 0700, files 0600)")
        p.add_argument("--run-id", help="override run.id")
        p.add_argument("--controller", choices=("str", "pi", "none", "external"), help="as for `hil run`")
        p.add_argument("--record", metavar="FILE.mcap", help="as for `hil run`: the run has a recorder")
        p.add_argument("--view", nargs="?", const="spawn", metavar="spawn|web|save:FILE.rrd",
                       help="as for `hil run`: the run has a live viewer")
        p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any config key")
        p.set_defaults(func=func)


def _default_listen(args):
    if not args.listen:
        args.listen = ["tcp/127.0.0.1:7447"]   # loopback unless told otherwise (docs/security.md)
    return args


def cmd_acl(args) -> int:
    """Print the access control list generated from a config (what `hil run` with bus.auth enforces)."""
    from hil.runtime import acl
    from hil.runtime.config import ConfigError

    try:
        cfg = _load(args)
        print(json.dumps(acl.acl(cfg), indent=1))
    except ConfigError as e:
        print(f"hil acl: {e}", file=sys.stderr)
        return 2
    return 0


def cmd_secrets(args) -> int:
    """Write one identity per node of a config, for a router and nodes you start yourself (docker compose, two
    hosts): DIR/users.txt (the router's dictionary), DIR/<name>.cred (each node's own line), DIR/acl.json5."""
    from hil.runtime import acl, security
    from hil.runtime.config import ConfigError

    try:
        cfg = _load(args)
    except ConfigError as e:
        print(f"hil secrets: {e}", file=sys.stderr)
        return 2
    names = security.identities(cfg)
    folder = security.write_secrets(args.dir, security.new_passwords(names), acl.acl(cfg))
    print(f"hil secrets: {folder}: users.txt (for `hil router --users`), acl.json5 (`--acl`), and "
          f"{', '.join(n + '.cred' for n in names)}: give each node only its own, as {security.ENV_CREDENTIALS}=FILE")
    return 0


def register_bench(sub):
    from hil.runtime import bench

    p = sub.add_parser("bus", help="bus latency at 1 kHz, pacer lateness, recorder sustained rate")
    p.add_argument("--seconds", type=float, default=10.0, help="latency phase duration [s]")
    p.add_argument("--rate-hz", type=float, default=1000.0, help="paced publish rate of the latency phase [Hz]")
    p.add_argument("--size", type=int, default=1024, help="message size [bytes]")
    p.add_argument("--recorder-seconds", type=float, default=60.0, help="recorder phase duration [s]")
    p.add_argument("--recorder-rate", type=float, default=8000.0, help="recorder phase offered rate [msg/s]")
    p.add_argument("--json", action="store_true", help="print one JSON object with the figures")
    p.set_defaults(func=bench.cmd_bench_bus)

    p = sub.add_parser("pingpong", help="CPU per round trip between two processes: zenoh as the nodes use it vs raw "
                                        "TCP (what the bus costs per exchange)")
    p.add_argument("--round-trips", type=int, default=5000, help="measured round trips (after 200 warm-up ones)")
    p.add_argument("--lowlatency", action="store_true", help="zenoh's low-latency transport ([bus] lowlatency)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=bench.cmd_bench_pingpong)

    for mode in ("lockstep", "realtime"):
        p = sub.add_parser(mode, help=f"a whole scenario in {mode} mode with the recorder: speed and timing figures")
        p.add_argument("--config", default="configs/kundur_two_area.toml", help="scenario")
        p.add_argument("--duration", type=float, default=100.0, help="simulated duration [s]")
        p.add_argument("--no-record", action="store_true", help="without the recorder")
        p.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override, e.g. run.delay_steps=2")
        p.add_argument("--json", action="store_true", help="print one JSON object")
        p.set_defaults(func=bench.cmd_bench_scenario, mode=mode)

    p = sub.add_parser("soak", help="a long realtime run with recorder and viewer: memory, drops, timing stability")
    p.add_argument("--config", default="configs/kundur_two_area.toml", help="scenario")
    p.add_argument("--duration", type=float, default=600.0, help="simulated (= wall) duration [s]")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=bench.cmd_bench_soak)

    from hil.runtime import period_study      # hil bench periods (issue 15, item 3)
    period_study.register_bench(sub)


def cmd_view(args) -> int:
    """hil view: a recording to .rrd, or a live view of a run (a viewer node of the run)."""
    from hil.runtime import mcapio
    from hil.runtime.viewer import convert

    if args.file:
        out = args.save or str(args.file).rsplit(".", 1)[0] + ".rrd"
        try:
            samples = convert(args.file, out)
        except mcapio.RecordingError as e:
            print(f"hil view: {e}", file=sys.stderr)
            return 2
        print(f"wrote {out}: {len(samples)} series, {sum(samples.values())} samples (open it with `rerun {out}`)")
        return 0
    if not args.config:
        print("hil view: give a recording (hil view FILE.mcap) or --live --config CONFIG", file=sys.stderr)
        return 2
    from hil.runtime import config, process

    sink = "save" if args.save else ("web" if args.web else "spawn")
    req = "true" if sink == "save" else "false"       # an .rrd file holds the whole run: the clock waits for it
    over = [f'nodes.viewer={{kind="viewer", required={req}, sink="{sink}", path="{args.save or ""}"}}']
    cfg = config.load(args.config, over + (["run.id=" + repr(args.run_id)] if args.run_id else []))
    return process.run_node("viewer", cfg)
