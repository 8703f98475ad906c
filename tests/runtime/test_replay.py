"""Replay, controller regression and re-runs from recordings, with real processes and a real router."""
import gc
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from hil.runtime import bus as busmod
from hil.runtime import mcapio, wire
from hil.runtime.recorder import McapRecorder
from tests.runtime.conftest import hil

pytestmark = pytest.mark.integration
REC = "tests/runtime/data/turbine_str.mcap"   # 2 s of the turbine fixture with the STR controller (committed)


@pytest.fixture
def router():
    port = busmod.free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    p = subprocess.Popen([sys.executable, "-m", "hil", "router", "--listen", ep], stderr=subprocess.DEVNULL)
    assert busmod.wait_listening(ep)
    yield ep
    p.terminate()
    p.wait(5)


class _Sink:
    """A subscriber on the bus that notes the arrival time of every sample."""

    def __init__(self, ep, keyexpr):
        self.s = busmod.open_session(lambda: busmod.zenoh_config({"connect": [ep]}, mode="client"))
        self.got = []
        self.sub = self.s.declare_subscriber(keyexpr, lambda smp: self.got.append((time.monotonic_ns(), str(smp.key_expr))))

    def close(self):
        self.s.close()


def _synthetic(path, n, period_ns, run="syn"):
    """A synthetic recording (no run behind it, so no completeness record: replayed with --force)."""
    rec = McapRecorder(path, {"purpose": "test"})
    body = {"omega_r_pu": 1.1, "p_e_mw": 180.0, "rated_mw": 200.0, "pitch_deg": 2.0, "t_mech_pu": 0.9,
            "v_pcc_pu": 1.0, "v_pcc_ang_rad": 0.1, "v_b_mag_pu": 1.01, "v_b_ang_rad": 0.05, "x_pu": 0.1}
    t0 = 1_700_000_000_000_000_000
    for k in range(n):
        m = wire.Message("turbine", body, run=run, src="emt", k=k, t_s=k * period_ns / 1e9, wall_ns=t0 + k * period_ns, seq=k + 1)
        rec.write(f"hil/{run}/emt/turbine/wt{1 + k % 2}", wire.encode(m), t0 + k * period_ns)
    rec.close()


def test_replay_at_1x_keeps_the_inter_message_timing(router, tmp_path):
    path = tmp_path / "r.mcap"
    _synthetic(path, 1500, 2_000_000)                   # 3 s at 500 msg/s
    sink = _Sink(router, "hil/syn/**")
    time.sleep(0.5)
    gc.disable()   # the sink lives in the pytest process: a GC pause of its large heap would be charged to the replay
    try:
        r = hil("replay", str(path), "--force", "--connect", router, "--json", timeout=60)
        time.sleep(0.3)
    finally:
        gc.enable()
    sink.close()
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["messages"] == 1500
    assert out["wall_s"] >= out["recorded_span_s"] * 0.999    # paced, not as fast as possible (load only slows it)
    t = np.array([a for a, _ in sink.got], dtype=float)
    assert len(t) == 1500
    # the recorded spacing: the median inter-arrival is the recorded 2 ms (a loaded machine bunches some messages,
    # so no tail percentile in a test: `hil replay --json` prints the pacing error p50/p99/max, docs/replay.md)
    err_ms = (np.diff(t) - 2_000_000) / 1e6
    assert abs(np.median(err_ms)) <= 0.5


def test_replay_asap_is_fast_and_topic_filter_selects(router, tmp_path):
    path = tmp_path / "long.mcap"
    _synthetic(path, 100_000, 1_000_000)                # a 100 s recording at 1 kHz
    sink = _Sink(router, "hil/syn/**")
    time.sleep(0.5)
    r = hil("replay", str(path), "--force", "--asap", "--connect", router, "--json", "--topics", "*/wt1", timeout=120)
    time.sleep(0.5)
    sink.close()
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["messages"] == 50_000 and {k for _, k in sink.got} == {"hil/syn/emt/turbine/wt1"}
    assert len(sink.got) == 50_000
    assert res["speedup_x"] >= 50.0


