"""One typed config schema: Hydra structured configs. The YAML files in ``conf/`` give the values;
these dataclasses give the types and the allowed ranges and choices, and are what the code receives.

Composition validates types and rejects unknown keys (``+train.episods=5`` included); :func:`validate`
checks ranges and choices, naming the key. Tasks receive a :class:`Config` (``OmegaConf.to_object``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, Optional, TypeVar

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from .errors import ConfigError


def choice(*options: str, optional: bool = False) -> Any:
    return field(default=MISSING, metadata={"choices": options, "optional": optional})


def number(*, gt: float | None = None, ge: float | None = None, le: float | None = None, lt: float | None = None) -> Any:
    return field(default=MISSING, metadata={k: v for k, v in (("gt", gt), ("ge", ge), ("le", le), ("lt", lt)) if v is not None})


@dataclass
class FeederConfig:
    spec: str = MISSING  # a bundled spec name (feeders/*.yaml) or a YAML path
    coupling: Optional[str] = choice("networked", "isolated", optional=True)
    der_rating: Optional[str] = choice("per_phase", "total", optional=True)
    weights: str = choice("spec", "uniform")
    cache_size: int = number(ge=0)


@dataclass
class FeedersConfig:
    root: Optional[str] = MISSING
    verify: bool = MISSING


@dataclass
class EnvConfig:
    horizon: int = number(ge=1)
    masked: bool = MISSING
    mask_check: str = choice("power_flow", "budget")
    opening: bool = MISSING  # false: agents only close breakers (restoration never sheds load)
    single_agent: bool = MISSING
    penalty: float = number(le=0)
    observation: str = choice("paper", "local")
    reward: str = choice("level", "gain")


@dataclass
class ScenarioConfig:
    """The outage distribution (marl_restore.grid.scenario.ScenarioSampler): ``fixed`` is the spec's case."""

    kind: str = choice("fixed", "random")
    der_available: list[float] = MISSING  # [low, high]: each DER's available fraction of its kW, uniform
    load_scale: list[float] = MISSING  # [low, high]: each load's demand multiplier, uniform
    priority_probability: float = number(ge=0, le=1)  # a non-critical breaker section becomes a priority
    priority_weight: list[float] = MISSING  # [low, high]: its weight, uniform
    stuck_open: float = number(ge=0, le=1)  # a breaker is out of service
    faulted: float = number(ge=0, le=1)  # the section behind a breaker is damaged

    def check(self) -> str | None:
        for name in ("der_available", "load_scale", "priority_weight"):
            low, high = (getattr(self, name) + [None, None])[:2]
            if len(getattr(self, name)) != 2 or not 0 <= low <= high:
                return f"{name}: expected [low, high] with 0 <= low <= high, got {getattr(self, name)}"
        return None


