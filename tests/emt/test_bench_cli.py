"""`hil bench emt` runs and prints one JSON object with unit-carrying keys (speed is never asserted)."""
import json

from hil.cli import main


def test_bench_emt_json(capsys):
    rc = main(["bench", "emt", "--json", "--seconds", "0.05", "--blocks", "1"])
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    r = json.loads(out[0])
    for k in ("us_per_step", "kernel_us_per_step", "speedup_x_realtime", "dt_us", "us_per_exchange"):
        assert r[k] > 0
    assert r["equivalent"] == "fdne" and r["turbines"] == 1
    assert 100.0 < r["p_e_mw_check"] < 130.0      # 10 m/s: 115 MW
