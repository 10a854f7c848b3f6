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
    threads: 2                    # optional: torch threads each cell trains with (default 1), or
                                  # {default: 2, d3qn-seed0: 1}: a default and cells by name

The file is read into `SpecFile` by the strict typed parser; `resolve_spec` turns it into a `SweepSpec` with
every algorithm's full train config, which the sweep folder keeps (spec.json) and a rerun must match
(`spec_changes`); only `seeds` and, for cells not finished, `threads` may change between runs, so finished
cells accumulate.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from qrkit.agents.config import ALGORITHMS
from qrkit.config import changed_fields, read_config_data
from qrkit.errors import ConfigError, QrkitError
from qrkit.eval.evaluation import check_report_size
from qrkit.parallel import MAX_THREADS
from qrkit.rollout.metrics import MAX_STEP_BUDGET
from qrkit.rollout.policies import BUILTIN_POLICIES
from qrkit.seeding import MAX_SEED
from qrkit.train.config import MAX_STEP_COUNT, TrainConfig, load_train_config, train_preset
from qrkit.typed import key_shown, parse_dataclass, plain, shown

SPEC_FORMAT = "qrkit-sweep-spec"
SPEC_VERSION = 1
MAX_SEEDS = 10_000
MAX_CELLS = 100_000
MAX_ALGORITHMS = 8
MAX_CURVE_EPISODES = 100_000
_NAME = re.compile(r"[a-z0-9][a-z0-9._-]{0,63}")
"""Algorithm names become folder names."""
DEVICES = ("cpu", "cuda")


@dataclass(frozen=True)
class TaskSpec:
    """One of `preset` (a train preset's name) or `config` (a train config file, relative to the spec)."""

    preset: str | None = None
    config: str | None = None
    overrides: dict[str, Any] | None = None
    """Train config overrides for every algorithm: {agent: {learning_starts: 100}}."""


@dataclass(frozen=True)
class SeedRange:
    start: int
    count: int


@dataclass(frozen=True)
class CurveSpec:
    episodes: int
    every: int | None = None
    """Steps between the curve's checkpoints; the task's checkpoint_every when not given."""


@dataclass(frozen=True)
class EvalSpec:
    episodes: int = 100
    seed: int = 1000
    step_budget: int | None = None
    baselines: list[str] = field(default_factory=list)
    epsilon: float = 0.0
    """A spec resolved before the evaluation's ε existed evaluated greedily."""

    def check(self) -> None:
        if any(b not in BUILTIN_POLICIES for b in self.baselines):
            raise ConfigError(f"eval.baselines: expected a list of built-in policies ({', '.join(BUILTIN_POLICIES)})")
        if len(set(self.baselines)) != len(self.baselines):
            raise ConfigError("eval.baselines: each policy may be given once")
        if not 0 <= self.epsilon <= 1:
            raise ConfigError(f"eval.epsilon: expected a probability in [0, 1], got {shown(self.epsilon)}")
        _integer(self.episodes, "eval.episodes", minimum=1, maximum=100_000)
        _integer(self.seed, "eval.seed", minimum=0, maximum=MAX_SEED)
        if self.step_budget is not None:
            _integer(self.step_budget, "eval.step_budget", minimum=1, maximum=MAX_STEP_BUDGET)


@dataclass(frozen=True)
class SpecFile:
    """A spec file as written (the module's docstring)."""

    task: TaskSpec
    algorithms: list[str] | dict[str, dict[str, Any] | None]
    """Algorithm names, or name: train config overrides (null: the algorithm of that name)."""
    seeds: list[int] | SeedRange
    steps: int | None = None
    curve: CurveSpec | None = None
    eval: EvalSpec | None = None
    device: str = "cpu"
    threads: int | dict[str, int] = 1
    """torch threads a cell trains with, or a mapping of a `default` and cells by name (`qr-d3qn-seed0`)."""


