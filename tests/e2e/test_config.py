"""Every experiment composes, and its name says what it runs."""

from importlib import resources

import pytest
from hydra import compose, initialize_config_module

EXPERIMENTS = sorted(p.name.removesuffix(".yaml")
                     for p in resources.files("marl_restore.conf").joinpath("experiment").iterdir()
                     if p.name.endswith(".yaml"))


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_composes(name):
    with initialize_config_module("marl_restore.conf", version_base="1.3"):
        cfg = compose("config", overrides=[f"+experiment={name}"])
    feeder, _, variant = name.partition("_")
    assert cfg.experiment_name == name and cfg.task == "train"
    assert cfg.feeder.spec == feeder
    assert cfg.env.masked == ("unmasked" not in variant)
    assert cfg.env.single_agent == variant.startswith("single")
    assert (cfg.scenario.kind == "random") == (variant == "scenarios") == (cfg.env.observation == "local")


def test_default_is_the_short_ieee13_run():
    with initialize_config_module("marl_restore.conf", version_base="1.3"):
        cfg = compose("config")
    assert cfg.task == "train" and cfg.feeder.spec == "ieee13" and cfg.train.episodes <= 200
    assert cfg.tracking.uri is None  # sqlite mlflow.db in the working directory
