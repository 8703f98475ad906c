"""Security on the bus (docs/security.md): one identity per node, the access control list generated from the config,
safe defaults. The integration test runs the Kundur case in lockstep with authentication on while rogue sessions try
every key class with every kind of identity: none, a wrong password, another node's, the router's (real router,
real processes, real MCAP). Nothing they send reaches a node or the recording, nothing they subscribe to reaches
them, and the physics are bit-identical to an undisturbed run without authentication."""
import json
import os
import stat
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from hil.runtime import bus as busmod
from hil.runtime import acl as aclmod
from hil.runtime import config, security, wire
from hil.runtime import messages  # noqa: F401  registers the runtime types
from tests.runtime.conftest import hil, popen_hil
from tests.test_hostile_messages import (KUNDUR, N_STEPS, PHYSICS, PROBE_SEQ, STATUS, T_X, TURBINE, _final_stats,
                                         _physics, _probe_messages)


def _kundur(*overrides):
    return config.load(KUNDUR, ["bus.auth=true", *overrides])


# --- the generated ACL and the identities (no processes)
def test_acl_allows_each_node_its_own_keys_and_what_its_kind_reads():
    cfg = _kundur()
    acl = aclmod.acl(cfg)
    assert acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    pol = {p["id"]: p for p in acl["policies"]}
    assert set(pol) == {"emt", "tsa", "fdne", "controller", "launcher", "status"}   # the router's login: nothing
    assert all(s["usernames"] == [s["id"]] for s in acl["subjects"])

    def allowed(ident, flow, msg):
        return {k for rid in pol[ident]["rules"] for k in rules[rid]["key_exprs"]
                if flow in rules[rid]["flows"] and msg in rules[rid]["messages"]}

    for ident in ("emt", "tsa", "fdne", "controller"):   # puts only under its own name, @x keys included
        assert allowed(ident, "ingress", "put") == {f"hil/kundur/{ident}/**", f"hil/kundur/{ident}/@x/**"}
        assert allowed(ident, "ingress", "liveliness_token") == {f"hil/kundur/alive/{ident}"}
    assert allowed("tsa", "egress", "put") == {"hil/kundur/emt/@x/boundary", "hil/kundur/emt/control"}
    assert allowed("emt", "egress", "put") == {"hil/kundur/tsa/@x/norton", "hil/kundur/fdne/status",
                                               "hil/kundur/controller/pitch/*", "hil/kundur/emt/control",
                                               "hil/kundur/*/stats", "hil/kundur/*/event"}   # the clock's start-up
    assert allowed("controller", "egress", "put") == {"hil/kundur/emt/turbine/wt1", "hil/kundur/emt/control"}
    assert allowed("emt", "ingress", "query") == {"hil/kundur/fdne/model", "hil/kundur/tsa/initial"}
    assert allowed("launcher", "ingress", "put") == set()
    # with a recorder: it reads every key but the exchange's (their copies come in the taps)
    rec = aclmod.acl(_kundur('run.record="/tmp/x.mcap"'))
    rr = {r["id"]: r for r in rec["rules"]}
    assert rr["recorder-receive"]["key_exprs"] == ["hil/kundur/**", "hil/kundur/emt/control"]


def test_hil_acl_prints_the_generated_list_and_hil_secrets_writes_private_files(tmp_path):
    r = hil("acl", KUNDUR, "--run-id", "r7")
    assert r.returncode == 0, r.stderr
    acl = json.loads(r.stdout)
    assert acl == aclmod.acl(config.load(KUNDUR, ['run.id="r7"']))
    r = hil("secrets", KUNDUR, str(tmp_path / "s"))
    assert r.returncode == 0, r.stderr
    d = tmp_path / "s"
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    users = security.read_users(d / "users.txt")
    assert set(users) == {"emt", "tsa", "fdne", "controller", "launcher", "status", "router"}
    assert len(set(users.values())) == len(users) and min(map(len, users.values())) >= 30
    for name, pw in users.items():
        f = d / f"{name}.cred"
        assert stat.S_IMODE(f.stat().st_mode) == 0o600
        assert f.read_text() == f"{name}:{pw}\n"               # its own line, nobody else's
    assert json.loads((d / "acl.json5").read_text())["default_permission"] == "deny"
    assert security.file_warning(d / "users.txt", "x") is None


def test_credentials_come_from_the_process_own_file_never_the_users_file(tmp_path, monkeypatch):
    for k in (security.ENV_USER, security.ENV_PASSWORD, security.ENV_CREDENTIALS):
        monkeypatch.delenv(k, raising=False)
    assert security.credentials({"users_file": "configs/whatever.txt"}) == (None, None)
    with pytest.raises(security.SecurityError, match="no credentials"):
        busmod.Bus("r", "emt", {"auth": True, "connect": ["tcp/127.0.0.1:1"]})
    two = tmp_path / "users.txt"
    two.write_text("emt:aaaaaaaaaaaaaaaa\ntsa:bbbbbbbbbbbbbbbb\n")
    monkeypatch.setenv(security.ENV_CREDENTIALS, str(two))
    with pytest.raises(security.SecurityError, match="holds 2 identities"):
        security.credentials()
    one = tmp_path / "emt.cred"
    one.write_text("emt:aaaaaaaaaaaaaaaa\n")
    monkeypatch.setenv(security.ENV_CREDENTIALS, str(one))
    assert security.credentials() == ("emt", "aaaaaaaaaaaaaaaa")


