"""Node faults in a running co-simulation: the controller killed mid-run (real processes, real bus)."""
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hil.runtime import bus as busmod
from hil.runtime import mcapio
from tests.runtime.conftest import popen_hil, wait_steps_on_bus

pytestmark = pytest.mark.integration
SCEN = "tests/runtime/data/emt_thevenin.toml"


def _wait_emt_steps(port, run_id, n, timeout=120.0):
    wait_steps_on_bus(port, run_id, n, timeout, node="emt")


def test_controller_killed_switches_to_safety_pitch_within_100_ms_and_back(tmp_path, run_id):
    import psutil

    port = busmod.free_tcp_port()
    rec = tmp_path / "faults.mcap"
    p = popen_hil("run", SCEN, "--record", str(rec), "--run-id", run_id, "--duration", "8",
                  "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"')
    assert busmod.wait_listening(f"tcp/127.0.0.1:{port}", 60)
    _wait_emt_steps(port, run_id, 1500)
    victim = next(c for c in psutil.Process(p.pid).children(recursive=True)
                  if "node controller" in " ".join(c.cmdline()))
    victim.send_signal(signal.SIGKILL)
    time.sleep(1.0)
    # a controller comes back: the same node, started by hand as an operator would
    emt = next(c for c in psutil.Process(p.pid).children(recursive=True) if "node emt" in " ".join(c.cmdline()))
    resolved = emt.cmdline()[emt.cmdline().index("--config") + 1]
    back = subprocess.Popen([sys.executable, "-m", "hil", "node", "controller", "--config", resolved],
                            stderr=subprocess.DEVNULL)
    out, err = p.communicate(timeout=180)
    back.wait(timeout=60)
    assert p.returncode == 1 and "node 'controller' was killed by signal SIGKILL" in err   # named, run not lost
    ev = [(m.t_s, m.body["code"]) for _, _, m in mcapio.iter_messages(rec, topics="*/emt/event")]
    codes = [c for _, c in ev]
    assert "node_lost" in codes and "safety_pitch_on" in codes and "safety_pitch_off" in codes, ev
    t_on = next(t for t, c in ev if c == "safety_pitch_on")
    t_cmd_last = max(m.t_s for _, _, m in mcapio.iter_messages(rec, topics="*/controller/pitch/wt1") if m.t_s < t_on)
    assert t_on - t_cmd_last <= 0.1 + 0.011                    # noticed within 100 ms of simulated time
    pitch = [m.body["pitch_deg"] for _, _, m in mcapio.iter_messages(rec, topics="*/emt/turbine/wt1")]
    assert max(pitch) > 0.5 and all(0.0 <= x <= 45.0 for x in pitch)   # the safety controller kept pitching


def _kundur_kill_mid_run(tmp_path, run_id, node, duration_s):
    """Run the Kundur case in realtime (keep_going), SIGKILL `node` after 1000 EMT steps; (returncode, stderr, file)."""
    import psutil

    port = busmod.free_tcp_port()
    rec = tmp_path / f"{node}.mcap"
    p = popen_hil("run", "configs/kundur_two_area.toml", "--record", str(rec), "--run-id", run_id, "--duration",
                  str(duration_s), "--mode", "realtime", "--set", "run.keep_going=true",
                  "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"')
    assert busmod.wait_listening(f"tcp/127.0.0.1:{port}", 60)
    _wait_emt_steps(port, run_id, 1000, timeout=180)
    victim = next(c for c in psutil.Process(p.pid).children(recursive=True) if f"node {node}" in " ".join(c.cmdline()))
    victim.send_signal(signal.SIGKILL)
    out, err = p.communicate(timeout=180)
    return p.returncode, err, rec


def test_tsa_killed_holds_then_falls_back_to_the_fixed_equivalent(tmp_path, run_id):
    rc, err, rec = _kundur_kill_mid_run(tmp_path, run_id, "tsa", 4)
    assert rc == 1 and "node 'tsa' was killed by signal SIGKILL" in err
    ev = [(m.t_s, m.body["code"]) for _, _, m in mcapio.iter_messages(rec, topics="*/emt/event")]
    codes = [c for _, c in ev]
    assert "node_lost" in codes and "tsa_fallback" in codes, ev
    # held for tsa_fallback_s of simulated time after the last reply, then the fixed equivalent (timed from the last
    # reply, not from node_lost: under load zenoh may report the lost token after the fallback has begun)
    t_fb = next(t for t, c in ev if c == "tsa_fallback")
    t_last = max(m.t_s for _, _, m in mcapio.iter_messages(rec, topics="*/tsa/norton"))
    assert 0.5 < t_fb - t_last <= 0.5 + 0.05
    steps = [m.k for _, _, m in mcapio.iter_messages(rec, topics="*/emt/boundary")]
    assert steps[-1] == 3999                            # the EMT node ran to the end
    v = [abs(complex(*m.body["v_pu"][0])) for _, _, m in mcapio.iter_messages(rec, topics="*/emt/boundary")]
    assert 0.8 < v[-1] < 1.2                            # a sane boundary voltage on the fixed equivalent


def test_recorder_killed_and_restarted_continues_in_a_new_file(tmp_path, run_id):
    """The first file is finished (recovered) and readable, a new one continues the run."""
    import psutil

    port = busmod.free_tcp_port()
    rec = tmp_path / "rec.mcap"
    p = popen_hil("run", "tests/runtime/fixture.toml", "--mode", "realtime", "--duration", "8", "--record", str(rec),
                  "--run-id", run_id, "--set", "run.keep_going=true", "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"')
    wait_steps_on_bus(port, run_id, 1500)
    kids = psutil.Process(p.pid).children(recursive=True)
    victim = next(c for c in kids if "node recorder" in " ".join(c.cmdline()))
    resolved = victim.cmdline()[victim.cmdline().index("--config") + 1]
    victim.send_signal(signal.SIGKILL)
    time.sleep(0.5)
    back = subprocess.Popen([sys.executable, "-m", "hil", "node", "recorder", "--config", resolved],
                            stderr=subprocess.PIPE, text=True)
    out, err = p.communicate(timeout=120)
    back.communicate(timeout=60)
    assert back.returncode == 0
    first, second = rec, tmp_path / "rec.1.mcap"
    assert mcapio.is_finished(first) and mcapio.is_finished(second)
    k1 = [m.k for _, _, m in mcapio.iter_messages(first, topics="*/plant/y")]
    k2 = [m.k for _, _, m in mcapio.iter_messages(second, topics="*/plant/y")]
    assert len(k1) > 500 and len(k2) > 500 and max(k1) < min(k2) and max(k2) == 7999
    meta2 = mcapio.run_metadata(second)
    assert meta2["continues"] == str(first)


BAD_CONTROLLER = r'''
import sys, time, msgpack, zenoh
run, ep = sys.argv[1], sys.argv[2]
c = zenoh.Config(); c.insert_json5("mode", '"client"'); c.insert_json5("connect/endpoints", f'["{ep}"]')
s = zenoh.open(c)
pub = s.declare_publisher(f"hil/{run}/controller/pitch/wt1")
stop = []
def on(smp):
    m = msgpack.unpackb(smp.payload.to_bytes())
    pub.put(msgpack.packb({"v": 1, "type": "pitch_cmd", "run": run, "src": "controller", "k": m["k"], "t_s": m["t_s"],
                           "wall_ns": time.time_ns(), "seq": 1, "body": {"pitch_cmd_deg": 90.0}}))
sub = s.declare_subscriber(f"hil/{run}/emt/turbine/wt1", on)
ctl = s.declare_subscriber(f"hil/{run}/*/control", lambda smp: stop.append(1))
tok = s.liveliness().declare_token(f"hil/{run}/alive/controller")
while not stop: time.sleep(0.05)
tok.undeclare(); s.close()
'''


def test_out_of_range_commands_are_clamped_and_flagged(tmp_path, run_id):
    port = busmod.free_tcp_port()
    rec = tmp_path / "clamp.mcap"
    p = popen_hil("run", SCEN, "--controller", "external", "--record", str(rec), "--run-id", run_id, "--duration", "3",
                  "--mode", "lockstep", "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"')
    assert busmod.wait_listening(f"tcp/127.0.0.1:{port}", 60)
    ext = subprocess.Popen([sys.executable, "-c", BAD_CONTROLLER, run_id, f"tcp/127.0.0.1:{port}"])
    out, err = p.communicate(timeout=180)
    ext.kill()
    assert p.returncode == 0, err
    codes = [m.body["code"] for _, _, m in mcapio.iter_messages(rec, topics="*/emt/event")]
    assert "command_clamped" in codes
    pitch = [m.body["pitch_deg"] for _, _, m in mcapio.iter_messages(rec, topics="*/emt/turbine/wt1")]
    assert max(pitch) <= 45.0 + 1e-9 and max(pitch) > 10.0    # the servo went to its limit, not to 90 deg


def test_fdne_killed_keeps_the_last_coefficients(tmp_path, run_id):
    rc, err, rec = _kundur_kill_mid_run(tmp_path, run_id, "fdne", 3)
    assert rc == 1 and "node 'fdne' was killed by signal SIGKILL" in err
    ev = [m.body for _, _, m in mcapio.iter_messages(rec, topics="*/emt/event")]
    assert any(e["code"] == "node_lost" and "'fdne'" in e["text"] for e in ev)
    assert not any(e["code"] == "tsa_fallback" for e in ev)       # the TSA keeps serving the Norton currents
    v = [abs(complex(*m.body["v_pu"][0])) for _, _, m in mcapio.iter_messages(rec, topics="*/emt/boundary")]
    assert len(v) == 3000 and np.std(v[-1000:]) < 0.01 and 0.9 < v[-1] < 1.1   # same FDNE, steady boundary
