"""`hil powerflow`, `hil modes`, `hil simulate`, `hil bench tsa` through the real CLI entry point."""
import json

import pytest

from hil.cli import main


def _json(capsys, argv):
    rc = main(argv)
    out = capsys.readouterr().out
    return rc, json.loads(out)


def test_powerflow_json(capsys):
    rc, d = _json(capsys, ["powerflow", "kundur", "--wind", "off", "--json"])
    assert rc == 0 and d["converged"]
    g = {x["name"]: x for x in d["generators"]}
    assert g["G3"]["p_mw"] == pytest.approx(719.1, abs=1.0)
    assert len(d["buses"]) == 11 and "va_deg" in d["buses"][0]


def test_powerflow_text_and_bad_case(capsys):
    assert main(["powerflow", "ieee39"]) == 0
    assert "G39" in capsys.readouterr().out
    assert main(["powerflow", "nope.json"]) == 2
    assert "not a built-in name" in capsys.readouterr().err


def test_modes_json(capsys):
    rc, d = _json(capsys, ["modes", "kundur", "--wind", "off", "--excitation", "manual", "--json"])
    assert rc == 0
    f = [m["freq_hz"] for m in d["electromechanical_modes"]]
    assert len(f) == 3 and f[0] == pytest.approx(0.545, rel=0.03)
    assert d["electromechanical_modes"][0]["dominant_machines"]


def test_simulate_csv(capsys, tmp_path):
    ev = tmp_path / "ev.json"
    ev.write_text(json.dumps({"events": [{"t_s": 0.2, "type": "fault", "bus": 8, "clear_after_s": 0.1,
                                          "trip_on_clear": [{"from": 7, "to": 8, "circuit": 1}]}]}))
    out = tmp_path / "run.csv"
    rc, d = _json(capsys, ["simulate", "kundur", "--events", str(ev), "--duration", "1.0", "--dt", "0.005",
                           "--out", str(out), "--json"])
    assert rc == 0 and d["events"] == 3 and d["failed_steps"] == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 1 + 201 + 2   # header, 200 steps + t=0, plus one sample at each of the two event times


def test_bench_tsa_json(capsys):
    rc, d = _json(capsys, ["bench", "tsa", "--case", "kundur", "--duration", "1.0", "--dt", "0.01", "--json"])
    assert rc == 0 and d["kundur"]["speedup_x_realtime"] > 0 and d["kundur"]["failed_steps"] == 0


USER_CASE = {
    "name": "smib", "base_mva": 100.0, "f_hz": 50.0, "source": "test: machine - transformer - two lines - strong grid",
    "buses": [{"id": 1, "type": "pv", "base_kv": 20.0}, {"id": 2, "type": "pq"}, {"id": 3, "type": "slack", "vm_pu": 1.0}],
    "branches": [{"from": 1, "to": 2, "x_pu": 0.15, "base_mva": 500.0, "kind": "transformer"},
                 {"from": 2, "to": 3, "r_pu": 0.002, "x_pu": 0.05, "b_pu": 0.02},
                 {"from": 2, "to": 3, "r_pu": 0.002, "x_pu": 0.05, "b_pu": 0.02}],
    "loads": [{"bus": 2, "p_mw": 50.0, "q_mvar": 10.0}],
    "generators": [
        {"name": "GEN", "bus": 1, "p_mw": 400.0, "vset_pu": 1.02,
         "machine": {"model": "genrou", "mbase_mva": 500.0, "h_s": 4.0, "xd_pu": 1.8, "xq_pu": 1.7, "xl_pu": 0.2,
                     "xd1_pu": 0.3, "xq1_pu": 0.55, "xd2_pu": 0.25, "xq2_pu": 0.25, "td01_s": 8.0, "tq01_s": 0.4,
                     "td02_s": 0.03, "tq02_s": 0.05},
         "exciter": {"model": "st1a", "ka": 100.0, "tr_s": 0.02}},
        {"name": "GRID", "bus": 3, "p_mw": 0.0,
         "machine": {"model": "classical", "mbase_mva": 100000.0, "h_s": 1000.0, "xd1_pu": 0.01}}],
}


def test_user_case_file(capsys, tmp_path):
    """A user-written case (explicit lists, own base for the transformer, inline dynamic data) runs through
    powerflow, modes and simulate: one local mode of the machine against the strong grid in 0.5..3 Hz."""
    p = tmp_path / "smib.json"
    p.write_text(json.dumps(USER_CASE))
    rc, d = _json(capsys, ["powerflow", str(p), "--json"])
    assert rc == 0 and d["converged"]
    g = {x["name"]: x for x in d["generators"]}
    assert g["GRID"]["p_mw"] < -340   # the grid absorbs 400 MW minus the 50 MW load and losses
    rc, d = _json(capsys, ["modes", str(p), "--json"])
    modes = d["electromechanical_modes"]
    assert rc == 0 and any(0.5 < m["freq_hz"] < 3.0 and "GEN" in m["dominant_machines"] for m in modes)
    ev = tmp_path / "ev.json"
    ev.write_text(json.dumps([{"t_s": 0.1, "type": "fault", "bus": 2, "x_pu": 0.05, "clear_after_s": 0.08}]))
    rc, d = _json(capsys, ["simulate", str(p), "--events", str(ev), "--duration", "2", "--dt", "0.005", "--json"])
    assert rc == 0 and abs(d["final_omega_pu"]["GEN"] - 1.0) < 0.01


def test_simulate_mcap_is_a_recording_like_any_other(capsys, tmp_path):
    """`hil simulate --out X.mcap` writes tsa_machines/tsa_buses/event messages that the recording tools read."""
    from hil.runtime import mcapio

    ev = tmp_path / "ev.json"
    ev.write_text(json.dumps({"events": [{"t_s": 0.2, "type": "fault", "bus": 8, "clear_after_s": 0.1}]}))
    out = tmp_path / "run.mcap"
    rc, d = _json(capsys, ["simulate", "kundur", "--events", str(ev), "--duration", "1.0", "--dt", "0.005",
                           "--out", str(out), "--json"])
    assert rc == 0 and d["format"] == "mcap"
    counts = mcapio.channel_counts(out)
    assert counts["hil/simulate/tsa/machines"] == counts["hil/simulate/tsa/buses"] >= 201
    codes = [m.body["code"] for _, _, m in mcapio.iter_messages(out, topics="*/event")]
    assert codes[:2] == ["fault_applied", "fault_cleared"]
    speeds = [m.body["speed_pu"] for _, _, m in mcapio.iter_messages(out, topics="*/machines")]
    assert len(speeds[0]) == 4 and max(abs(s[0] - 1.0) for s in speeds) > 1e-4   # the fault moves G1