def test_truncated_or_corrupt_recording_gives_a_clear_error(tmp_path):
    bad = tmp_path / "trunc.mcap"
    data = open(REC, "rb").read()
    bad.write_bytes(data[: len(data) // 2])
    r = hil("replay", str(bad), "--asap", "--connect", "tcp/127.0.0.1:1")
    assert r.returncode == 2 and "trunc.mcap" in r.stderr and "Traceback" not in r.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    r = hil("replay", str(junk), "--asap", "--connect", "tcp/127.0.0.1:1")
    assert r.returncode == 2 and "junk.mcap" in r.stderr and "Traceback" not in r.stderr


# The STR parameters turbine_str.mcap was recorded with whose defaults have changed since (issue 16: dither, covariance
# management, drift term, control law): "the same controller" is the STR with these.
STR_AT_RECORDING = {"dither_deg": 0.05, "dither_hold_samples": 1, "dither_max_error_pu": 0.01, "loss_action": '"reset"',
                    "rls_offset": "false", "control_law": '"error"'}
SAME_STR = [a for k, v in STR_AT_RECORDING.items() for a in ("--set", f"nodes.controller.params.{k}={v}")]


def test_regress_same_controller_is_zero_and_a_changed_gain_is_visible(tmp_path):
    r = hil("regress", REC, "--out", str(tmp_path / "same"), "--json", *SAME_STR, timeout=180)
    assert r.returncode == 0, r.stderr
    same = json.loads(r.stdout)
    for w in ("wt1", "wt2"):
        assert same["turbines"][w]["n"] == 200 and same["turbines"][w]["max_abs_diff_deg"] < 1e-9
    assert (tmp_path / "same" / "regress.png").stat().st_size > 1000
    r = hil("regress", REC, "--out", str(tmp_path / "gain"), "--json", *SAME_STR,
            "--set", "nodes.controller.params.fallback_kp_deg_per_pu=40", timeout=180)
    assert r.returncode == 0, r.stderr
    changed = json.loads(r.stdout)
    assert changed["turbines"]["wt1"]["max_abs_diff_deg"] > 0.1


def test_rerun_of_a_recording_with_another_controller(tmp_path):
    out = tmp_path / "pi.mcap"
    r = hil("run", REC, "--controller", "pi", "--record", str(out), timeout=180)
    assert r.returncode == 0, r.stderr
    meta = mcapio.run_metadata(out)
    assert meta["config"]["nodes"]["controller"]["controller"] == "pi"
    assert meta["config"]["run"]["seed"] == mcapio.run_metadata(REC)["config"]["run"]["seed"]
    assert mcapio.channel_counts(out)[f"hil/{meta['run_id']}/controller/pitch/wt1"] == 200


def test_regress_carries_the_per_algorithm_options(tmp_path):
    """`hil regress --controller X` keeps the recorded params_by_controller (options of each algorithm, e.g. the
    STR's rls_offset), so a replay of an STR run with --controller str runs the same STR."""
    from mcap.writer import Writer
    from hil.runtime.regress import regress_config
    meta = mcapio.run_metadata(REC)
    cfg = meta["config"]
    cname = next(n for n, p in cfg["nodes"].items() if p["kind"] == "controller")
    cfg["nodes"][cname]["params_by_controller"] = {"str": {"rls_offset": True}}
    path = tmp_path / "pbc.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        w.add_metadata("hil.run", {"run_id": meta["run_id"], "config_json": json.dumps(cfg)})
        w.finish()
    for ctl in ("str", "pi"):
        out = regress_config(str(path), controller=ctl, out_dir=tmp_path / ctl)
        node = out["nodes"][cname]
        assert node["controller"] == ctl and node["params_by_controller"] == {"str": {"rls_offset": True}}
