"""rerun views: a recording converted to .rrd (read back with rerun's API) and a live view saved to .rrd."""
import pytest

from hil.runtime import mcapio
from hil.runtime.viewer import rrd_entity_counts
from tests.runtime.conftest import hil

REC = "tests/runtime/data/turbine_str.mcap"


def test_recording_to_rrd_has_the_expected_entities_and_sample_counts(tmp_path):
    out = tmp_path / "t.rrd"
    r = hil("view", REC, "--save", str(out))
    assert r.returncode == 0, r.stderr
    counts = rrd_entity_counts(out)
    n_turb = mcapio.channel_counts(REC)["hil/turb/emt/turbine/wt1"]
    for ent in ("/rotor_speed/wt1", "/active_power/wt1", "/pitch/wt1", "/mech_torque/wt1", "/voltage/wt1_pcc",
                "/voltage/wt1_boundary", "/active_power/wt1_rated", "/pitch/wt1_cmd", "/rotor_speed/wt1_ref",
                "/str_gains/wt1_kp", "/str_model/wt1_b1"):
        assert counts[ent] == n_turb, ent
    assert counts["/pitch_rate/wt1"] == n_turb - 1
    assert counts["/rotor_speed/limit_1.25"] == n_turb            # one limit sample per time, not per turbine
    assert counts["/timing/emt/latency_us_p99"] > 5


def test_corrupt_recording_gives_a_clear_error(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n garbage")
    r = hil("view", str(bad), "--save", str(tmp_path / "x.rrd"))
    assert r.returncode == 2 and "bad.mcap" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.integration
def test_live_view_during_a_run_saves_the_streams(tmp_path, run_id):
    out = tmp_path / "live.rrd"
    r = hil("run", "tests/runtime/turbine_fixture.toml", "--duration", "2", "--run-id", run_id,
            "--view", f"save:{out}", timeout=180)
    assert r.returncode == 0, r.stderr
    counts = rrd_entity_counts(out)
    assert counts.get("/rotor_speed/wt1", 0) > 100 and counts.get("/pitch/wt2_cmd", 0) > 100
