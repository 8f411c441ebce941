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
from .config_rules import island_problem, reference_problem, validate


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
    horizon: int = number(ge=1, le=10_000)  # a bound: an episode's steps are held in memory
    masked: bool = MISSING
    mask_check: str = choice("power_flow", "budget")
    opening: bool = MISSING  # false: agents only close breakers (restoration never sheds load)
    single_agent: bool = MISSING
    penalty: float = number(le=0)
    observation: str = choice("paper", "local")
    reward: str = choice("level", "gain")
    communication: str = choice("none", "island")  # island: messages and bids within an electrical island
    bids: str = choice("value", "advantage")  # under island: a member bids its action's value, or that over staying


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

    RANGES = {"der_available": 1.0, "load_scale": 10.0, "priority_weight": 1e6}  # the largest high of each

    def check(self) -> str | None:
        for name, top in self.RANGES.items():
            pair = getattr(self, name)
            if len(pair) != 2 or not all(math.isfinite(v) for v in pair) or not 0 <= pair[0] <= pair[1] <= top:
                return f"{name}: expected [low, high] with 0 <= low <= high <= {top:g}, got {pair}"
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
class RolloutConfig:
    """``policy=rollout`` (marl_restore/policies/rollout.py): each step's candidate moves, each completed by
    the base policy."""

    candidates: int = number(ge=1)  # candidate moves scored per step (1: the base's own plan)
    base: str = choice("greedy_multi", "greedy")  # the policy that completes each candidate


@dataclass
class ScenariosConfig:
    """A held-out scenario set (task=evaluate, task=freeze): scenario ``i`` of ``split`` from ``seed``."""

    split: str = choice("test", "train", "val")
    count: int = number(ge=1, le=100_000)
    seed: int = number(ge=0)