def test_warnings_for_open_endpoints_readable_files_and_placeholder_passwords(tmp_path):
    assert security.warnings({}, ["tcp/127.0.0.1:7447", "tcp/localhost:1", "tcp/[::1]:2"]) == []
    w = security.warnings({}, ["tcp/0.0.0.0:7447"])
    assert len(w) == 1 and "authentication is off" in w[0] and "bus.auth=true" in w[0]
    assert security.warnings({"auth": True}, ["tcp/0.0.0.0:7447"]) == []
    f = tmp_path / "users.txt"
    f.write_text("emt:change-me\n")
    os.chmod(f, 0o644)
    assert "chmod 600" in security.warnings({"users_file": str(f)}, [])[0]
    os.chmod(f, 0o600)
    assert "placeholder" in security.warnings({"users_file": str(f)}, [])[0]


def test_hil_router_listens_on_loopback_by_default():
    from hil.runtime.commands import _default_listen

    class A:
        listen = None
    assert _default_listen(A()).listen == ["tcp/127.0.0.1:7447"]


# --- the run under attack
def _msg(mtype, body, run, src, k):
    return wire.encode(wire.Message(mtype, body, run=run, src=src, k=k, t_s=k * T_X, wall_ns=time.time_ns(),
                                    seq=PROBE_SEQ))


def _open(ep, user=None, pw=None):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([ep]))
    c.insert_json5("scouting/multicast/enabled", "false")
    if user is not None:
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": pw}))
    return zenoh.open(c)


class Rogue:
    """Sessions with stolen identities (another node's, the router's) flooding every key class with messages a node
    would take if they reached it: for every step of the run, in the genuine publisher's name."""

    CLASSES = {   # key class -> (owner node, signal, type, body); published by an identity that is not the owner
        "exchange @x": ("emt", "boundary", "boundary", {"v_pu": np.array([[1.5, 0.2]]), "i_pu": np.array([[3.0, 0.0]])}),
        "TSA outputs": ("tsa", "norton", "norton", {"i_norton_pu": np.array([[7.0, 0.0]])}),
        "commands": ("controller", "pitch/wt1", "pitch_cmd", {"pitch_cmd_deg": 27.0}),
        "measurements": ("emt", "turbine/wt1", "turbine", TURBINE),
        "FDNE status": ("fdne", "status", "fdne_status", dict(STATUS, updated=False, index=0)),
        "control": ("emt", "control", "control", {"cmd": "stop", "reason": "rogue"}),
    }

    def __init__(self, ep, run, secrets: Path):
        self.run, self.sent, self.error = run, {}, None
        users = {n: security.read_users(secrets / f"{n}.cred")[n] for n in ("fdne", "tsa", "router")}
        self.writers = {ident: _open(ep, ident, users[ident]) for ident in ("fdne", "tsa", "router")}
        self.reader = _open(ep, "fdne", users["fdne"])     # another session: its own puts never reach it locally
        self.got: list[str] = []
        for k in (f"hil/{run}/**", f"hil/{run}/emt/@x/boundary", f"hil/{run}/controller/pitch/wt1"):
            self.reader.declare_subscriber(k, lambda s: self.got.append(str(s.key_expr)))
        w = self.writers["fdne"].liveliness()
        self.tokens = [w.declare_token(f"hil/{run}/alive/ghost"), w.declare_token(f"hil/{run}/alive/controller")]
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self):
        try:
            while not self.stop.is_set():
                for k in range(0, N_STEPS, 10):
                    for cls, (owner, sig, mtype, body) in self.CLASSES.items():
                        for ident, s in self.writers.items():
                            if ident == owner:
                                continue
                            s.put(busmod.wire_key(self.run, owner, sig, mtype), _msg(mtype, body, self.run, owner, k))
                            self.sent[(cls, ident)] = self.sent.get((cls, ident), 0) + 1
                    if self.stop.is_set():
                        return
        except Exception as e:
            self.error = e

    def close(self):
        self.stop.set()
        self.thread.join(10)
        for t in self.tokens:
            t.undeclare()
        for s in [*self.writers.values(), self.reader]:
            s.close()


def _wait_for(pattern: str, timeout_s: float) -> Path:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        found = sorted(Path("/tmp").glob(pattern))
        if found:
            return found[-1]
        time.sleep(0.1)
    raise AssertionError(f"nothing matches /tmp/{pattern} after {timeout_s} s")


