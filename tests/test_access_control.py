"""Access control on the bus: authenticated sessions (zenoh usrpwd) and an ACL in the launcher's router, so that only
the controller may publish pitch commands and only the EMT node its outputs; a rogue session's commands are not
applied (real router, real processes)."""
import json
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from hil.runtime import bus as busmod
from hil.runtime import mcapio
from tests.runtime.conftest import popen_hil

pytestmark = pytest.mark.integration
SCEN = "tests/runtime/data/emt_thevenin.toml"
SEC = ["--set", 'bus.users_file="configs/security/users.txt"', "--set", 'bus.acl_file="configs/security/acl.json5"']


def _client(ep, user, pw):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([ep]))
    c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": pw}))
    return zenoh.open(c)


def test_rogue_pitch_commands_are_not_applied(tmp_path, run_id):
    port = busmod.free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    rec = tmp_path / "acl.mcap"
    p = popen_hil("run", SCEN, "--controller", "none", "--mode", "lockstep", "--duration", "3", "--record", str(rec),
                  "--run-id", run_id, "--set", f'bus.router_listen="{ep}"', *SEC)
    assert busmod.wait_listening(ep, 60)
    users = busmod.read_users("configs/security/users.txt")
    rogue = None
    for _ in range(100):     # the rogue holds valid credentials of the viewer: authenticated, but not allowed
        try:
            rogue = _client(ep, "viewer", users["viewer"])
            break
        except zenoh.ZError:
            time.sleep(0.1)
    assert rogue is not None
    with pytest.raises(zenoh.ZError):
        _client(ep, "viewer", "wrong-password")          # no session without the right password
    evil = {"v": 1, "type": "pitch_cmd", "run": run_id, "src": "controller", "t_s": 0.0, "wall_ns": 0, "seq": 1,
            "body": {"pitch_cmd_deg": 27.0}}
    import msgpack

    t_end = time.monotonic() + 20
    k = 0
    while p.poll() is None and time.monotonic() < t_end:
        for kk in range(k, k + 50, 10):
            rogue.put(f"hil/{run_id}/controller/pitch/wt1", msgpack.packb(dict(evil, k=kk)))
        k += 50
        time.sleep(0.01)
    out, err = p.communicate(timeout=120)
    rogue.close()
    assert p.returncode == 0, err
    srcs = {m.src for _, _, m in mcapio.iter_messages(rec, topics="*/controller/pitch/wt1")}
    cmds = np.array([m.body["pitch_cmd_deg"] for _, _, m in mcapio.iter_messages(rec, topics="*/controller/pitch/wt1")])
    assert np.all(cmds == 0.0)                      # only the 'none' controller's commands got through
    pitch = [m.body["pitch_deg"] for _, _, m in mcapio.iter_messages(rec, topics="*/emt/turbine/wt1")]
    assert max(pitch) < 15.0 and pitch[-1] < 1.0    # the turbine went to 0 deg, never towards the rogue's 27 deg
    assert srcs == {"controller"}
