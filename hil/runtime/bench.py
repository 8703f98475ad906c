"""`hil bench bus`: one-way latency and pacer lateness between two processes, and the recorder's sustained rate.

Every role runs in its own OS process against an embedded router on loopback, as a real run does.
  latency phase : sender paces 1 kB messages at --rate-hz (loop QoS) ; receiver measures recv - wall_ns
  recorder phase: sender offers --recorder-rate msg/s (record QoS, BLOCK) ; a recorder writes MCAP; file count == sent
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.runtime import bus as busmod
from hil.runtime import clock, wire
from hil.runtime.wire import Field, MessageType

BENCH = wire.register(MessageType("bench", {"payload": Field("f64[]", "", "filler", shape=(None,))}, "benchmark"))
RUN = "bench"


def _pct(v, q):
    return float(np.percentile(v, q)) if len(v) else 0.0


def role_sender(endpoint: str, seconds: float, rate_hz: float, size: int, qos: str, out: str) -> None:
    b = busmod.Bus(RUN, "sender", {"connect": [endpoint], "mode": "peer"})
    pub = b.publisher("data", "bench", qos)
    payload = np.zeros(max(1, (size - 120) // 8))
    b.wait_alive({"receiver"}, 10.0)
    time.sleep(0.5)
    per_tick = max(1, int(round(rate_hz / 1000.0))) if qos == "record" else 1
    tick_hz = rate_hz / per_tick
    pacer = clock.Pacer(1.0 / tick_hz)
    clock.lower_timer_slack()
    n = int(seconds * tick_hz)
    late = np.zeros(n)
    pacer.start(0.01)
    sent = 0
    for k in range(n):
        late[k] = pacer.wait(k) / 1e3
        for _ in range(per_tick):
            pub.send({"payload": payload}, k, k / tick_hz)
            sent += 1
    time.sleep(1.0)
    Path(out).write_text(json.dumps({"sent": sent, "lateness_us_p50": _pct(late, 50), "lateness_us_p99": _pct(late, 99),
                                     "lateness_us_max": float(late.max()) if n else 0.0}))
    b.close()


def role_receiver(endpoint: str, seconds: float, out: str) -> None:
    b = busmod.Bus(RUN, "receiver", {"connect": [endpoint], "mode": "peer"})
    lat = []
    b.subscribe(f"hil/{RUN}/sender/data", lambda k, m, r: lat.append((r - m.wall_ns) / 1e3), expect_type="bench")
    b.declare_alive()
    time.sleep(seconds + 4.0)
    v = np.array(lat[100:]) if len(lat) > 200 else np.array(lat)  # skip the first 100 (link warm-up)
    Path(out).write_text(json.dumps({"received": len(lat), "one_way_p50_us": _pct(v, 50), "one_way_p99_us": _pct(v, 99),
                                     "one_way_max_us": float(v.max()) if len(v) else 0.0}))
    b.close()


def role_recorder(endpoint: str, seconds: float, path: str, out: str) -> None:
    import queue

    from hil.runtime.recorder import McapRecorder

    b = busmod.Bus(RUN, "receiver", {"connect": [endpoint], "mode": "peer"})
    rec = McapRecorder(path, {"bench": "recorder"})
    q: queue.SimpleQueue = queue.SimpleQueue()
    b.subscribe_raw(f"hil/{RUN}/**", lambda s: q.put((str(s.key_expr), s.payload.to_bytes(), time.time_ns())))
    b.declare_alive()
    t_end = time.monotonic() + seconds + 8.0
    max_backlog = 0
    while time.monotonic() < t_end:
        try:
            key, payload, rns = q.get(timeout=0.05)
        except queue.Empty:
            continue
        rec.write(key, payload, rns)
        max_backlog = max(max_backlog, q.qsize())
    rec.close()
    Path(out).write_text(json.dumps({"recorded": sum(rec.count.values()), "max_backlog_msgs": max_backlog}))
    b.close()


def _spawn(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hil.runtime.bench", *map(str, args)])


def _router(lowlat: bool = False) -> tuple[subprocess.Popen, str]:
    ep = f"tcp/127.0.0.1:{busmod.free_tcp_port()}"
    p = subprocess.Popen([sys.executable, "-m", "hil", "router", "--listen", ep] + (["--lowlatency"] if lowlat else []),
                         stderr=subprocess.DEVNULL)
    busmod.wait_listening(ep)
    return p, ep


def _count_mcap(path: str) -> int:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        st = make_reader(f).get_summary().statistics
        return st.message_count


def run_bench(seconds: float, rate_hz: float, size: int, rec_seconds: float, rec_rate: float) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="hil-bench-"))
    router, ep = _router()
    res: dict = {"message_bytes": size, "rate_hz": rate_hz, "seconds": seconds}
    try:
        r = _spawn("receiver", ep, seconds, tmp / "rx.json")
        s = _spawn("sender", ep, seconds, rate_hz, size, "loop", tmp / "tx.json")
        s.wait(), r.wait()
        res |= json.loads((tmp / "tx.json").read_text()) | json.loads((tmp / "rx.json").read_text())
        res["dropped"] = res.pop("sent") - res["received"]
        if rec_seconds > 0:
            mcap = tmp / "rec.mcap"
            r = _spawn("recorder", ep, rec_seconds, mcap, tmp / "rec.json")
            s = _spawn("sender", ep, rec_seconds, rec_rate, size, "record", tmp / "tx2.json")
            s.wait(), r.wait()
            tx, rx = json.loads((tmp / "tx2.json").read_text()), json.loads((tmp / "rec.json").read_text())
            in_file = _count_mcap(str(mcap))
            res |= {"recorder_seconds": rec_seconds, "recorder_offered_msg_s": rec_rate,
                    "recorder_sent": tx["sent"], "recorder_in_file": in_file,
                    "recorder_dropped": tx["sent"] - in_file,
                    "recorder_rate_msg_s": in_file / rec_seconds, "recorder_max_backlog_msgs": rx["max_backlog_msgs"],
                    "recorder_file_mb": round(os.path.getsize(mcap) / 1e6, 2)}
    finally:
        router.terminate()
        router.wait(5)
    return res


def cmd_bench_bus(args) -> int:
    res = run_bench(args.seconds, args.rate_hz, args.size, args.recorder_seconds, args.recorder_rate)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"bus: {args.size} B at {args.rate_hz:.0f} Hz for {args.seconds:.0f} s between two processes (loopback router)")
    print(f"  one-way latency  p50 {res['one_way_p50_us']:7.1f} us   p99 {res['one_way_p99_us']:7.1f} us   "
          f"max {res['one_way_max_us']:8.1f} us   dropped {res['dropped']}")
    print(f"  pacer lateness   p50 {res['lateness_us_p50']:7.1f} us   p99 {res['lateness_us_p99']:7.1f} us   "
          f"max {res['lateness_us_max']:8.1f} us")
    if "recorder_in_file" in res:
        print(f"  recorder         {res['recorder_rate_msg_s']:8.0f} msg/s sustained for {res['recorder_seconds']:.0f} s, "
              f"{res['recorder_in_file']} of {res['recorder_sent']} in the file (dropped {res['recorder_dropped']})")
    return 0


PP_WARM = 200   # round trips before the measured ones (links, caches)


def role_ping(endpoint: str, n: int, lowlat: bool, out: str) -> None:
    """One side of the ping-pong: publish, wait for the echo, n times; CPU time of this process per round trip."""
    b = busmod.Bus(RUN, "ping", {"connect": [endpoint], "mode": "peer", "lowlatency": lowlat})
    pub = b.publisher("x", "bench", "loop")
    inbox = b.inbox(f"hil/{RUN}/pong/x", expect_type="bench", capacity=64)
    body = {"payload": np.zeros(30)}          # ~300 B on the wire, the size of a boundary message
    b.wait_alive({"pong"}, 20.0)
    while True:                               # a put before the peers know each other's subscription is not seen
        pub.send(body, 0, 0.0)
        time.sleep(0.05)
        if inbox.get(False) is not None:
            break
    time.sleep(0.2)
    while inbox.get(False) is not None:
        pass
    for k in range(1, PP_WARM + 1):
        pub.send(body, k, 0.0)
        inbox.get(True)
    c0, w0 = time.process_time(), time.perf_counter()
    for k in range(PP_WARM + 1, PP_WARM + n + 1):
        pub.send(body, k, 0.0)
        inbox.get(True)
    c1, w1 = time.process_time(), time.perf_counter()
    Path(out).write_text(json.dumps({"ping_cpu_us": 1e6 * (c1 - c0) / n, "rtt_us": 1e6 * (w1 - w0) / n}))
    time.sleep(0.3)
    b.close()


def role_pong(endpoint: str, n: int, lowlat: bool, out: str) -> None:
    """The echo side: every message back on its own key; CPU time per round trip over the measured ones."""
    b = busmod.Bus(RUN, "pong", {"connect": [endpoint], "mode": "peer", "lowlatency": lowlat})
    pub = b.publisher("x", "bench", "loop")
    inbox = b.inbox(f"hil/{RUN}/ping/x", expect_type="bench", capacity=64)
    b.declare_alive()
    c0 = None
    while True:
        item = inbox.get(True)
        if item is None:
            continue
        _, msg, _ = item
        if msg.k == PP_WARM + 1:
            c0 = time.process_time()
        pub.send(msg.body, msg.k, 0.0)
        if msg.k == PP_WARM + n:
            break
    Path(out).write_text(json.dumps({"pong_cpu_us": 1e6 * (time.process_time() - c0) / n}))
    time.sleep(0.5)
    b.close()


def role_tcp(role: str, port: int, n: int, out: str) -> None:
    """The same ping-pong over one raw loopback TCP socket (300 B, TCP_NODELAY): the floor of the operating system."""
    import socket

    size = 300
    if role == "pong":
        srv = socket.create_server(("127.0.0.1", port))
        c, _ = srv.accept()
    else:
        t_end = time.monotonic() + 10.0
        while True:
            try:
                c = socket.create_connection(("127.0.0.1", port))
                break
            except OSError:
                if time.monotonic() > t_end:
                    raise
                time.sleep(0.05)
    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    buf = bytearray(size)
    view = memoryview(buf)

    def recv_all():
        got = 0
        while got < size:
            got += c.recv_into(view[got:], size - got)

    data = bytes(size)
    c0 = w0 = 0.0
    for k in range(PP_WARM + n):
        if k == PP_WARM:
            c0, w0 = time.process_time(), time.perf_counter()
        if role == "ping":
            c.sendall(data)
            recv_all()
        else:
            recv_all()
            c.sendall(buf)
    cpu, wall = 1e6 * (time.process_time() - c0) / n, 1e6 * (time.perf_counter() - w0) / n
    Path(out).write_text(json.dumps({f"{role}_cpu_us": cpu} | ({"rtt_us": wall} if role == "ping" else {})))
    c.close()


def _wait_pair(*procs, timeout_s: float = 300.0) -> None:
    """Wait for the two sides; a side that hangs (an echo lost) is killed and the bench fails, naming it."""
    t_end = time.monotonic() + timeout_s
    for p in procs:
        try:
            p.wait(max(0.1, t_end - time.monotonic()))
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise RuntimeError(f"ping-pong: a side did not finish within {timeout_s:.0f} s (a message lost?)") from None
        if p.returncode:
            raise RuntimeError(f"ping-pong: a side exited with {p.returncode}")


def run_pingpong(n: int, lowlat: bool) -> dict:
    """CPU per round trip between two processes: through zenoh as the nodes do (Publisher, Inbox, wire checks; peers
    of one embedded router) and over raw TCP. Their difference is what the bus costs per exchange, whatever the
    physics: an exchange is one such round trip (EMT -> TSA -> EMT)."""
    tmp = Path(tempfile.mkdtemp(prefix="hil-bench-"))
    router, ep = _router(lowlat)
    res: dict = {"round_trips": n, "lowlatency": lowlat}
    try:
        _wait_pair(_spawn("pong", ep, n, int(lowlat), tmp / "pong.json"),
                   _spawn("ping", ep, n, int(lowlat), tmp / "ping.json"))
        z = json.loads((tmp / "ping.json").read_text()) | json.loads((tmp / "pong.json").read_text())
        res |= {"zenoh_" + k: round(v, 1) for k, v in z.items()}
    finally:
        router.terminate()
        router.wait(5)
    port = busmod.free_tcp_port()
    _wait_pair(_spawn("tcp", "pong", port, n, tmp / "tpong.json"), _spawn("tcp", "ping", port, n, tmp / "tping.json"))
    t = json.loads((tmp / "tping.json").read_text()) | json.loads((tmp / "tpong.json").read_text())
    res |= {"tcp_" + k: round(v, 1) for k, v in t.items()}
    res["zenoh_cpu_us_per_round_trip"] = round(res["zenoh_ping_cpu_us"] + res["zenoh_pong_cpu_us"], 1)
    res["tcp_cpu_us_per_round_trip"] = round(res["tcp_ping_cpu_us"] + res["tcp_pong_cpu_us"], 1)
    res["zenoh_over_tcp"] = round(res["zenoh_cpu_us_per_round_trip"] / max(res["tcp_cpu_us_per_round_trip"], 1e-9), 1)
    return res


def cmd_bench_pingpong(args) -> int:
    res = run_pingpong(args.round_trips, args.lowlatency)
    if args.json:
        print(json.dumps(res))
        return 0
    ll = " (zenoh low-latency transport)" if args.lowlatency else ""
    print(f"ping-pong: {args.round_trips} round trips of ~300 B between two processes on loopback{ll}")
    print(f"  zenoh, as the nodes publish and take : CPU {res['zenoh_ping_cpu_us']:6.1f} + {res['zenoh_pong_cpu_us']:6.1f} "
          f"= {res['zenoh_cpu_us_per_round_trip']:6.1f} us per round trip (both processes), RTT {res['zenoh_rtt_us']:6.1f} us")
    print(f"  raw TCP socket (the floor)            : CPU {res['tcp_ping_cpu_us']:6.1f} + {res['tcp_pong_cpu_us']:6.1f} "
          f"= {res['tcp_cpu_us_per_round_trip']:6.1f} us per round trip, RTT {res['tcp_rtt_us']:6.1f} us")
    print(f"  zenoh / TCP: {res['zenoh_over_tcp']:.1f}x the CPU")
    return 0


if __name__ == "__main__":
    role = sys.argv[1]
    a = sys.argv[2:]
    if role == "sender":
        role_sender(a[0], float(a[1]), float(a[2]), int(a[3]), a[4], a[5])
    elif role == "receiver":
        role_receiver(a[0], float(a[1]), a[2])
    elif role == "recorder":
        role_recorder(a[0], float(a[1]), a[2], a[3])
    elif role == "ping":
        role_ping(a[0], int(a[1]), bool(int(a[2])), a[3])
    elif role == "pong":
        role_pong(a[0], int(a[1]), bool(int(a[2])), a[3])
    elif role == "tcp":
        role_tcp(a[0], int(a[1]), int(a[2]), a[3])


def run_scenario_bench(config_path: str, mode: str, duration_s: float, overrides: list[str], record: bool) -> dict:
    """Run a scenario through the launcher (real processes, embedded router) and collect its timing figures."""
    from hil.runtime import config as cfgmod
    from hil.runtime.launcher import Launcher

    tmp = Path(tempfile.mkdtemp(prefix="hil-bench-"))
    over = list(overrides) + [f"run.mode={json.dumps(mode)}", f"run.duration_s={duration_s}"]
    if record:
        over.append(f"run.record={json.dumps(str(tmp / 'bench.mcap'))}")
    cfg = cfgmod.load(config_path, over)
    la = Launcher(cfg, progress=False)
    rc = la.run()
    s = la.summary()
    clock = s["nodes"].get(cfg["clock"]) or {}
    n = max(1, clock.get("steps", 0))
    res = {"config": config_path, "mode": mode, "duration_s": duration_s, "rc": rc, "wall_s": s["wall_s"],
           "delay_steps": cfg["run"]["delay_steps"], "record": record,
           "steps": clock.get("steps", 0), "deadline_misses": clock.get("deadline_misses", 0),
           "deadline_miss_pct": 100.0 * clock.get("deadline_misses", 0) / n,
           "stale_inputs": clock.get("stale_inputs", 0), "stale_input_pct": 100.0 * clock.get("stale_inputs", 0) / n,
           "lateness_us_p99": clock.get("lateness_us_p99", 0.0),
           "nodes": {k: {f: v.get(f) for f in ("steps", "compute_us_p50", "compute_us_p99", "latency_us_p50",
                                                "latency_us_p99")} for k, v in s["nodes"].items() if v}}
    # run time excluding start-up: the clock's steps over the wall time between its first and last step
    res["speedup_x_realtime"] = duration_s / s["wall_s"] if s["wall_s"] else 0.0
    run_wall = clock.get("run_wall_s") or 0.0
    res["stepping_wall_s"] = run_wall
    res["stepping_speedup_x_realtime"] = duration_s / run_wall if run_wall else 0.0
    if record and rc == 0:
        res["recorded_messages"] = _count_mcap(str(tmp / "bench.mcap"))
    # CPU per exchange of every process, and the physics share (the CPU time in the physics objects' calls), both
    # over the same window of the stepping (the launcher samples them with the clock's stats)
    cpu = dict(s["cpu_us_per_exchange"])
    res["cpu_us_per_exchange"] = cpu
    res["cpu_us_per_exchange_total"] = round(sum(cpu.values()), 1)
    res["physics_us_per_exchange"] = dict(s["physics_us_per_exchange"])
    phys = sum(res["physics_us_per_exchange"].values())
    tot = res["cpu_us_per_exchange_total"]
    res["physics_share_pct"] = round(100.0 * phys / tot, 1) if tot > 0 else 0.0
    res["cpu_exchanges"] = s["cpu_exchanges"]
    return res


def cmd_bench_scenario(args) -> int:
    res = run_scenario_bench(args.config, args.mode, args.duration, args.set or [], not args.no_record)
    if args.json:
        print(json.dumps(res))
        return 0 if res["rc"] == 0 else 1
    print(f"{args.mode}: {res['config']} {res['duration_s']:.0f} s simulated in {res['wall_s']:.1f} s wall "
          f"(incl. start-up) = {res['speedup_x_realtime']:.2f}x real time; stepping {res['stepping_wall_s']:.1f} s = "
          f"{res['stepping_speedup_x_realtime']:.2f}x; delay {res['delay_steps']} step(s)")
    print(f"  clock: {res['steps']} steps, deadline misses {res['deadline_misses']} ({res['deadline_miss_pct']:.3f} %),"
          f" stale inputs {res['stale_inputs']} ({res['stale_input_pct']:.3f} %), lateness p99 "
          f"{res['lateness_us_p99']:.0f} us")
    cpu, phys = res["cpu_us_per_exchange"], res["physics_us_per_exchange"]
    print(f"  CPU per exchange (user + system, all threads, start-up excluded): {res['cpu_us_per_exchange_total']:.0f} us"
          f" in total, of which physics {sum(phys.values()):.0f} us ({res['physics_share_pct']:.1f} %)")
    for n in sorted(cpu, key=cpu.get, reverse=True):
        extra = f" (physics {phys[n]:.1f} us)" if n in phys else ""
        print(f"    {n:<11} {cpu[n]:8.1f} us{extra}")
    for n, st in res["nodes"].items():
        print(f"  {n:<11} compute p50 {st['compute_us_p50']:7.1f} us p99 {st['compute_us_p99']:7.1f} us, "
              f"latency p50 {st['latency_us_p50']:6.0f} us p99 {st['latency_us_p99']:6.0f} us")
    return 0 if res["rc"] == 0 else 1


def run_soak(config_path: str, duration_s: float, overrides: list[str]) -> dict:
    """A long realtime run with the recorder and a (saving) viewer: memory growth per process, recorder
    completeness, and the clock's timing in the first and the last minute."""
    import threading

    import psutil

    from hil.runtime import config as cfgmod
    from hil.runtime import mcapio
    from hil.runtime.launcher import Launcher

    tmp = Path(tempfile.mkdtemp(prefix="hil-soak-"))
    rec = tmp / "soak.mcap"
    over = list(overrides) + ['run.mode="realtime"', f"run.duration_s={duration_s}", f"run.record={json.dumps(str(rec))}",
                              f'nodes.viewer={{kind="viewer", required=false, sink="save", path="{tmp / "soak.rrd"}"}}']
    cfg = cfgmod.load(config_path, over)
    la = Launcher(cfg, progress=False)
    result: dict = {}
    rss: dict[str, list] = {}
    warm = min(30.0, duration_s / 5)
    t0 = time.monotonic()
    done = threading.Event()

    def _sample():  # the launcher needs the main thread (signal handlers)
        while not done.wait(5.0):
            for name, p in list(la.procs.items()):
                try:
                    rss.setdefault(name, []).append((time.monotonic() - t0,
                                                     psutil.Process(p.proc.pid).memory_info().rss))
                except psutil.Error:
                    pass

    th = threading.Thread(target=_sample, daemon=True)
    th.start()
    result["rc"] = la.run()
    done.set()
    th.join()
    mem = {}
    for name, samples in rss.items():
        base = [r for t, r in samples if t >= warm and r > 0]   # 0: a process already exiting
        if len(base) >= 2:
            mem[name] = {"rss_mb_start": round(base[0] / 1e6, 1), "rss_mb_end": round(base[-1] / 1e6, 1),
                         "growth_pct": round(100.0 * (base[-1] - base[0]) / base[0], 2)}
    counts = mcapio.channel_counts(rec)
    final = {m.src: m.body for _, _, m in mcapio.iter_messages(rec, topics="*/stats") if m.body["final"]}
    dropped = 0
    for node, st in final.items():
        for sig, n in st["published"].items():
            if sig in ("stats", "tap"):   # tap: its contents are recorded on their own keys
                continue
            dropped += max(0, n - counts.get(f"hil/{cfg['run']['id']}/{node}/{sig}", 0))
    clock = cfg["clock"]
    lat = [(m.t_s, m.body["lateness_us_p99"], m.body["deadline_misses"], m.body["stale_inputs"])
           for _, _, m in mcapio.iter_messages(rec, topics=f"*/{clock}/stats") if not m.body["final"]]
    first = [x for x in lat if x[0] <= 60.0]
    last = [x for x in lat if x[0] >= lat[-1][0] - 60.0] if lat else []

    def rate(win):
        if len(win) < 2 or win[-1][0] <= win[0][0]:
            return 0.0
        return (win[-1][2] - win[0][2]) / ((win[-1][0] - win[0][0]) / cfg["run"]["exchange_period_s"]) * 100.0

    return {"config": config_path, "duration_s": duration_s, "rc": result.get("rc"), "memory": mem,
            "max_growth_pct": max((m["growth_pct"] for m in mem.values()), default=0.0),
            "recorder_dropped": dropped, "recorded_messages": sum(counts.values()),
            "lateness_us_p99_first_min": float(np.median([x[1] for x in first])) if first else 0.0,
            "lateness_us_p99_last_min": float(np.median([x[1] for x in last])) if last else 0.0,
            "deadline_miss_pct_first_min": rate(first), "deadline_miss_pct_last_min": rate(last)}


def cmd_bench_soak(args) -> int:
    res = run_soak(args.config, args.duration, args.set or [])
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"soak: {res['config']} {res['duration_s']:.0f} s realtime with recorder and viewer (rc {res['rc']})")
    for n, m in res["memory"].items():
        print(f"  {n:<11} RSS {m['rss_mb_start']:7.1f} -> {m['rss_mb_end']:7.1f} MB ({m['growth_pct']:+.2f} %)")
    print(f"  recorder: {res['recorded_messages']} messages, {res['recorder_dropped']} dropped")
    print(f"  clock lateness p99 first minute {res['lateness_us_p99_first_min']:.0f} us, last minute "
          f"{res['lateness_us_p99_last_min']:.0f} us; deadline misses {res['deadline_miss_pct_first_min']:.2f} % -> "
          f"{res['deadline_miss_pct_last_min']:.2f} %")
    return 0
