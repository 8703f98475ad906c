"""Recording integrity (hil.runtime.integrity): gaps seen exactly from the publishers' seq, a completeness record in
every file the recorder finishes, and readers that refuse an unfinished, gapped or short recording (real MCAP
files: the committed turbine fixture recording, rewritten through the recorder's own writer)."""
import json
import shutil

import msgpack

import hil.nodes.controller  # noqa: F401  (registers controller_telemetry, as in the recorder process)
from hil import metrics
from hil.runtime import integrity, mcapio, wire
from hil.runtime.recorder import McapRecorder
from tests.runtime.conftest import hil

REC = "tests/runtime/data/turbine_str.mcap"


def test_cover_counts_gaps_duplicates_and_restarts():
    c = integrity.Cover()
    for seq, t in ((1, 0.0), (2, 0.01), (5, 0.04), (6, 0.05), (6, 0.05)):
        c.add(seq, t)
    assert c.n == 4 and c.dups == 1 and c.gaps == [[3, 4, 0.01, 0.04]]
    assert c.missing(6, continues=False) == 2 and c.missing(8, continues=False) == 4   # the gap, then the tail
    c.add(1, 0.06)                                            # the publisher started again
    assert c.restarts == 1 and c.next_seq == 2
    late = integrity.Cover()
    late.add(40, 1.0)
    assert late.missing(40, continues=False) == 39 and late.missing(40, continues=True) == 0
    tail = integrity.Cover()
    for seq in (1, 2, 5):                                     # the last message came after a gap
        tail.add(seq, 0.0)
    assert tail.missing(5, continues=False) == 2


def test_one_forged_high_seq_is_not_a_gap():
    """A message with a seq far ahead (another sender on the key) is not taken as the stream's: the genuine ones
    that follow are neither duplicates nor missing."""
    c = integrity.Cover()
    for seq in (1, 2, 10**9, 3, 4):
        c.add(seq, 0.0)
    assert c.gaps == [] and c.dups == 0 and c.missing(4, continues=False) == 0


def test_the_committed_recording_is_complete():
    c = integrity.check(REC)
    assert c.ok, c.problems
    assert c.verdict["clock_steps"] == c.verdict["n_steps"] == 2000
    assert all(ch["missing"] == 0 and ch["expected"] > 0 for ch in c.verdict["channels"].values())


def _rewrite(src, dst, drop_topic=None, drop_index=None):
    """Write src's messages through the recorder's writer, leaving out one message of one topic."""
    meta = mcapio.metadata_record(src, "hil.run")
    cfg = mcapio.run_metadata(src)["config"]
    rec = McapRecorder(dst, meta, run_id=cfg["run"]["id"], time_key=f"hil/{cfg['run']['id']}/emt/stats",
                       duration_s=cfg["run"]["duration_s"])
    seen = 0
    for topic, log_time, raw in mcapio.iter_messages(src, decode=False):
        if topic == drop_topic:
            seen += 1
            if seen == drop_index:
                continue
        rec.write(topic, raw, log_time)
    verdict = rec.finish_integrity(cfg, set(), continues=False, interrupted=False)
    rec.close()
    return verdict


def test_a_gap_is_found_and_hil_metrics_refuses_the_recording(tmp_path):
    rid = mcapio.run_metadata(REC)["run_id"]
    gapped = tmp_path / "gapped.mcap"
    verdict = _rewrite(REC, gapped, f"hil/{rid}/emt/turbine/wt1", 50)
    ch = verdict["channels"][f"hil/{rid}/emt/turbine/wt1"]
    assert not verdict["complete"] and ch["missing"] == 1 and ch["gaps"][0][:2] == [50, 50]
    r = hil("metrics", str(gapped))
    assert r.returncode == 2 and "emt/turbine/wt1: 1 of 200 not recorded" in r.stderr and "gaps at t = 0.480" in r.stderr
    forced = hil("metrics", str(gapped), "--force", "--json")
    assert forced.returncode == 0 and "WARNING" in forced.stderr
    assert json.loads(forced.stdout)["integrity"]["ok"] is False
    assert hil("report", str(gapped), "--out", str(tmp_path / "rep")).returncode == 2


