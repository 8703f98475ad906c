"""Bus impairments (delay, jitter, drop, duplication, reordering on chosen links) in a real run: the STR controller
still respects the pitch limits with 20 ms extra delay and 1 % drop on its links, and the metrics show the effect."""
import json

import numpy as np
import pytest

from hil.runtime import config, mcapio
from hil.runtime.config import ConfigError
from tests.runtime.conftest import hil

pytestmark = pytest.mark.integration
SCEN = "tests/runtime/data/emt_thevenin.toml"
IMPAIR = ('bus.impair=[{link = "controller/pitch/*", delay_ms = 20, jitter_ms = 2, drop = 0.01, seed = 1}, '
          '{link = "emt/turbine/*", delay_ms = 20, jitter_ms = 2, drop = 0.01, seed = 2}]')


def test_bad_impairment_config_fails_naming_the_key():
    """In the common shape of hil/validate.py: file, [bus], the rule's key, the value, what is allowed, the fix."""
    with pytest.raises(ConfigError, match=r"\[bus\] impair\[0\]\.drop = 2\.0 is out of range \(allowed: float in "
                                          r"\[0\.0, 1\.0\].*fix: set bus\.impair\[0\]\.drop to a number"):
        config.load(SCEN, ['bus.impair=[{link = "a/b", drop = 2}]'])
    with pytest.raises(ConfigError, match=r"impair\[0\]\.delay = 1 is an unknown key.*Did you mean 'delay_ms'"):
        config.load(SCEN, ['bus.impair=[{link = "a/b", delay = 1}]'])
    with pytest.raises(ConfigError, match=r"impair\[0\]\.link is missing.*fix: add bus\.impair\[0\]\.link"):
        config.load(SCEN, ['bus.impair=[{drop = 0.1}]'])


def test_str_respects_limits_with_delay_and_drop(tmp_path, run_id):
    out = {}
    for name, extra in (("clean", []), ("impaired", ["--set", IMPAIR])):
        rec = tmp_path / f"{name}.mcap"
        r = hil("run", SCEN, "--controller", "str", "--duration", "4", "--record", str(rec), "--run-id", run_id,
                "--set", "run.keep_going=false", *extra, timeout=240)
        assert r.returncode == 0, r.stderr
        m = json.loads(hil("metrics", str(rec), "--json").stdout)
        cmds = np.array([x.body["pitch_cmd_deg"] for _, _, x in mcapio.iter_messages(rec, topics="*/pitch/wt1")])
        fs = {x.src: x.body for _, _, x in mcapio.iter_messages(rec, topics="*/stats") if x.body["final"]}
        out[name] = (m, cmds, fs)
    m, cmds, fs = out["impaired"]
    assert np.all((cmds >= 0.0) & (cmds <= 27.0)) and np.max(np.abs(np.diff(cmds))) <= 0.1 + 1e-9
    assert m["turbines"]["wt1"]["pitch_rate_max_deg_s"] <= 10.0 + 0.5      # applied pitch (servo)
    assert fs["emt"]["impaired"].get("delayed", 0) > 100 and fs["controller"]["impaired"].get("delayed", 0) > 100
    assert fs["emt"]["impaired"].get("dropped", 0) + fs["controller"]["impaired"].get("dropped", 0) > 0
    # the effect shows in the timing figures: the commands arrive about 40 ms later (20 ms each way) and are held
    clean = out["clean"][0]["timing"]
    assert m["timing"]["emt"]["latency_us_p50"] > clean["emt"]["latency_us_p50"] + 15000
    assert m["timing"]["emt"]["stale_inputs"] > clean["emt"]["stale_inputs"]
