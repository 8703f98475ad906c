"""Node faults in a running co-simulation. What the nodes do about a lost or misbehaving node (the EMT's safety pitch,
TSA fallback, held FDNE, command clamp) in the in-process harness: the node objects of `hil run`, its lockstep
payloads bit for bit (tests/test_harness.py), a node lost as when its process dies (Harness.lose: no message to it,
none from it, the clock told as by its liveliness token; run.keep_going). What the processes do (the launcher naming a
killed node, liveliness over zenoh, the recorder restarted) with real processes and a real bus: here the recorder,
in tests/runtime/test_controller_node.py a controller killed in a realtime run, in tests/runtime/test_integration.py
any node SIGKILLed."""
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hil.runtime import bus as busmod
from hil.runtime import config, mcapio
from hil.runtime.harness import Harness
from hil.runtime.node import Context
from tests.runtime.conftest import popen_hil, wait_steps_on_bus

SCEN = "tests/runtime/data/emt_thevenin.toml"
KUNDUR = "configs/kundur_two_area.toml"


def _lockstep(path, *over):
    """The config as the harness runs it: lockstep (the realtime runs these tests were would compute the same when
    nothing is late), a lost node not ending the run (run.keep_going)."""
    return config.load(path, ['run.mode="lockstep"', "run.keep_going=true", *over])


def _codes(h, node="emt"):
    """[(t_s, code)] of a node's events (t_s of the step it happened in)."""
    return [(k * h.ctx.exchange_period_s, code) for k, _, code, _ in h.events[node]]


def test_controller_lost_switches_to_safety_pitch_within_100_ms_and_back():
    """The controller lost after 1.5 s (its process killed), a new one started 1 s later (as an operator would)."""
    from hil.nodes.controller import ControllerNode

    cfg = _lockstep(SCEN, "run.duration_s=8")
    h = Harness(cfg)
    h.run(1500)
    h.lose("controller")
    h.run(1000)
    h.back("controller", ControllerNode("controller", cfg["nodes"]["controller"], Context.from_config(cfg)))
    h.run()
    assert h.k == 8000
    ev = _codes(h)
    codes = [c for _, c in ev]
    assert "node_lost" in codes and "safety_pitch_on" in codes and "safety_pitch_off" in codes, ev
    t_on = next(t for t, c in ev if c == "safety_pitch_on")
    t_cmd_last = max(m.t_s for m in h.messages["controller/pitch/wt1"] if m.t_s < t_on)
    assert t_on - t_cmd_last <= 0.1 + 0.011                    # noticed within 100 ms of simulated time
    pitch = [m.body["pitch_deg"] for m in h.messages["emt/turbine/wt1"]]
    assert max(pitch) > 0.5 and all(0.0 <= x <= 45.0 for x in pitch)   # the safety controller kept pitching


def _kundur_lost_mid_run(node, duration_s):
    """The Kundur case (keep_going), `node` lost after 1000 EMT steps (as its process killed); the harness, run out."""
    h = Harness(_lockstep(KUNDUR, f"run.duration_s={duration_s}"))
    h.run(1000)
    h.lose(node)
    return h.run()


def test_tsa_lost_holds_then_falls_back_to_the_fixed_equivalent():
    h = _kundur_lost_mid_run("tsa", 4)
    ev = _codes(h)
    codes = [c for _, c in ev]
    assert "node_lost" in codes and "tsa_fallback" in codes, ev
    # held for tsa_fallback_s of simulated time after the last reply, then the fixed equivalent
    t_fb = next(t for t, c in ev if c == "tsa_fallback")
    t_last = max(m.t_s for m in h.messages["tsa/norton"])
    assert 0.5 < t_fb - t_last <= 0.5 + 0.05
    steps = [m.k for m in h.messages["emt/boundary"]]
    assert steps[-1] == 3999                            # the EMT node ran to the end
    v = [abs(complex(*m.body["v_pu"][0])) for m in h.messages["emt/boundary"]]
    assert 0.8 < v[-1] < 1.2                            # a sane boundary voltage on the fixed equivalent


@pytest.mark.integration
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


def test_out_of_range_commands_are_clamped_and_flagged():
    """A controller that answers every measurement with 90 deg (a stand-in node, as an external controller would be)."""
    from hil.nodes.controller import ControllerNode

    cfg = _lockstep(SCEN, "run.duration_s=3")

    class Bad(ControllerNode):
        def handle(self, key, msg):
            return {"pitch/wt1": {"pitch_cmd_deg": 90.0}} if key == "emt/turbine/wt1" else {}

    h = Harness(cfg, nodes={"controller": Bad("controller", cfg["nodes"]["controller"], Context.from_config(cfg))})
    h.run()
    assert [m.body["pitch_cmd_deg"] for m in h.messages["controller/pitch/wt1"]] == [90.0] * 300
    codes = [c for _, c in _codes(h)]
    assert "command_clamped" in codes
    pitch = [m.body["pitch_deg"] for m in h.messages["emt/turbine/wt1"]]
    assert max(pitch) <= 45.0 + 1e-9 and max(pitch) > 10.0    # the servo went to its limit, not to 90 deg


def test_fdne_lost_keeps_the_last_coefficients():
    h = _kundur_lost_mid_run("fdne", 3)
    ev = h.events["emt"]
    assert any(code == "node_lost" and "'fdne'" in text for _, _, code, text in ev)
    assert not any(code == "tsa_fallback" for _, _, code, _ in ev)   # the TSA keeps serving the Norton currents
    v = [abs(complex(*m.body["v_pu"][0])) for m in h.messages["emt/boundary"]]
    assert len(v) == 3000 and np.std(v[-1000:]) < 0.01 and 0.9 < v[-1] < 1.1   # same FDNE, steady boundary