@dataclass
class EvaluateConfig:
    resume: Optional[str] = MISSING  # task=evaluate: a run directory whose rows (results.json) are kept; the rest are run
    frozen: Optional[str] = MISSING  # a task=freeze file: its scenarios and optima replace the scenario/scenarios sections and the solves
    plans: Optional[str] = MISSING  # policy=plans: JSON {scenario name: [breaker states]}, scored against evaluate.frozen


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
    algorithm: str = choice("iql", "vdn")  # iql: independent DQNs | vdn: TorchRL's QMixerLoss with VDNMixer (agents/mixing.py)

    MAX_WIDTH = 16_384  # a hidden layer's units
    MAX_WEIGHTS = 1 << 26  # units of one hidden layer times the next's (256 MB of float32 weights)

    def check(self) -> str | None:
        if not all(1 <= h <= self.MAX_WIDTH for h in self.hidden):
            return f"hidden: expected a list of layer sizes from 1 to {self.MAX_WIDTH}, got {self.hidden}"
        if any(a * b > self.MAX_WEIGHTS for a, b in zip(self.hidden, self.hidden[1:])):
            return f"hidden: {self.hidden} asks for more than {self.MAX_WEIGHTS} weights between two layers"
        if self.buffer_size < self.batch_size:
            return f"buffer_size: {self.buffer_size} is below batch_size {self.batch_size}"
        if self.batched and self.network != "mlp":
            return f"batched: stacks MLP Q-networks only, not network '{self.network}' (set agent.batched=false)"
        if self.batched and self.algorithm != "iql":
            return f"batched: stacks independent learners; algorithm={self.algorithm} trains one team loss (set agent.batched=false)"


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
    as proven, ``time_limit`` seconds for the whole loop, ``max_rounds`` solve + check rounds (HiGHS),
    ``solver`` highs (rounds of fresh solves) or scip (one branch-and-cut tree per island, the OpenDSS
    check a lazy constraint: optimum/milp/scip.py)."""

    gap: float = number(gt=0, lt=1)
    time_limit: float = number(gt=0)
    max_rounds: int = number(ge=1)
    solver: str = choice("highs", "scip")


@dataclass
class CollectorConfig:
    """Where training collects (marl_restore.loops.collection)."""

    backend: str = choice("local", "ray")  # local: this machine's processes | ray: TorchRL's RayCollector
    workers: int = number(ge=1)  # env copies (processes), one episode each per batch; local 1 = in-process
    ray_address: Optional[str] = MISSING  # ray: an existing cluster ("ray://host:10001", "auto"); null = a local Ray
    overlap: bool = MISSING  # local workers: collect the next batch while the learner trains (one batch of policy lag)


@dataclass
class OptimumConfig:
    method: str = choice("auto", "enumeration", "milp")
    max_enumeration_states: int = number(ge=1)
    cache: bool = MISSING
    milp: MILPConfig = MISSING
    workers: int = number(ge=1)  # processes solving per-scenario optima at once (optimum.parallel.fill_optima)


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


# policy= names that are not a trained run (marl_restore/tasks/evaluate.py); plans: an external method's sequences
BASELINE_POLICIES = ("greedy", "greedy_multi", "rollout", "greedy_local", "greedy_local_clock", "greedy_island_clock", "milp",
                     "plans")


def section(*tasks: str, default: Any = MISSING) -> Any:
    """A top-level key read by these tasks (``"*"``: every task)."""
    return field(default=default, metadata={"tasks": tasks})


@dataclass
class UIConfig:
    url: str = MISSING  # task=ui_links: the MLflow UI's address its links start with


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
    scenario: ScenarioConfig = section("train", "evaluate", "benchmark", "freeze")
    scenarios: ScenariosConfig = section("evaluate", "freeze")
    evaluate: EvaluateConfig = section("evaluate")
    rollout: RolloutConfig = section("evaluate")
    agent: AgentConfig = section("train", "benchmark")
    train: TrainConfig = section("train", "benchmark")
    collector: CollectorConfig = section("train", "benchmark")
    optimum: OptimumConfig = section("*")
    tracking: TrackingConfig = section("*")
    report: ReportConfig = section("report")
    benchmark: BenchmarkConfig = section("benchmark")
    map: MapConfig = section("feeder_map")
    ui: UIConfig = section("ui_links")

    def check(self) -> str | None:
        """The checks across sections, before any work."""
        learns = self.task in ("train", "benchmark")
        if self.task == "train" and self.execution.fill not in (None, "none") and self.env.observation != "local":
            return (f"execution.fill: {self.execution.fill} reads the local observation, which needs "
                    f"env.observation=local (got {self.env.observation})")
        if self.task == "evaluate" and self.execution.given() and self.policy in BASELINE_POLICIES:
            return f"execution: the recipe runs a learned policy, not policy={self.policy}"
        if learns and self.agent.algorithm != "iql":
            if self.env.single_agent:
                return f"agent.algorithm: {self.agent.algorithm} mixes several agents' values, not env.single_agent=true"
            if self.train.refusals:
                return f"train.refusals: per-agent refusal transitions are independent learners' (agent.algorithm={self.agent.algorithm})"
            if self.collector.workers > 1 or self.collector.backend != "local":
                return f"collector: agent.algorithm={self.agent.algorithm} collects in-process (collector.workers=1)"
        if learns and self.env.communication == "island":
            problem = island_problem(self.env, self.execution)
            if problem:
                return problem
        plans = self.policy == "plans"  # an external method's sequences against a task=freeze file
        if self.task == "evaluate" and plans and not (self.evaluate.plans and self.evaluate.frozen):
            return ("policy: plans scores an external method's sequences, evaluate.plans=FILE, against a task=freeze "
                    "file, evaluate.frozen=FILE; give both")
        if self.task == "evaluate" and not plans and self.evaluate.plans:
            return f"evaluate.plans: only policy=plans reads it (got policy={self.policy})"
        if self.optimum.workers > 1 and not self.optimum.cache:
            return "optimum.workers: the worker processes hand their optima over through the cache (optimum.cache=true)"
        if learns and self.agent.network == "breakers" and self.env.observation != "local":
            return "agent.network: breakers reads the local observation, which needs env.observation=local"
        if learns and self.agent.network != "mlp" and (self.collector.workers > 1 or self.collector.backend != "local"):
            return f"collector: worker collectors ship MLP weights only, not agent.network={self.agent.network}"
        for key, value in (("policy", self.policy), ("train.resume", self.train.resume)):
            problem = reference_problem(value or "")
            if problem:
                return f"{key}: {problem}"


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