@dataclass(frozen=True)
class SweepSpec:
    """A resolved spec: every algorithm's full train config; what the sweep folder's spec.json holds."""

    algorithms: dict[str, dict[str, Any]]
    """Name → `TrainConfig.to_dict()`."""
    seeds: list[int]
    curve: CurveSpec | None
    """With `every` always given."""
    eval: EvalSpec
    device: str
    threads: int = 1
    """torch threads each training cell trains with: threads split a sum differently, so they are part of
    what a cell computes. A spec resolved before they could be chosen trained on one."""
    cell_threads: dict[str, int] = field(default_factory=dict)
    """Cells (by name) that train with other threads than `threads`."""
    format: str = SPEC_FORMAT
    format_version: int = SPEC_VERSION

    @property
    def names(self) -> list[str]:
        return list(self.algorithms)

    def threads_for(self, cell: Cell) -> int:
        """The torch threads `cell` trains with; the baselines train nothing, and every evaluation runs on one
        (`qrkit.rollout.worker`)."""
        if cell.algorithm is None:
            return 1
        return self.cell_threads.get(cell.name, self.threads)

    @property
    def task(self) -> TrainConfig:
        """The first algorithm's train config: its `sim` is every algorithm's task."""
        return TrainConfig.from_dict(next(iter(self.algorithms.values())))

    def check(self) -> None:
        if not self.algorithms or len(self.algorithms) > MAX_ALGORITHMS:
            raise ConfigError(f"algorithms: expected 1 to {MAX_ALGORITHMS}")
        for name in self.algorithms:
            if not _NAME.fullmatch(name):
                raise ConfigError(f"algorithms: name {name!r} must be lowercase letters, digits, '.', '_' or '-'")
        if not self.seeds or len(self.seeds) > MAX_SEEDS:
            raise ConfigError(f"seeds: expected a non-empty list of at most {MAX_SEEDS} seeds")
        for i, seed in enumerate(self.seeds):
            _integer(seed, f"seeds[{i}]", minimum=0, maximum=MAX_SEED)
        if len(set(self.seeds)) != len(self.seeds):
            raise ConfigError("seeds: each seed may be given once")
        if self.curve is not None:
            if self.curve.every is None:
                raise ConfigError("curve.every: missing")
            _integer(self.curve.every, "curve.every", minimum=1)
            _integer(self.curve.episodes, "curve.episodes", minimum=1, maximum=MAX_CURVE_EPISODES)
        self.eval.check()
        if self.device not in DEVICES:
            raise ConfigError(f"device: must be one of {', '.join(DEVICES)}, got {shown(self.device)}")
        if len(self.seeds) * (len(self.algorithms) + 1) > MAX_CELLS:
            raise ConfigError(f"more than {MAX_CELLS} cells")
        _integer(self.threads, "threads", minimum=1, maximum=MAX_THREADS)
        check_cell_threads(self, self.cell_threads)
        for name, threads in self.cell_threads.items():
            if threads == self.threads:  # one spec, one resolved form: such a cell is the default's
                raise ConfigError(f"threads.{key_shown(name)}: the default's threads, given as a cell's")


@dataclass(frozen=True)
class Cell:
    """One unit of work: train one algorithm with one seed, then evaluate it (or, with `algorithm`
    None, evaluate the spec's baselines once)."""

    algorithm: str | None
    seed: int | None

    @property
    def name(self) -> str:
        return "baselines" if self.algorithm is None else f"{self.algorithm}-seed{self.seed}"


def load_spec(path: str | Path, *, reproducible: bool = False) -> SweepSpec:
    """Read and resolve a spec file; every mistake is a `ConfigError` naming the file and field. `reproducible`
    trains every cell in the reproducible mode (`TrainConfig.reproducible`), as a task override would."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such spec file")
    data = read_config_data(path)
    try:
        task = data.get("task") if isinstance(data, dict) else None
        overrides = task.get("overrides") if isinstance(task, dict) else None
        if reproducible and isinstance(task, dict) and (overrides is None or isinstance(overrides, dict)):
            task["overrides"] = {**(overrides or {}), "reproducible": True}
        return resolve_spec(data, path.parent)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def resolve_spec(data: Any, base: Path) -> SweepSpec:
    """The spec with each algorithm's full, validated train config."""
    if not isinstance(data, dict):
        raise ConfigError(f"the spec: expected a mapping, got {shown(data)}")
    written: SpecFile = parse_dataclass(SpecFile, data)
    task = _task(written.task, base)
    if written.steps is not None:
        task["steps"] = _integer(written.steps, "steps", minimum=1, maximum=MAX_STEP_COUNT)
    algorithms = _algorithms(written.algorithms, task)
    seeds = _seeds(written.seeds)
    curve = written.curve
    if curve is not None:  # the cells checkpoint where the curve reads, and keep them (numbers do not change)
        every = curve.every if curve.every is not None else task["checkpoint_every"]
        curve = CurveSpec(curve.episodes, every)
        for config in algorithms.values():
            config["checkpoint_every"], config["keep_checkpoints"] = every, 0
    threads, given = _threads(written.threads)
    spec = SweepSpec(algorithms, seeds, curve, written.eval or EvalSpec(), written.device, threads)
    check_cell_threads(spec, given)  # every name checked, then those that only repeat the default dropped
    spec.cell_threads.update({name: n for name, n in given.items() if n != threads})
    spec.check()
    try:
        sim = spec.task.sim
    except ConfigError as exc:  # a curve period the train config refuses
        raise ConfigError(f"curve.every: {exc}") from None
    try:  # the task's episode length bounds what each cell's report holds
        check_report_size(sim, max(len(spec.eval.baselines), 1), spec.eval.episodes)
    except QrkitError as exc:
        raise ConfigError(f"eval.episodes: {exc}") from None
    return spec


