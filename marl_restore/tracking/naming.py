"""What an evaluation run is called in the MLflow UI: the policy it measured (a baseline's name, or the
training run's name and seed) and the recipe it was executed with.

The run name is short (``ieee123_scenarios s0 · turns``) and tells two learned policies apart (a short
run id is added when the store holds two training runs of one name and seed); the ``policy_label`` tag
says the same at length; the ``policy`` param is ``runs:/ID`` (or the baseline's name, ``plans:<file
name>`` for an external method's sequences, or ``models:/ID``), never a local path; the logged model a
learned policy came from is found so the evaluation's metrics can be linked to it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ..config import Config

RECIPE_KEYS = ("turns", "fill", "phase_screen")


@dataclasses.dataclass
class PolicyIdentity:
    reference: str  # the `policy` param
    run_name: str
    label: str  # the `policy_label` tag
    trained_run_id: str | None = None
    model_id: str | None = None  # the training run's logged model
    trained_in_store: bool = False  # the store holds the training run


def execution_recipe(cfg: Config, results: dict) -> dict:
    """turns, fill and phase_screen as the evaluation used them: results.json's (its ``execution`` recipe,
    else its top-level keys), else the config's ``execution`` group, else its top-level keys."""
    group, recorded = getattr(cfg, "execution", None), {**results, **(results.get("execution") or {})}
    defaults = {"turns": False, "fill": "none", "phase_screen": False}
    return {key: recorded[key] if recorded.get(key) is not None else getattr(group, key, getattr(cfg, key, defaults[key]))
            for key in RECIPE_KEYS}


def recipe_words(recipe: dict) -> list[str]:
    """``turns``, ``fill`` / ``fill budget`` / ``fill priority``, ``phase screen``: what is not the default."""
    words = ["turns"] if recipe["turns"] else []
    if recipe["fill"] not in (None, "none"):
        words.append(" ".join(["fill", *filter(None, recipe["fill"].removeprefix("greedy_local").split("_"))]))
    return words + (["phase screen"] if recipe["phase_screen"] else [])


def _active_run(client: MlflowClient, run_id: str | None):
    if not run_id:
        return None
    try:
        run = client.get_run(run_id)
    except MlflowException:
        return None
    return run if run.info.lifecycle_stage == "active" else None


def _directory_config(source: str) -> tuple[str | None, str | None]:
    """experiment_name and seed of a training run directory's config.yaml."""
    try:
        data = OmegaConf.load(Path(source) / "config.yaml")
        return str(data.get("experiment_name")), str(data.get("seed"))
    except (OSError, OmegaConfBaseException, TypeError):
        return None, None


def _namesakes(client: MlflowClient, run) -> int:
    """Training runs in the run's experiment with its name and seed."""
    name = run.info.run_name.replace("'", "")
    found = client.search_runs([run.info.experiment_id], filter_string=f"attributes.run_name = '{name}'",
                               max_results=200)
    seed = run.data.params.get("seed")
    return sum(1 for r in found if r.data.tags.get("task") != "evaluate" and r.data.params.get("seed") == seed)


def learned_identity(client: MlflowClient, source: str, trained_run_id: str | None) -> PolicyIdentity:
    """A learned policy (run directory, ``runs:/ID`` or ``models:/ID``) by its training run."""
    model_id = source.removeprefix("models:/").strip("/") if source.startswith("models:/") else None
    if model_id and not trained_run_id:
        try:
            trained_run_id = client.get_logged_model(model_id).source_run_id
        except MlflowException:
            pass
    run = _active_run(client, trained_run_id)
    if run is not None:
        name, seed = run.info.run_name, run.data.params.get("seed")
        outputs = run.outputs.model_outputs if run.outputs else []
        model_id = model_id or (outputs[-1].model_id if outputs else None)
    elif not source.startswith(("runs:/", "models:/")):
        name, seed = _directory_config(source)
    else:
        name, seed = None, None
    name = name or "learned"
    short = f"{name} s{seed}" if seed not in (None, "None") else name
    label = f"learned: {name}" + (f", seed {seed}" if seed not in (None, "None") else "")
    if run is not None and _namesakes(client, run) > 1:
        short += f" #{trained_run_id[:6]}"
    if trained_run_id:
        reference, label = f"runs:/{trained_run_id}", f"{label} (run {trained_run_id[:8]})"
    else:
        reference = source if model_id else f"run directory {Path(source).name}"
    return PolicyIdentity(reference, short, label, trained_run_id, model_id, run is not None)


def baseline_identity(results: dict) -> PolicyIdentity:
    """A policy that is not a trained run: a baseline by name; an external method's sequences
    (``policy=plans``) by their file's name, so two methods' evaluations stay apart."""
    name = results["policy_kind"]
    if name == "plans":
        stem = Path(results["plans"]).stem
        return PolicyIdentity(f"plans:{stem}", f"plans {stem}", f"external plans: {stem}")
    return PolicyIdentity(name, name, f"baseline: {name}")


def policy_identity(client: MlflowClient, cfg: Config, results: dict) -> PolicyIdentity:
    """The evaluated policy, named with its execution recipe."""
    if results["policy_kind"] != "learned":
        identity = baseline_identity(results)
    else:
        identity = learned_identity(client, str(results["policy"]), results.get("trained_run_id"))
    words = ["island"] if results.get("communication") == "island" else recipe_words(execution_recipe(cfg, results))
    if words:
        identity.run_name = " · ".join([identity.run_name, *words])
        identity.label = ", ".join([identity.label, *words])
    return identity
