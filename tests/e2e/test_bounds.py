"""A config's numbers are finite and within sane bounds, or one ConfigError naming the key: sizes that
would allocate terabytes or run for hours (issue 35) are refused before any work."""

import pytest

from marl_restore.config import compose
from marl_restore.errors import ConfigError

CASES = {
    "scenario.load_scale=[0.5,inf]": "scenario.load_scale",
    "scenario.load_scale=[0.5,nan]": "scenario.load_scale",
    "scenario.der_available=[0.5,2.0]": "scenario.der_available",
    "scenario.priority_weight=[1,1e308]": "scenario.priority_weight",
    "env.horizon=100000": "env.horizon",
    "agent.hidden=[2000000,2000000]": "agent.hidden",
    "agent.hidden=[16384,16384]": "agent.hidden",
    "agent.hidden=[0]": "agent.hidden",
    "scenarios.count=1000000000": "scenarios.count",
    "env.penalty=-inf": "env.penalty",
    "train.eps_decay=inf": "train.eps_decay",
}


@pytest.mark.parametrize("override", sorted(CASES))
def test_out_of_range_is_one_error_naming_the_key(override):
    with pytest.raises(ConfigError) as info:
        compose(["scenario=random", override])
    message = str(info.value)
    assert message.startswith(CASES[override]) and "\n" not in message, message


def test_sane_sizes_still_compose():
    cfg = compose(["scenario=random", "env.horizon=150", "agent.hidden=[256,256]", "scenarios.count=1000"])
    assert cfg.env.horizon == 150 and cfg.agent.hidden == [256, 256]


def test_a_huge_horizon_on_the_command_line_exits_2_at_once(tmp_path, marl_cli):
    proc = marl_cli(tmp_path, "task=train", "feeder=ieee13", "env.horizon=100000")
    assert proc.returncode == 2 and proc.stderr.startswith("error: env.horizon: must be <= 10000"), proc.stderr[-800:]
    assert not (tmp_path / "run").exists()