def test_an_unfinished_recording_is_refused_and_stays_flagged_after_recover(tmp_path):
    trunc = tmp_path / "trunc.mcap"
    data = open(REC, "rb").read()
    trunc.write_bytes(data[: len(data) // 2])
    r = hil("metrics", str(trunc))
    assert r.returncode == 2 and "unfinished" in r.stderr and "hil recover" in r.stderr
    assert hil("recover", str(trunc)).returncode == 0
    r = hil("metrics", str(trunc))
    assert r.returncode == 2 and "no completeness record" in r.stderr and "recovered" in r.stderr
    r = hil("regress", str(trunc), "--out", str(tmp_path / "reg"))
    assert r.returncode == 2 and "hil regress refuses" in r.stderr


def test_a_short_run_is_not_complete(tmp_path):
    """A recording whose clock stopped before the configured duration (Ctrl-C, a failed node) says so."""
    cfg = mcapio.run_metadata(REC)["config"]
    cfg["run"]["duration_s"] = 3.0
    rid = cfg["run"]["id"]
    final = {}
    for topic, _, raw in mcapio.iter_messages(REC, decode=False):
        m = msgpack.unpackb(raw, raw=False)
        if m["type"] == "stats" and m["body"]["final"]:
            final[m["src"]] = m["body"]
    v = integrity.evaluate({}, final, cfg, set())
    assert not v["complete"] and any("ran 2000 of 3000 steps" in m for m in v["missing"])
    assert v["channels"][f"hil/{rid}/emt/turbine/wt1"]["missing"] == 200


def test_a_copy_keeps_its_verdict(tmp_path):
    shutil.copy(REC, tmp_path / "copy.mcap")
    assert integrity.check(tmp_path / "copy.mcap").ok


def test_other_runs_rogue_senders_and_infinite_times_change_nothing(tmp_path):
    """Messages of another run, in another node's name, or with t_s = inf are recorded as they came, but change
    neither the recorder's own figures (its sim time, the completeness) nor `hil metrics`' samples."""
    cfg = mcapio.run_metadata(REC)["config"]
    rid = cfg["run"]["id"]
    path = tmp_path / "rogue.mcap"
    rec = McapRecorder(path, mcapio.metadata_record(REC, "hil.run"), run_id=rid,
                       time_key=f"hil/{rid}/emt/stats", duration_s=cfg["run"]["duration_s"])
    body = {"omega_r_pu": 1.9, "p_e_mw": 999.0, "rated_mw": 200.0, "pitch_deg": 40.0, "t_mech_pu": 0.9,
            "v_pcc_pu": 1.0, "v_pcc_ang_rad": 0.1, "v_b_mag_pu": 1.01, "v_b_ang_rad": 0.05, "x_pu": 0.1}
    for i, (run, src, t_s) in enumerate((("other", "emt", 0.5), (rid, "probe", 0.6), (rid, "emt", float("inf")))):
        raw = msgpack.packb({"v": 1, "type": "turbine", "run": run, "src": src, "k": 600, "t_s": t_s,
                             "wall_ns": 1, "seq": 10**6 + i, "body": body})
        rec.write(f"hil/{rid}/emt/turbine/wt1", raw, 1)
    for topic, log_time, raw in mcapio.iter_messages(REC, decode=False):
        rec.write(topic, raw, log_time)
    stats_inf = wire.encode(wire.Message("stats", {}, run=rid, src="emt", k=5, t_s=0.0, seq=10**6))
    rec.write(f"hil/{rid}/emt/stats", stats_inf.replace(msgpack.packb(0.0), msgpack.packb(float("inf")), 1), 1)
    assert rec.last_t_s <= cfg["run"]["duration_s"] and rec.invalid == 2
    verdict = rec.finish_integrity(cfg, set(), continues=False, interrupted=False)
    rec.close()
    assert verdict["complete"], verdict["missing"]
    assert metrics.metrics(path)["turbines"]["wt1"]["samples"] == 200
