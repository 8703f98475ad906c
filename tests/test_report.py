"""`hil report`: figures and the metrics table from recordings."""
from pathlib import Path

from tests.runtime.conftest import hil


def test_report_from_recordings_writes_figures_and_table(tmp_path):
    rec = "tests/runtime/data/turbine_str.mcap"
    r = hil("report", rec, rec, "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "report.md").read_text()
    assert "| str | wt1 |" in md and "| str' | wt1 |" in md      # the same controller twice is kept apart
    for f in ("active_power", "rotor_speed", "pitch_angle", "pitch_rate", "mech_torque", "pcc_voltage", "str_gains"):
        assert (tmp_path / f"{f}.png").stat().st_size > 5000, f
    assert Path(tmp_path / "metrics.json").exists()


def test_report_without_input_is_a_clear_error(tmp_path):
    r = hil("report", "--out", str(tmp_path))
    assert r.returncode == 2 and "give recordings" in r.stderr
