"""Integration: real `hil` processes, a real embedded zenoh router on loopback, real MCAP files."""
import json
import signal
import subprocess
import sys
import time

import msgpack
import psutil
import pytest

from hil.runtime import bus as busmod
from hil.runtime import mcapio
from tests.runtime.conftest import FIXTURE, hil, popen_hil, wait_steps_on_bus

pytestmark = pytest.mark.integration


def _loop_payloads(path):
    """(topic, k, t_s, body) of the loop traffic, wall-clock fields (wall_ns) left out."""
    out = []
    for topic, _, msg in mcapio.iter_messages(path):
        if topic.endswith("/y") or topic.endswith("/u"):
            body = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in msg.body.items()}
            out.append((topic, msg.k, msg.t_s, msg.seq, json.dumps(body, sort_keys=True)))
    return sorted(out)


def _final_stats(path):
    out = {}
    for topic, _, msg in mcapio.iter_messages(path, topics="*/stats"):
        if msg.body["final"]:
            out[msg.src] = msg.body
    return out


def test_lockstep_same_seed_identical_payloads_and_counts(tmp_path, run_id):
    paths = []
    for i, seed in enumerate((3, 3, 4)):
        p = tmp_path / f"r{i}.mcap"
        r = hil("run", FIXTURE, "--duration", "1.0", "--seed", str(seed), "--record", str(p), "--run-id", run_id,
                "--set", "nodes.plant.period_steps=5")
        assert r.returncode == 0, r.stderr
        paths.append(p)
    a, b, c = (_loop_payloads(p) for p in paths)
    assert len(a) == 1000 // 5 * 2
    assert a == b                    # same config + seed: bit-identical payloads
    assert a != c                    # another seed changes the noise, so the check can fail
    # recorder completeness: every published message of the loop is in the file
    counts = mcapio.channel_counts(paths[0])
    fs = _final_stats(paths[0])
    assert fs["plant"]["published"]["y"] == counts[f"hil/{run_id}/plant/y"] == 200
    assert fs["pi"]["published"]["u"] == counts[f"hil/{run_id}/pi/u"] == 200
    assert fs["plant"]["stale_inputs"] == 0 and fs["plant"]["steps"] == 1000
    meta = mcapio.run_metadata(paths[0])
    assert meta["config"]["run"]["seed"] == 3 and "numpy" in meta["versions"] and meta["git_revision"]