def _holds(data: Any, dotted: str) -> bool:
    """Whether nested mappings `data` have the key path `dotted`."""
    for key in dotted.split("."):
        if not isinstance(data, dict) or key not in data:
            return False
        data = data[key]
    return True


def check_resolved(data: Any) -> SweepSpec:
    """A resolved spec read back from a sweep folder, checked field by field (it may come from a stranger)."""
    spec: SweepSpec = parse_dataclass(SweepSpec, data)
    spec.check()
    for name, config in spec.algorithms.items():
        try:
            resolved = TrainConfig.from_dict(config).to_dict()
            # A spec resolved before a field existed lacks it: the field reads as its default.
            if any(_holds(config, path) for path in changed_fields(config, resolved)):
                raise ConfigError("not a resolved train config")
            spec.algorithms[name] = resolved
        except ConfigError as exc:
            raise ConfigError(f"algorithms.{name}.{exc}") from None
    _same_task(spec.algorithms)
    return spec


def _same_task(algorithms: dict[str, dict[str, Any]]) -> None:
    """Every algorithm of a sweep runs the first one's task: the comparison is of agents, not of tasks."""
    first = next(iter(algorithms))
    for name, config in algorithms.items():
        if config["sim"] != algorithms[first]["sim"]:
            raise ConfigError(f"algorithms.{name}: changes the task (sim); every algorithm of a sweep must run the "
                              f"same task as {first}")


def cells(spec: SweepSpec) -> list[Cell]:
    """The baselines (when there are any) first, then every algorithm × seed, seed-major."""
    work = [Cell(None, None)] if spec.eval.baselines else []
    return work + [Cell(name, seed) for seed in spec.seeds for name in spec.algorithms]


def train_config(spec: SweepSpec, algorithm: str) -> TrainConfig:
    return TrainConfig.from_dict(spec.algorithms[algorithm])


def curve_steps(spec: SweepSpec, algorithm: str) -> list[int]:
    """The training steps whose checkpoints the learning curve evaluates (the last one included)."""
    if spec.curve is None:
        return []
    steps = spec.algorithms[algorithm]["steps"]
    every = spec.curve.every
    assert every is not None  # a resolved spec's curve gives it (SweepSpec.check)
    return sorted({*range(every, steps + 1, every), steps})


RERUN_MAY_CHANGE = ("seeds", "threads", "cell_threads")
"""What a rerun's spec may change: seeds add or drop cells, and threads are checked cell by cell (a finished
cell keeps its own, `threads_changed`; a started one resumes only on its own, `qrkit.sweep.cell`)."""


def spec_changes(stored: SweepSpec, spec: SweepSpec) -> list[str]:
    """The fields (dotted paths) where two resolved specs differ, leaving out what a rerun may change."""
    return changed_fields({k: v for k, v in plain(stored).items() if k not in RERUN_MAY_CHANGE},
                          {k: v for k, v in plain(spec).items() if k not in RERUN_MAY_CHANGE})


def threads_changed(stored: SweepSpec, spec: SweepSpec, finished: list[Cell]) -> list[tuple[str, int, int]]:
    """Of the `finished` cells, those to which `spec` gives other threads than `stored` trained them on: each
    cell's name, its threads then and now."""
    return [(cell.name, stored.threads_for(cell), spec.threads_for(cell)) for cell in finished
            if stored.threads_for(cell) != spec.threads_for(cell)]


