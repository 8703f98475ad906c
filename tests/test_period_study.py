"""hil bench periods' settings (hil/runtime/period_study.py): the overrides for another exchange period keep the
controller, FDNE and TSA rates in time and pass the config checks; the period alone does not."""
import pytest

from hil.runtime import config as cfgmod
from hil.runtime.period_study import period_settings

CONFIGS = ["configs/kundur_two_area.toml", "configs/ieee39.toml", "configs/validation/kundur_fixed_injection.toml"]


@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.parametrize("tx, ctrl, ctrl_delay, fdne, fdne_delay, publish", [
    (0.001, 10, 5, 10, 5, 10), (0.002, 5, 3, 5, 3, 5), (0.005, 2, 2, 2, 2, 2), (0.00835, 1, 1, 1, 1, 1)])
def test_settings_per_period(config, tx, ctrl, ctrl_delay, fdne, fdne_delay, publish):
    over, shown = period_settings(config, tx)
    cfg = cfgmod.load(config, over)                      # accepted by every config check
    emt, tsa, fd = cfg["nodes"]["emt"], cfg["nodes"]["tsa"], cfg["nodes"]["fdne"]
    assert cfg["run"]["exchange_period_s"] == tx and cfg["run"]["delay_steps"] == 1
    assert (emt["controller_period_steps"], emt["controller_delay_steps"]) == (ctrl, ctrl_delay)
    assert (emt["fdne_reply_every"], fd["reply_every"], emt["fdne_delay_steps"]) == (fdne, fdne, fdne_delay)
    assert tsa["publish_every"] == publish
    if "controller" in cfg["nodes"]:
        assert shown["nodes.controller.params.ts_s"] == pytest.approx(ctrl * tx)


@pytest.mark.parametrize("tx", [0.002, 0.005, 0.00835])
def test_the_period_alone_is_refused(tx):
    with pytest.raises(cfgmod.ConfigError, match="ts_s"):
        cfgmod.load("configs/kundur_two_area.toml", [f"run.exchange_period_s={tx!r}"])


def test_half_a_cycle_is_not_a_whole_number_of_emt_steps():
    with pytest.raises(cfgmod.ConfigError, match="0.00835"):
        period_settings("configs/kundur_two_area.toml", 1 / 120)