def test_realtime_run_reports_stats_and_counts_bad_messages(tmp_path, run_id):
    port = busmod.free_tcp_port()
    rec = tmp_path / "rt.mcap"
    p = popen_hil("run", FIXTURE, "--mode", "realtime", "--duration", "3", "--record", str(rec), "--run-id", run_id,
                  "--json", "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"')
    # an intruder on the same bus sends garbage and NaN to the PI node's input
    assert busmod.wait_listening(f"tcp/127.0.0.1:{port}", 60.0)
    s = busmod.open_session(lambda: busmod.zenoh_config({"connect": [f"tcp/127.0.0.1:{port}"]}, mode="client"), 60.0)
    wait_steps_on_bus(port, run_id, 200)
    key = f"hil/{run_id}/plant/y"
    nan = msgpack.packb({"v": 1, "type": "fixture_y", "run": run_id, "src": "x", "k": 1, "t_s": 0.0, "wall_ns": 0,
                         "seq": 0, "body": {"y": float("nan"), "payload": []}})
    for _ in range(5):
        s.put(key, b"garbage")
        s.put(key, nan)
    # replies to the clock for a far-future step and for step 0 (long used): dropped as bad_step, never used
    for k in (10**9, 0):
        s.put(f"hil/{run_id}/pi/u", msgpack.packb({"v": 1, "type": "fixture_u", "run": run_id, "src": "x", "k": k,
                                                    "t_s": 0.0, "wall_ns": 0, "seq": 0, "body": {"u": 99.0}}))
    out, err = p.communicate(timeout=60)
    s.close()
    assert p.returncode == 0, err
    summ = json.loads(out)
    plant, pi = summ["nodes"]["plant"], summ["nodes"]["pi"]
    assert plant["steps"] == 3000 and plant["final"]
    assert plant["lateness_us_p99"] > 0 and plant["compute_us_p50"] > 0
    assert 0 <= plant["deadline_misses"] < 3000 and 0 <= plant["stale_inputs"] < 3000
    assert pi["rejected"] == {"not_msgpack": 5, "non_finite": 5}
    assert plant["rejected"] == {"bad_step": 2}
    assert pi["latency_us_p50"] > 0
    # the recorder keeps the garbage too (on a channel without schema): nothing on the bus is lost
    counts = mcapio.channel_counts(rec)
    assert counts[key] == 3000 + 10


def _child(launcher_pid, name, timeout=30.0):
    t_end = time.time() + timeout
    seen = []
    while time.time() < t_end:
        seen = []
        for c in psutil.Process(launcher_pid).children(recursive=True):
            try:
                cmd = c.cmdline()
            except psutil.Error:
                continue
            seen.append(cmd)
            if cmd[-4:-2] == ["node", name] or f" node {name} " in " ".join(cmd) + " ":
                return c
        time.sleep(0.1)
    raise AssertionError(f"node {name} not started; children: {seen}")


def _started(run_id, extra=()):
    port = busmod.free_tcp_port()
    rec_args = list(extra) + ["--set", f'bus.router_listen="tcp/127.0.0.1:{port}"']
    return port, rec_args


def test_sigint_of_launcher_leaves_complete_recording(tmp_path, run_id):
    rec = tmp_path / "int.mcap"
    port, extra = _started(run_id)
    p = popen_hil("run", FIXTURE, "--mode", "realtime", "--duration", "60", "--record", str(rec), "--run-id", run_id,
                  *extra)
    wait_steps_on_bus(port, run_id, 500)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    counts = mcapio.channel_counts(rec)            # summary present: the file was finished
    fs = _final_stats(rec)
    n = counts[f"hil/{run_id}/plant/y"]
    assert n > 100 and fs["plant"]["published"]["y"] == n
    assert "interrupted" in err


def test_sigkill_of_a_node_is_named_and_recording_survives(tmp_path, run_id):
    rec = tmp_path / "kill.mcap"
    port, extra = _started(run_id)
    p = popen_hil("run", FIXTURE, "--mode", "realtime", "--duration", "60", "--record", str(rec), "--run-id", run_id,
                  *extra)
    victim = _child(p.pid, "pi")
    wait_steps_on_bus(port, run_id, 500)
    victim.send_signal(signal.SIGKILL)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 1
    assert "node 'pi' was killed by signal SIGKILL" in err
    counts = mcapio.channel_counts(rec)
    assert counts[f"hil/{run_id}/plant/y"] > 100
    assert sum(1 for _ in mcapio.iter_messages(rec)) > 100


def test_missing_node_times_out_with_its_name(run_id):
    port = busmod.free_tcp_port()
    router = subprocess.Popen([sys.executable, "-m", "hil", "router", "--listen", f"tcp/127.0.0.1:{port}"],
                              stderr=subprocess.DEVNULL)
    try:
        busmod.wait_listening(f"tcp/127.0.0.1:{port}")
        r = hil("node", "plant", "--config", FIXTURE, "--run-id", run_id, "--set", "run.start_timeout_s=1.0",
                env={"HIL_ZENOH_CONNECT": f"tcp/127.0.0.1:{port}"}, timeout=60)
    finally:
        router.terminate()
        router.wait(5)
    assert r.returncode == 2
    assert "waiting for node(s) pi" in r.stderr and "HIL_ZENOH_CONNECT" in r.stderr


def test_bad_config_fails_before_any_process_starts(tmp_path):
    t0 = time.monotonic()
    r = hil("run", FIXTURE, "--set", "run.duration_s=-5")
    assert r.returncode == 2 and "[run] duration_s" in r.stderr
    assert time.monotonic() - t0 < 30
    r = hil("run", FIXTURE, "--set", "nodes.pi.kq=1")
    assert r.returncode == 2
    assert "[nodes.pi] kq = 1 is an unknown key" in r.stderr and "fix: remove nodes.pi.kq" in r.stderr
