"""A sweep spec: one task, several algorithms, several training seeds, one evaluation; and its cells.

The spec is a YAML (or JSON) file, docs/sweeps.md its reference:

    task: {preset: fast}          # or {config: FILE}: a train config, relative to the spec;
                                  # optional overrides: {agent: {learning_starts: 100}} for every algorithm
    steps: 30000                  # optional: the task's training steps
    algorithms:                   # a list of algorithm names, or name: overrides of the train config
      d3qn: {agent: {algo: d3qn}}
      qr-d3qn: {agent: {algo: qr-d3qn}}
    seeds: {start: 0, count: 10}  # or a list
    curve: {every: 5000, episodes: 100}    # optional: checkpoint and evaluate every 5000 steps
    eval: {episodes: 200, seed: 1000, step_budget: 6000, baselines: [scripted]}

`resolve_spec` turns it into plain data with every algorithm's full train config, which the sweep
folder keeps and a rerun must match (`spec_changes`); only `seeds` may change between runs, so
finished cells accumulate.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qrkit.agents.config import ALGORITHMS
from qrkit.config import changed_fields, read_config_data, shown
from qrkit.errors import ConfigError, QrkitError
from qrkit.eval.evaluation import check_report_size
from qrkit.rollout.metrics import MAX_STEP_BUDGET
from qrkit.rollout.policies import BUILTIN_POLICIES
from qrkit.seeding import MAX_SEED
from qrkit.train.config import MAX_STEP_COUNT, TrainConfig, load_train_config, train_preset

SPEC_FORMAT = "qrkit-sweep-spec"
SPEC_VERSION = 1
MAX_SEEDS = 10_000
MAX_CELLS = 100_000
_NAME = re.compile(r"[a-z0-9][a-z0-9._-]{0,63}")
"""Algorithm names become folder names."""
_KEYS = {"task", "steps", "algorithms", "seeds", "curve", "eval", "device"}
_EVAL_KEYS = {"episodes", "seed", "step_budget", "baselines", "epsilon"}
_CURVE_KEYS = {"every", "episodes"}
DEVICES = ("cpu", "cuda")


@dataclass(frozen=True)
class Cell:
    """One unit of work: train one algorithm with one seed, then evaluate it (or, with `algorithm`
    None, evaluate the spec's baselines once)."""

    algorithm: str | None
    seed: int | None

    @property
    def name(self) -> str:
        return "baselines" if self.algorithm is None else f"{self.algorithm}-seed{self.seed}"


def load_spec(path: str | Path, *, reproducible: bool = False) -> dict[str, Any]:
    """Read and resolve a spec file; every mistake is a `ConfigError` naming the file and field. `reproducible`
    trains every cell in the reproducible mode (`TrainConfig.reproducible`), as a task override would."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such spec file")
    data = read_config_data(path)
    try:
        task = data.get("task") if isinstance(data, dict) else None
        if reproducible and isinstance(task, dict) and isinstance(task.get("overrides") or {}, dict):
            task["overrides"] = {**(task.get("overrides") or {}), "reproducible": True}
        return resolve_spec(data, path.parent)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def resolve_spec(data: Any, base: Path) -> dict[str, Any]:
    """The spec as plain data with each algorithm's full, validated train config."""
    _mapping(data, "", _KEYS, required={"task", "algorithms", "seeds"})
    task = _task(data["task"], base)
    if "steps" in data:
        task["steps"] = _integer(data["steps"], "steps", minimum=1, maximum=MAX_STEP_COUNT)
    algorithms = _algorithms(data["algorithms"], task)
    seeds = _seeds(data["seeds"])
    any_config = next(iter(algorithms.values()))
    curve = _curve(data.get("curve"), any_config)
    if curve is not None:  # the cells checkpoint where the curve reads, and keep them (numbers do not change)
        for config in algorithms.values():
            config["checkpoint_every"], config["keep_checkpoints"] = curve["every"], 0
    evaluation = _eval(data.get("eval") or {})
    try:  # the task's episode length bounds what each cell's report holds
        check_report_size(TrainConfig.from_dict(any_config).sim, max(len(evaluation["baselines"]), 1),
                          evaluation["episodes"])
    except QrkitError as exc:
        raise ConfigError(f"eval.episodes: {exc}") from None
    device = data.get("device", "cpu")
    if device not in DEVICES:
        raise ConfigError(f"device: must be one of {', '.join(DEVICES)}, got {device!r}")
    if len(seeds) * (len(algorithms) + 1) > MAX_CELLS:
        raise ConfigError(f"more than {MAX_CELLS} cells")
    return {"format": SPEC_FORMAT, "format_version": SPEC_VERSION, "algorithms": algorithms, "seeds": seeds,
            "curve": curve, "eval": evaluation, "device": device}


def _holds(data: Any, dotted: str) -> bool:
    """Whether nested mappings `data` have the key path `dotted`."""
    for key in dotted.split("."):
        if not isinstance(data, dict) or key not in data:
            return False
        data = data[key]
    return True


def check_resolved(data: Any) -> dict[str, Any]:
    """A resolved spec read back from a sweep folder, checked field by field (it may come from a stranger)."""
    _mapping(data, "", {"format", "format_version", "algorithms", "seeds", "curve", "eval", "device"},
             required={"algorithms", "seeds", "curve", "eval", "device"})
    algorithms = data["algorithms"]
    if not isinstance(algorithms, dict) or not algorithms or len(algorithms) > 8:
        raise ConfigError("algorithms: expected a mapping of 1 to 8 train configs")
    for name, config in algorithms.items():
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise ConfigError(f"algorithms: name {name!r} is not a folder name")
        try:
            resolved = TrainConfig.from_dict(config).to_dict()
            # A spec resolved before a field existed lacks it: the field reads as its default.
            if any(_holds(config, path) for path in changed_fields(config, resolved)):
                raise ConfigError("not a resolved train config")
            algorithms[name] = resolved
        except ConfigError as exc:
            raise ConfigError(f"algorithms.{name}.{exc}") from None
    if isinstance(data["eval"], dict):  # a spec resolved before the evaluation's ε existed evaluated greedily
        data["eval"] = {"epsilon": 0.0, **data["eval"]}
    if _seeds(data["seeds"]) != data["seeds"] or _eval(data["eval"]) != data["eval"]:
        raise ConfigError("seeds or eval: not as a resolved spec holds them")
    curve = data["curve"]
    if curve is not None:
        _mapping(curve, "curve", _CURVE_KEYS, required=_CURVE_KEYS)
        _integer(curve["every"], "curve.every", minimum=1)
        _integer(curve["episodes"], "curve.episodes", minimum=1, maximum=100_000)
    if data["device"] not in DEVICES:
        raise ConfigError(f"device: must be one of {', '.join(DEVICES)}")
    return data


def cells(spec: dict[str, Any]) -> list[Cell]:
    """The baselines (when there are any) first, then every algorithm × seed, seed-major."""
    work = [Cell(None, None)] if spec["eval"]["baselines"] else []
    return work + [Cell(name, seed) for seed in spec["seeds"] for name in spec["algorithms"]]


def train_config(spec: dict[str, Any], algorithm: str) -> TrainConfig:
    return TrainConfig.from_dict(spec["algorithms"][algorithm])


def curve_steps(spec: dict[str, Any], algorithm: str) -> list[int]:
    """The training steps whose checkpoints the learning curve evaluates (the last one included)."""
    if spec["curve"] is None:
        return []
    steps = spec["algorithms"][algorithm]["steps"]
    every = spec["curve"]["every"]
    return sorted({*range(every, steps + 1, every), steps})


def spec_changes(stored: dict[str, Any], spec: dict[str, Any]) -> list[str]:
    """The fields (dotted paths) where two resolved specs differ, leaving out `seeds`."""
    return changed_fields({k: v for k, v in stored.items() if k != "seeds"},
                          {k: v for k, v in spec.items() if k != "seeds"})


def _task(data: Any, base: Path) -> dict[str, Any]:
    _mapping(data, "task", {"preset", "config", "overrides"})
    if ("preset" in data) == ("config" in data):
        raise ConfigError("task: give exactly one of preset or config")
    if "preset" in data:
        try:
            task = train_preset(data["preset"]).to_dict()
        except ConfigError as exc:
            raise ConfigError(f"task.preset: {exc}") from None
    elif not isinstance(data["config"], str):
        raise ConfigError("task.config: expected a file name")
    else:
        task = load_train_config(base / data["config"]).to_dict()
    overrides = data.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise ConfigError("task.overrides: expected a mapping of train config overrides")
    try:
        return TrainConfig.from_dict(_merge(task, overrides)).to_dict()
    except ConfigError as exc:
        raise ConfigError(f"task.overrides.{exc}") from None


def _algorithms(data: Any, task: dict[str, Any]) -> dict[str, dict[str, Any]]:
    if isinstance(data, list):
        for name in data:
            if name not in ALGORITHMS:
                raise ConfigError(f"algorithms: unknown algorithm {name!r} (choose from: {', '.join(ALGORITHMS)}; "
                                  "or give name: overrides)")
        data = dict.fromkeys(data)
    if not isinstance(data, dict) or not data:
        raise ConfigError("algorithms: expected a non-empty list of names or a mapping of name: overrides")
    if len(data) > 8:
        raise ConfigError("algorithms: at most 8")
    resolved = {}
    for name, overrides in data.items():
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise ConfigError(f"algorithms: name {name!r} must be lowercase letters, digits, '.', '_' or '-'")
        if overrides is None:
            if name not in ALGORITHMS:
                raise ConfigError(f"algorithms.{name}: unknown algorithm (choose from: {', '.join(ALGORITHMS)}), "
                                  "or give its overrides")
            overrides = {"agent": {"algo": name}}
        if not isinstance(overrides, dict):
            raise ConfigError(f"algorithms.{name}: expected a mapping of train config overrides")
        try:
            config = TrainConfig.from_dict(_merge(task, overrides))
        except ConfigError as exc:
            raise ConfigError(f"algorithms.{name}.{exc}") from None
        resolved[name] = config.to_dict()
    tasks = {name: config["sim"] for name, config in resolved.items()}
    first = next(iter(tasks))
    for name, sim in tasks.items():
        if sim != tasks[first]:
            raise ConfigError(f"algorithms.{name}: changes the task (sim); every algorithm of a sweep must run the "
                              f"same task as {first}")
    return resolved


def _merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    merged = copy.deepcopy(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _seeds(data: Any) -> list[int]:
    if isinstance(data, dict):
        _mapping(data, "seeds", {"start", "count"}, required={"start", "count"})
        count = _integer(data["count"], "seeds.count", minimum=1, maximum=MAX_SEEDS)
        start = _integer(data["start"], "seeds.start", minimum=0, maximum=MAX_SEED - count + 1)
        return list(range(start, start + count))
    if not isinstance(data, list) or not data:
        raise ConfigError("seeds: expected a non-empty list of seeds or {start: S, count: N}")
    if len(data) > MAX_SEEDS:
        raise ConfigError(f"seeds: at most {MAX_SEEDS}")
    seeds = [_integer(seed, "seeds", minimum=0, maximum=MAX_SEED) for seed in data]
    if len(set(seeds)) != len(seeds):
        raise ConfigError("seeds: each seed may be given once")
    return seeds


def _curve(data: Any, config: dict[str, Any]) -> dict[str, int] | None:
    if data is None:
        return None
    _mapping(data, "curve", _CURVE_KEYS, required={"episodes"})
    every = _integer(data.get("every", config["checkpoint_every"]), "curve.every", minimum=1)
    return {"every": every, "episodes": _integer(data["episodes"], "curve.episodes", minimum=1, maximum=100_000)}


def _eval(data: Any) -> dict[str, Any]:
    _mapping(data, "eval", _EVAL_KEYS)
    baselines = data.get("baselines", [])
    if not isinstance(baselines, list) or any(b not in BUILTIN_POLICIES for b in baselines):
        raise ConfigError(f"eval.baselines: expected a list of built-in policies ({', '.join(BUILTIN_POLICIES)})")
    if len(set(baselines)) != len(baselines):
        raise ConfigError("eval.baselines: each policy may be given once")
    budget = data.get("step_budget")
    epsilon = data.get("epsilon", 0.0)
    if isinstance(epsilon, bool) or not isinstance(epsilon, (int, float)) or not 0 <= epsilon <= 1:
        raise ConfigError(f"eval.epsilon: expected a probability in [0, 1], got {shown(epsilon)}")
    return {"episodes": _integer(data.get("episodes", 100), "eval.episodes", minimum=1, maximum=100_000),
            "seed": _integer(data.get("seed", 1000), "eval.seed", minimum=0, maximum=MAX_SEED),
            "step_budget": None if budget is None else _integer(budget, "eval.step_budget", minimum=1,
                                                                maximum=MAX_STEP_BUDGET),
            "baselines": baselines, "epsilon": float(epsilon)}


def _mapping(data: Any, where: str, known: set[str], required: set[str] | frozenset[str] = frozenset()) -> None:
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'the spec'}: expected a mapping, got {type(data).__name__}")
    unknown = sorted(str(key) for key in set(data) - known)
    if unknown:
        raise ConfigError(f"{where + '.' if where else ''}{unknown[0]}: unknown key "
                          f"(known: {', '.join(sorted(known))})")
    missing = sorted(required - set(data))
    if missing:
        raise ConfigError(f"{where + '.' if where else ''}{missing[0]}: missing")


def _integer(value: Any, where: str, *, minimum: int, maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where}: expected an integer, got {shown(value)}")
    if value < minimum or (maximum is not None and value > maximum):
        bound = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ConfigError(f"{where}: must be {bound}, got {shown(value)}")
    return value