def _task(task: TaskSpec, base: Path) -> dict[str, Any]:
    if (task.preset is None) == (task.config is None):
        raise ConfigError("task: give exactly one of preset or config")
    if task.preset is not None:
        try:
            resolved = train_preset(task.preset).to_dict()
        except ConfigError as exc:
            raise ConfigError(f"task.preset: {exc}") from None
    else:
        assert task.config is not None  # one of the two, checked above
        resolved = load_train_config(base / task.config).to_dict()
    try:
        return TrainConfig.from_dict(_merge(resolved, task.overrides or {})).to_dict()
    except ConfigError as exc:
        raise ConfigError(f"task.overrides.{exc}") from None


def _algorithms(data: list[str] | dict[str, dict[str, Any] | None], task: dict[str, Any]) -> dict[str, dict[str, Any]]:
    if isinstance(data, list):
        for name in data:
            if name not in ALGORITHMS:
                raise ConfigError(f"algorithms: unknown algorithm {shown(name)} (choose from: "
                                  f"{', '.join(ALGORITHMS)}; or give name: overrides)")
        if len(set(data)) != len(data):
            raise ConfigError("algorithms: each algorithm may be given once")
        data = dict.fromkeys(data)
    if not data:
        raise ConfigError("algorithms: expected a non-empty list of names or a mapping of name: overrides")
    if len(data) > MAX_ALGORITHMS:
        raise ConfigError(f"algorithms: at most {MAX_ALGORITHMS}")
    resolved = {}
    for name, overrides in data.items():
        if not _NAME.fullmatch(name):
            raise ConfigError(f"algorithms: name {name!r} must be lowercase letters, digits, '.', '_' or '-'")
        if overrides is None:
            if name not in ALGORITHMS:
                raise ConfigError(f"algorithms.{name}: unknown algorithm (choose from: {', '.join(ALGORITHMS)}), "
                                  "or give its overrides")
            overrides = {"agent": {"algo": name}}
        try:
            config = TrainConfig.from_dict(_merge(task, overrides))
        except ConfigError as exc:
            raise ConfigError(f"algorithms.{name}.{exc}") from None
        resolved[name] = config.to_dict()
    _same_task(resolved)
    return resolved


def _merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    merged = copy.deepcopy(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def check_cell_threads(spec: SweepSpec, given: dict[str, int]) -> None:
    """Refuse, in one line, threads given for a name that is no training cell of `spec`, or out of range."""
    training = {cell.name for cell in cells(spec) if cell.algorithm is not None}
    for name, threads in given.items():
        if name not in training:
            raise ConfigError(f"threads.{key_shown(name)}: names no training cell of this spec (they are "
                              f"<algorithm>-seed<k>, e.g. {min(training)})")
        _integer(threads, f"threads.{key_shown(name)}", minimum=1, maximum=MAX_THREADS)


def _threads(data: int | dict[str, int]) -> tuple[int, dict[str, int]]:
    """The default threads and every cell given by name (`resolve_spec` keeps those that differ)."""
    if not isinstance(data, dict):
        return data, {}
    if "default" not in data:
        raise ConfigError("threads: a mapping gives a default and cells by name, e.g. {default: 2, d3qn-seed0: 1}")
    default = _integer(data["default"], "threads.default", minimum=1, maximum=MAX_THREADS)
    return default, {name: threads for name, threads in data.items() if name != "default"}


def _seeds(data: list[int] | SeedRange) -> list[int]:
    if isinstance(data, SeedRange):
        count = _integer(data.count, "seeds.count", minimum=1, maximum=MAX_SEEDS)
        start = _integer(data.start, "seeds.start", minimum=0, maximum=MAX_SEED - count + 1)
        return list(range(start, start + count))
    if not data:
        raise ConfigError("seeds: expected a non-empty list of seeds or {start: S, count: N}")
    return data


def _integer(value: Any, where: str, *, minimum: int, maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where}: expected an integer, got {shown(value)}")
    if value < minimum or (maximum is not None and value > maximum):
        bound = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ConfigError(f"{where}: must be {bound}, got {shown(value)}")
    return value
