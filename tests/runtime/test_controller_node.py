"""The controller node (str | pi | none) in the in-process harness (the node objects of `hil run`, its lockstep payloads
bit for bit: tests/test_harness.py), and the external-controller template and a controller lost mid-run over the
real bus (real processes, real zenoh)."""
import re
import subprocess
import sys

import numpy as np
import pytest

from hil.runtime import bus as busmod
from hil.runtime import config, mcapio
from hil.runtime.harness import Harness
from tests.runtime.conftest import popen_hil

TURB = "tests/runtime/turbine_fixture.toml"


def _series(path, run_id, wtg="wt1"):
    meas, cmd, tel = [], [], []
    for topic, _, m in mcapio.iter_messages(path):
        if topic == f"hil/{run_id}/emt/turbine/{wtg}":
            meas.append((m.k, m.body["omega_r_pu"], m.body["pitch_deg"]))
        elif topic == f"hil/{run_id}/controller/pitch/{wtg}":
            cmd.append((m.k, m.body["pitch_cmd_deg"], m.src))
        elif topic == f"hil/{run_id}/controller/telemetry/{wtg}":
            tel.append(m.body)
    return meas, cmd, tel


def _harness_series(h, wtg):
    """_series of the harness's messages."""
    meas = [(m.k, m.body["omega_r_pu"], m.body["pitch_deg"]) for m in h.messages[f"emt/turbine/{wtg}"]]
    cmd = [(m.k, m.body["pitch_cmd_deg"], m.src) for m in h.messages[f"controller/pitch/{wtg}"]]
    tel = [m.body for m in h.messages[f"controller/telemetry/{wtg}"]]
    return meas, cmd, tel


@pytest.mark.parametrize("ctrl", ["str", "pi", "none"])
def test_builtin_controllers_reply_to_every_measurement_within_limits(ctrl):
    """As `hil run TURB --controller CTRL --duration 2` (lockstep)."""
    h = Harness(config.load(TURB, [f'nodes.controller.controller="{ctrl}"', "run.duration_s=2"])).run()
    assert h.k == 2000
    for wtg in ("wt1", "wt2"):
        meas, cmd, tel = _harness_series(h, wtg)
        assert [k for k, *_ in meas] == [k for k, *_ in cmd] == list(range(0, 2000, 10))  # one reply per request
        c = np.array([x[1] for x in cmd])
        assert np.all((c >= 0.0) & (c <= 27.0))
        assert np.max(np.abs(np.diff(c))) <= 10.0 * 0.01 + 1e-9     # 10 deg/s at the 10 ms controller period
        assert len(tel) == len(cmd)
    if ctrl == "none":
        assert np.all(c == 0.0)
    else:
        assert c.max() > 1.0               # the wind step above rated makes the controller pitch
        assert {t["mode"] for t in tel} != {"hold"}


@pytest.mark.integration
def test_controller_template_runs_as_the_external_controller(tmp_path, run_id):
    port = busmod.free_tcp_port()
    rec = tmp_path / "ext.mcap"
    run = popen_hil("run", TURB, "--controller", "external", "--duration", "2", "--record", str(rec),
                    "--run-id", run_id, "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"')
    assert busmod.wait_listening(f"tcp/127.0.0.1:{port}")
    tmpl = subprocess.Popen([sys.executable, "nodes/controller_template.py", "--run", run_id, "--connect",
                             f"tcp/127.0.0.1:{port}", "--turbines", "wt1,wt2"])
    out, err = run.communicate(timeout=120)
    tmpl.wait(timeout=30)
    assert run.returncode == 0, err
    assert "waiting for external node 'controller'" in err
    meas, cmd, _ = _series(rec, run_id)
    assert len(cmd) == len(meas) == 200 and {s for *_, s in cmd} == {"controller"}
    c = np.array([x[1] for x in cmd])
    assert c.max() > 0.5 and np.all((c >= 0) & (c <= 27))


@pytest.mark.integration
def test_the_documented_external_controller_commands_work_as_written(tmp_path):
    """docs/protocol.md section 5, verbatim (plus a short duration and a recording to check): `hil run CONFIG
    --controller external` listens on tcp/127.0.0.1:7447, where `python nodes/controller_template.py --run kundur`
    connects by default; every measurement gets the template's command, and the endpoint is in the log folder."""
    import socket

    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", busmod.DEFAULT_ROUTER_PORT))
        except OSError:
            pytest.skip("port 7447 is in use on this machine (the run would pick another one, as it says)")
    rec = tmp_path / "ext.mcap"
    env = {k: v for k, v in __import__("os").environ.items() if k != busmod.ENV_CONNECT}
    run = popen_hil("run", "configs/kundur_two_area.toml", "--controller", "external", "--duration", "2",
                    "--record", str(rec))
    assert busmod.wait_listening(f"tcp/127.0.0.1:{busmod.DEFAULT_ROUTER_PORT}", 60.0)
    tmpl = subprocess.Popen([sys.executable, "nodes/controller_template.py", "--run", "kundur"], env=env)
    out, err = run.communicate(timeout=300)
    tmpl.wait(timeout=30)
    assert run.returncode == 0, err
    assert "e.g. HIL_ZENOH_CONNECT=tcp/127.0.0.1:7447 python nodes/controller_template.py --run kundur" in err
    meas, cmd, _ = _series(rec, "kundur")
    assert len(cmd) == len(meas) == 200 and {s for *_, s in cmd} == {"controller"}


@pytest.mark.integration
def test_a_controller_lost_mid_run_is_in_the_summary(tmp_path, run_id):
    """Realtime, the controller killed mid-run: the launcher ends the run naming it (a node died: exit 1), and the
    summary says what the EMT did meanwhile (node lost, safety pitch on: count, first time, text), not only the
    nodes' log lines."""
    import os
    import signal

    import psutil

    from tests.runtime.conftest import wait_steps_on_bus

    port = busmod.free_tcp_port()
    run = popen_hil("run", "configs/kundur_two_area.toml", "--mode", "realtime", "--duration", "8", "--run-id", run_id,
                    "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"')
    wait_steps_on_bus(port, run_id, 2000, node="emt")
    ctrl = [k for k in psutil.Process(run.pid).children(recursive=True) if "controller" in " ".join(k.cmdline())]
    assert len(ctrl) == 1
    os.kill(ctrl[0].pid, signal.SIGKILL)
    out, err = run.communicate(timeout=300)
    assert run.returncode == 1 and "node 'controller'" in err, err[-3000:]
    summary = err[err.index(f"run '{run_id}' (realtime)"):]
    assert "warnings and errors of the nodes:" in summary, err[-3000:]
    # x1 on an idle machine; in realtime on a loaded one the controller's first command can also come late at the
    # start (seen in CI: on at 0.100 s, off at 0.156 s, then the kill): the count, whatever it is, and the first time
    assert re.search(r"emt safety_pitch_on x\d+, first at t = ", summary), summary
    assert "emt node_lost x1" in summary, summary