@dataclass
class ExecutionConfig:
    """How a policy is run, at evaluation and in training's checks alike (marl_restore/policies/recipe.py);
    a key left unset (None) is the trained run's own in task=evaluate, the ``joint`` recipe's in training."""

    turns: Optional[bool] = MISSING  # the agents take turns from the first step (no joint actions)
    fill: Optional[str] = choice("none", "greedy_local_priority", optional=True)  # the completion once every agent stays
    phase_screen: Optional[bool] = MISSING  # an agent skips the closes its own phase measurements say would overload it

    def given(self) -> dict:
        """The keys set."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass
class ScenariosConfig:
    """A held-out scenario set (task=evaluate): scenario ``i`` of ``split`` from ``seed``."""

    split: str = choice("test", "train", "val")
    count: int = number(ge=1)
    seed: int = number(ge=0)


@dataclass
class AgentConfig:
    hidden: list[int] = MISSING
    lr: float = number(gt=0)
    gamma: float = number(ge=0, le=1)
    double_dqn: bool = MISSING
    loss_function: str = choice("l2", "l1", "smooth_l1")
    buffer_size: int = number(ge=1)
    batch_size: int = number(ge=1)
    target_update: str = choice("hard", "soft")
    k_max: int = number(ge=1)
    tau: float = number(gt=0, le=1)
    grad_clip: float = number(gt=0)
    batched: bool = MISSING  # all agents' networks in one stacked, padded forward / loss / Adam step
    network: str = choice("mlp", "breakers")  # agents/networks.py

    def check(self) -> str | None:
        if self.buffer_size < self.batch_size:
            return f"buffer_size: {self.buffer_size} is below batch_size {self.batch_size}"
        if self.batched and self.network != "mlp":
            return f"batched: stacks MLP Q-networks only, not network '{self.network}' (set agent.batched=false)"


@dataclass
class TrainConfig:
    episodes: int = number(ge=1)
    eps_max: float = number(ge=0, le=1)
    eps_min: float = number(ge=0, le=1)
    eps_decay: float = number(ge=0)
    warmup_frames: int = number(ge=1)
    updates_per_episode: int = number(ge=0)
    repair: bool = MISSING  # the paper's joint-action repair while masked
    refusals: bool = MISSING  # also learn that masked-out actions are refused (execution has no mask)
    demonstrations: int = number(ge=0)  # teacher episodes in every agent's demonstration buffer (loops/demonstrations.py)
    teacher: str = choice("greedy", "greedy_multi", "milp")  # who plays them: the look-ahead greedy, its best of three rankings or the per-scenario MILP's answer
    demo_margin: float = number(ge=0)  # large-margin loss: the teacher's action above every other by this much
    demo_weight: float = number(ge=0)  # weight of that loss beside the TD losses
    eval_every: int = number(ge=1)
    validation_scenarios: int = number(ge=1)  # with scenario=random: the greedy checks run on these
    keep_best: bool = MISSING
    best_by: str = choice("fewest_refused", "most_restored")  # keep_best's order of the two check figures
    target_gap: float = number(ge=0, le=1)
    checkpoint_every: int = number(ge=0)
    resume: Optional[str] = MISSING  # a run directory or runs:/RUN_ID to continue from its last checkpoint
    log_every: int = number(ge=1)
    torch_threads: int = number(ge=1)
    solution_repeats: int = number(ge=1)
    progress: bool = MISSING
    objective: Optional[str] = MISSING  # results.json key a sweeper optimises (Hydra's return value)

    def check(self) -> str | None:
        if self.eps_min > self.eps_max:
            return f"eps_min: {self.eps_min} is above eps_max {self.eps_max}"


@dataclass
class MILPConfig:
    """The bound MILP's proof loop (optimum/milp/solve.py): ``gap`` relative bound - answer that counts
    as proven, ``time_limit`` seconds for the whole loop, ``max_rounds`` solve + check rounds."""

    gap: float = number(gt=0, lt=1)
    time_limit: float = number(gt=0)
    max_rounds: int = number(ge=1)


@dataclass
class CollectorConfig:
    """Where training collects (marl_restore.loops.collection)."""

    backend: str = choice("local", "ray")  # local: this machine's processes | ray: TorchRL's RayCollector
    workers: int = number(ge=1)  # env copies (processes), one episode each per batch; local 1 = in-process
    ray_address: Optional[str] = MISSING  # ray: an existing cluster ("ray://host:10001", "auto"); null = a local Ray


@dataclass
class OptimumConfig:
    method: str = choice("auto", "enumeration", "milp")
    max_enumeration_states: int = number(ge=1)
    cache: bool = MISSING
    milp: MILPConfig = MISSING


@dataclass
class TrackingConfig:
    uri: Optional[str] = MISSING
    timeout: float = number(gt=0)  # seconds a request to the store may take (the start-up check too)
    retry_seconds: float = number(ge=0)  # longest back-off between deliveries; the end of a run retries this long
    log_checkpoints: bool = MISSING  # upload checkpoints and replay buffers as artifacts


@dataclass
class ReportConfig:
    feeders: list[str] = MISSING  # MLflow experiments (one per feeder) task=report reads
    dir: Optional[str] = MISSING  # the report folder; None = the Hydra run directory
    standings: bool = MISSING  # also write standings.md (held-out test-split evaluation runs) into the folder
    readme: bool = MISSING  # rewrite README.md's standings block (in the current directory) with the same table

    def check(self) -> str | None:
        if self.readme and not self.standings:
            return "readme: copies the standings table into README.md; it needs report.standings=true"


@dataclass
class BenchmarkConfig:
    env_steps: int = number(ge=1)
    train_episodes: int = number(ge=1)
    repeats: int = number(ge=1)
    max_seconds: float = number(gt=0)
    lever_repeats: int = number(ge=1)  # runs of each lever figure (batched updates, workers): median and spread
    optimum_scenarios: int = number(ge=1)  # test-split scenarios of the per-scenario optimum lever (fresh against reused MILP)


@dataclass
class MapConfig:
    state: str = choice("optimum", "post_outage", "none")


# policy= names that are not a trained run (marl_restore/tasks/evaluate.py)
BASELINE_POLICIES = ("greedy", "greedy_multi", "greedy_local", "greedy_local_clock", "greedy_island_clock", "milp")


def section(*tasks: str, default: Any = MISSING) -> Any:
    """A top-level key read by these tasks (``"*"``: every task)."""
    return field(default=default, metadata={"tasks": tasks})


@dataclass
class Config:
    task: str = section("*")
    seed: int = field(default=MISSING, metadata={"ge": 0, "tasks": ("train", "evaluate", "benchmark")})
    experiment_name: str = section("*")
    plan: Optional[str] = section("check")
    policy: Optional[str] = section("evaluate")
    execution: ExecutionConfig = section("train", "evaluate")
    feeder: FeederConfig = section("*")
    feeders: FeedersConfig = section("*")
    env: EnvConfig = section("train", "evaluate", "benchmark")
    scenario: ScenarioConfig = section("train", "evaluate", "benchmark")
    scenarios: ScenariosConfig = section("evaluate")
    agent: AgentConfig = section("train", "benchmark")
    train: TrainConfig = section("train", "benchmark")
    collector: CollectorConfig = section("train", "benchmark")
    optimum: OptimumConfig = section("*")
    tracking: TrackingConfig = section("*")
    report: ReportConfig = section("report")
    benchmark: BenchmarkConfig = section("benchmark")
    map: MapConfig = section("feeder_map")

    def check(self) -> str | None:
        """The checks across sections, before any work."""
        learns = self.task in ("train", "benchmark")
        if self.task == "train" and self.execution.fill not in (None, "none") and self.env.observation != "local":
            return (f"execution.fill: {self.execution.fill} reads the local observation, which needs "
                    f"env.observation=local (got {self.env.observation})")
        if self.task == "evaluate" and self.execution.given() and self.policy in BASELINE_POLICIES:
            return f"execution: the recipe runs a learned policy, not policy={self.policy}"
        if learns and self.agent.network == "breakers" and self.env.observation != "local":
            return "agent.network: breakers reads the local observation, which needs env.observation=local"
        if learns and self.agent.network != "mlp" and (self.collector.workers > 1 or self.collector.backend != "local"):
            return f"collector: worker collectors ship MLP weights only, not agent.network={self.agent.network}"


# where things are and how a run is shown or resumed, not what it computes (a resumed run may change them)
RUN_ONLY = ("tracking.", "feeders.", "optimum.cache", "train.resume", "train.progress", "train.log_every",
            "train.torch_threads", "train.objective", "train.solution_repeats")


def sections(task: str) -> tuple[str, ...]:
    """The top-level keys ``task`` reads."""
    return tuple(f.name for f in dataclasses.fields(Config) if {"*", task} & set(f.metadata["tasks"]))


def other_tasks_keys(task: str) -> tuple[str, ...]:
    """The top-level keys only other tasks read."""
    return tuple(f.name for f in dataclasses.fields(Config) if f.name not in sections(task))


def matches(key: str, patterns: tuple[str, ...]) -> bool:
    """``key`` is one of ``patterns``, or inside one ending with a dot (a section)."""
    return any(key == p or (p.endswith(".") and key.startswith(p)) for p in patterns)


def validate(node: Any, path: str = "") -> None:
    """Ranges and choices of every field, recursively; a ConfigError naming the first bad key."""
    for f in dataclasses.fields(node):
        value, key = getattr(node, f.name), f"{path}{f.name}"
        if dataclasses.is_dataclass(value):
            validate(value, key + ".")
            continue
        meta = f.metadata
        if "choices" in meta:
            if not (value is None and meta["optional"]) and value not in meta["choices"]:
                raise ConfigError(f"{key}: '{value}' is not one of {list(meta['choices'])}")
            continue
        bounds = (("gt", lambda v, b: v > b, ">"), ("ge", lambda v, b: v >= b, ">="),
                  ("lt", lambda v, b: v < b, "<"), ("le", lambda v, b: v <= b, "<="))
        for name, ok, sign in bounds:
            if name in meta and not (math.isfinite(value) and ok(value, meta[name])):
                raise ConfigError(f"{key}: must be {sign} {meta[name]}, got {value!r}")
    problem = node.check() if hasattr(node, "check") else None
    if problem:
        raise ConfigError(f"{path}{problem}")


def register() -> None:
    """The schema, as the first entry of conf/config.yaml's defaults list (done when marl_restore.conf
    is imported, which Hydra does to read it)."""
    ConfigStore.instance().store(name="schema", node=Config)


T = TypeVar("T")


def merged(base: type[T] | T, prefix: str, *layers) -> T:
    """``base`` (a schema class or an instance) with dict or YAML-text layers merged over it, type-checked
    (unknown keys rejected) and validated; errors name ``prefix`` + the key."""
    try:
        node = OmegaConf.merge(OmegaConf.structured(base), *(OmegaConf.create(x) for x in layers))
        value = OmegaConf.to_object(node)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None)
        raise ConfigError(f"{prefix}{key + ': ' if key else ''}{str(exc).splitlines()[0]}") from None
    validate(value, prefix)
    return value


def group_defaults(schema: type[T], path: str, **overrides) -> T:
    """A config group's YAML values (``path`` under conf/, e.g. ``env/default.yaml``) typed by its schema,
    with keyword overrides: the defaults for library use and tests, written only in the YAML."""
    text = resources.files("marl_restore.conf").joinpath(path).read_text()
    return merged(schema, path.split("/")[0] + ".", text, overrides)


def compose(overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """The typed config the command line would give for these overrides (library use and tests);
    a bad override is a ConfigError naming the key."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig
    from hydra.errors import HydraException

    def run() -> DictConfig:
        try:
            return hydra_compose("config", overrides=list(overrides))
        except (HydraException, OmegaConfBaseException) as exc:
            raise ConfigError(one_line(exc)) from None

    if GlobalHydra.instance().is_initialized():  # inside a Hydra app (a task reading another run's config)
        saved = HydraConfig.instance().cfg
        try:
            return typed(run())
        finally:
            HydraConfig.instance().cfg = saved  # the app's run directory stays its own
    with initialize_config_module("marl_restore.conf", version_base="1.3"):
        try:
            composed = run()
        finally:
            HydraConfig.instance().cfg = None  # a composed config is not a Hydra run: no run directory
    return typed(composed)


def typed(composed) -> Config:
    """A composed Hydra config as a validated :class:`Config`; keys the schema lacks (``+key=...``
    appends) are refused, naming the key."""
    return merged(Config, "", OmegaConf.to_container(composed, resolve=True))


def one_line(exc: BaseException) -> str:
    """A composition error as one line, led by the key it is about when OmegaConf names one, with the
    choices when a config group has no such option."""
    missing = getattr(exc, "missing_cfg_file", None)
    if missing and getattr(exc, "options", None):
        group, _, name = missing.rpartition("/")
        return f"{group}: no config '{name}' (choices: {', '.join(exc.options)})"
    cause = exc
    while cause is not None and not getattr(cause, "full_key", None):
        cause = cause.__cause__ or cause.__context__
    text = str(exc).strip().splitlines()[0]
    if cause is None:
        return text
    detail = str(cause).strip().splitlines()[0]
    return f"{cause.full_key}: {detail}" if detail != text else f"{cause.full_key}: {text}"