@pytest.mark.integration
def test_rogue_sessions_change_nothing_with_authentication_on(tmp_path, run_id):
    args = ("run", KUNDUR, "--duration", "3", "--mode", "lockstep", "--run-id", run_id)
    quiet, attacked = tmp_path / "quiet.mcap", tmp_path / "attacked.mcap"
    r = hil(*args, "--record", str(quiet), timeout=400)
    assert r.returncode == 0, r.stderr[-3000:]

    p = popen_hil(*args, "--record", str(attacked), "--set", "bus.auth=true")
    rogue = None
    refused = 0
    try:
        log_dir = _wait_for(f"hil-{run_id}-*/secrets/status.cred", 300).parent.parent
        ep = _wait_for(f"{log_dir.name}/endpoint", 60).read_text().strip()
        assert busmod.wait_listening(ep, 60)
        for user, pw in ((None, None), ("emt", "wrong-password"), ("nobody", "x" * 32)):
            try:
                _open(ep, user, pw).close()
            except zenoh.ZError:
                refused += 1
        rogue = Rogue(ep, run_id, log_dir / "secrets")
        rogue.thread.start()
        status = busmod.Bus(run_id, "status", {"connect": [ep], "auth": True,
                                               "_credentials_file": str(log_dir / "secrets" / "status.cred")})
        seen = set()
        while p.poll() is None and not {"emt", "tsa", "fdne", "controller"} <= seen:
            seen |= status.alive_nodes()
        seen |= status.alive_nodes()
        status.close()
        out, err = p.communicate(timeout=400)
    finally:
        if rogue is not None:
            rogue.close()
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert rogue.error is None, rogue.error
    assert p.returncode == 0, err[-3000:]
    assert not (log_dir / "secrets").exists()               # the identities go with the run (issue 29, item 9)
    assert refused == 3                                     # no session without a valid identity
    assert {"emt", "tsa", "fdne", "controller"} <= seen and "ghost" not in seen
    assert all(rogue.sent.get((c, i), 0) >= 300 for c in Rogue.CLASSES for i in ("router",)), rogue.sent
    assert rogue.got == []                                  # another node's identity reads nothing it may not
    assert _probe_messages(attacked) == 0                   # nothing reached the recorder
    a, b = _physics(quiet), _physics(attacked)
    for topic in PHYSICS:
        assert len(a[topic]) > 100, topic
        assert a[topic] == b[topic], f"{topic}: a rogue session changed the physics"
    st = _final_stats(attacked)
    assert st["emt"]["steps"] == N_STEPS and st["emt"]["stale_inputs"] == 0
    for n in ("emt", "tsa", "fdne", "controller"):
        assert st[n]["rejected"] == {}, (n, st[n]["rejected"])     # nothing reached a node to be refused there


@pytest.mark.integration
def test_an_external_controller_logs_in_with_the_credentials_file_the_launcher_names(tmp_path, run_id):
    """`--controller external` with bus.auth: the waiting line names the controller's own credentials file; the
    template logs in with it and commands the turbines; another node's identity could not (ACL above)."""
    import subprocess
    import sys

    from tests.runtime.test_controller_node import TURB, _series

    port = busmod.free_tcp_port()
    rec = tmp_path / "ext.mcap"
    run = popen_hil("run", TURB, "--controller", "external", "--duration", "2", "--record", str(rec), "--run-id",
                    run_id, "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"', "--set", "bus.auth=true",
                    "--keep-secrets")
    cred = _wait_for(f"hil-{run_id}-*/secrets/controller.cred", 120)
    assert busmod.wait_listening(f"tcp/127.0.0.1:{port}", 60)
    env = dict(os.environ, HIL_ZENOH_CREDENTIALS=str(cred))
    tmpl = subprocess.Popen([sys.executable, "nodes/controller_template.py", "--run", run_id, "--connect",
                             f"tcp/127.0.0.1:{port}", "--turbines", "wt1,wt2"], env=env)
    out, err = run.communicate(timeout=300)
    tmpl.wait(timeout=30)
    assert run.returncode == 0, err[-3000:]
    assert cred.exists()                                    # --keep-secrets: left for a user who asked
    assert f"{security.ENV_CREDENTIALS}={cred} python nodes/controller_template.py" in err
    meas, cmd, _ = _series(rec, run_id)
    assert len(cmd) == len(meas) == 200 and {s for *_, s in cmd} == {"controller"}


def test_a_node_kind_that_does_not_declare_what_it_reads_is_refused_with_authentication():
    """With the ACL, a key a kind reads but does not declare (NodeBase.reads) would deliver nothing: the node refuses
    to start, naming the key and the fix, instead of stalling the run."""
    from hil.runtime.node import Context
    from tests.runtime.fixture import PlantNode

    cfg = config.load("tests/runtime/fixture.toml", ["bus.auth=true"])
    name = next(n for n, t in cfg["nodes"].items() if t["kind"].endswith(":PlantNode"))
    node = PlantNode(name, cfg["nodes"][name], Context.from_config(cfg))
    aclmod.check_reads(node, cfg)                     # the fixture declares its input

    class Undeclared(PlantNode):
        @classmethod
        def reads(cls, name, params, cfg):
            return {}

    cfg["nodes"][name]["kind"] = f"{__name__}:Undeclared"
    globals()["Undeclared"] = Undeclared
    with pytest.raises(security.SecurityError, match=r"subscribes to hil/\w+/\w+/u, which its kind does not declare"):
        aclmod.check_reads(Undeclared(name, cfg["nodes"][name], Context.from_config(cfg)), cfg)
