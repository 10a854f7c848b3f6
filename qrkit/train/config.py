"""One config for a training run: the task, the agent and the budget; presets `paper`, `paper-literal`,
`paper-lidar`, `fast`."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from qrkit.agents.config import AgentConfig
from qrkit.config import PRESETS as SIM_PRESETS
from qrkit.config import ConfigData, SimConfig, check_limits, read_config_data
from qrkit.config import preset as sim_preset
from qrkit.errors import ConfigError
from qrkit.seeding import MAX_SEED

MAX_STEP_COUNT = 10**7
"""The largest step count (budget, interval) a training config may give: a run writes a metrics row per
episode, and qrkit reads back at most `qrkit.train.run.MAX_METRICS_LINES` (2^20) of them; 10^7 steps are
also 9 hours at the fast preset's 300 steps/s on one core, days for the paper's camera network."""
MAX_CHECKPOINTS = 10_000
"""The most checkpoints a run may write (steps / checkpoint_every): each holds the replay, so more would
make the run mostly checkpointing."""
MAX_LOG_ROWS = 100_000
"""The most loss/throughput rows a run may write (steps / log_every), beside its episode rows."""
MAX_EVALUATIONS = 1000
"""The most evaluations a run may make (steps / eval_every)."""
MAX_EVAL_WORK = 10**7
"""The most env steps all of a run's evaluations may drive at worst (evaluations × eval_episodes ×
episode.max_steps): hours of the sim on a core, beside the training itself."""


@dataclass
class TrainConfig(ConfigData):
    sim: SimConfig = field(default_factory=SimConfig)
    """The task (see `qrkit config`)."""
    agent: AgentConfig = field(default_factory=AgentConfig)
    """Algorithm and hyper-parameters."""
    steps: int = 435000
    """Env steps to train for (Table III: 435000 training steps)."""
    checkpoint_every: int = 10000
    """Steps between checkpoints (and at the end)."""
    log_every: int = 1000
    """Steps between loss/throughput rows in metrics.jsonl (episodes are logged as they end)."""
    keep_checkpoints: int = 2
    """Newest checkpoints kept in the run folder; 0 keeps every one (e.g. for a learning curve)."""
    eval_episodes: int = 0
    """Held-out worlds the online network drives greedily every `eval_every` steps (offline: updates) and at the
    end, each evaluation a metrics row of kind 'eval' (success, collision, timeout and loop rates, SPL, route):
    the learning curve of a run, and the one sign of learning offline. 0: none."""
    eval_every: int = 5000
    """Steps (offline: updates) between those evaluations."""
    eval_seed: int = 5000
    """Base seed of the evaluation's worlds: not the worlds of training, nor, by default, those of seed 1000 that
    qrkit's final reports use, so that a checkpoint picked on this curve is still tested on unseen worlds."""
    reproducible: bool = False
    """Train with torch's kernels capped at AVX2 (`qrkit.kernels`), so that the same seed gives the same weights
    on any x86-64 CPU with AVX2; other numbers than the default kernels', and a little slower (bench_agent)."""

    def validate(self) -> TrainConfig:
        try:
            self.sim.validate()
        except ConfigError as exc:  # the task's own checks name its fields from the task's top
            raise ConfigError(f"sim.{exc}") from None
        self.agent.validate()
        if self.eval_episodes < 0 or not 0 <= self.eval_seed <= MAX_SEED:
            raise ConfigError(f"eval_episodes, eval_seed: impossible values {self.eval_episodes!r}, "
                              f"{self.eval_seed!r} (a count, and a seed from 0 to {MAX_SEED})")
        for name in ("steps", "checkpoint_every", "log_every", "eval_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}: must be >= 1, got {getattr(self, name)!r}")
        if self.keep_checkpoints < 0:
            raise ConfigError(f"keep_checkpoints: must be >= 0, got {self.keep_checkpoints!r}")
        if self.reproducible and self.agent.precision != "float32":
            raise ConfigError("reproducible: the reproducible mode caps the kernels at AVX2, which has no bfloat16 "
                              "LSTM; train it with agent.precision float32")
        counts = ("steps", "checkpoint_every", "log_every", "keep_checkpoints", "eval_every")
        check_limits(self, dict.fromkeys(counts, (MAX_STEP_COUNT, "a step count whose rows qrkit reads back")))
        for name, most, what in (("checkpoint_every", MAX_CHECKPOINTS, "checkpoints, each with the replay"),
                                 ("log_every", MAX_LOG_ROWS, "metrics rows"),
                                 ("eval_every", MAX_EVALUATIONS if self.eval_episodes else None, "evaluations")):
            if most is not None and self.steps // getattr(self, name) > most:
                raise ConfigError(f"{name}: {getattr(self, name)} makes {self.steps // getattr(self, name)} {what} "
                                  f"over {self.steps} steps (at most {most}); raise it")
        evaluations = self.steps // self.eval_every + 1
        if self.eval_episodes and evaluations * self.eval_episodes * self.sim.episode.max_steps > MAX_EVAL_WORK:
            raise ConfigError(f"eval_episodes: {evaluations} evaluations of {self.eval_episodes} episodes drive up to "
                              f"{evaluations * self.eval_episodes * self.sim.episode.max_steps} env steps (at most "
                              f"{MAX_EVAL_WORK}); evaluate fewer episodes or less often (eval_every)")
        return self


TRAIN_PRESETS: dict[str, dict[str, Any]] = {
    # Table III on the paper's task with the paper's camera + lidar network, read where the paper is silent
    # so that it learns (docs/paper-mapping.md, "The camera + lidar network"): one update every 4 env steps
    # with the target copied every 800 updates, the conv features projected to 64 (Linear -> LayerNorm ->
    # tanh). About 1.5 hours on two torch threads of a 2-core CPU.
    "paper": {"sim": "paper", "train": {"agent": {"train_freq": 4, "target_update": 3200, "camera_projection": 64}}},
    # The first reading of Table III, which does not learn (results/paper/): an update every env step, the
    # target every 800 env steps, the 2304 conv features spliced as they are, and the camera's far plane at
    # 15 m. Kept so that the failure stays reproducible; about 6 hours on two torch threads.
    "paper-literal": {"sim": "paper", "sim_overrides": {"camera": {"far": 15.0}}, "train": {}},
    # The paper's world, reward and Table III, from lidar and goal alone with a small net: trains on a
    # CPU within the hour (docs/paper-mapping.md, "Presets").
    "paper-lidar": {
        "sim": "paper",
        "train": {
            "steps": 435000,
            "checkpoint_every": 43500,
            "keep_checkpoints": 0,
            "agent": {"observation": "lidar", "epsilon_decay_steps": 100000, "lstm_hidden": 32, "hidden": 128},
        },
    },
    # The small world from lidar and goal alone with a small net: learns in minutes on 2 cores.
    "fast": {
        "sim": "small",
        "train": {
            "steps": 30000,
            "checkpoint_every": 5000,
            "agent": {
                "observation": "lidar", "quantiles": 16, "learning_rate": 5e-4, "replay_size": 20000,
                "target_update": 500, "epsilon_decay_steps": 15000, "epsilon_final": 0.05,
                "learning_starts": 1000, "lstm_hidden": 32, "hidden": 128,
            },
        },
    },
}


PRESET_NAMES: tuple[str, ...] = tuple(dict.fromkeys([*SIM_PRESETS, *TRAIN_PRESETS]))
"""One vocabulary for every command's --preset: a task preset where a training run is meant is that task
with Table III's agent as first read (`AgentConfig`'s defaults, `paper-literal`'s agent), and a training
preset where a task is meant is the task it trains on."""


def _check_name(name: str) -> None:
    if name not in PRESET_NAMES:
        raise ConfigError(f"unknown preset {name!r} (choose from: {', '.join(PRESET_NAMES)})")


def train_preset(name: str) -> TrainConfig:
    _check_name(name)
    if name not in TRAIN_PRESETS:
        return TrainConfig(sim=sim_preset(name)).validate()
    spec = copy.deepcopy(TRAIN_PRESETS[name])
    data = spec["train"]
    data["sim"] = sim_preset(spec["sim"]).to_dict()
    for section, values in spec.get("sim_overrides", {}).items():
        data["sim"][section].update(values)
    return TrainConfig.from_dict(data)


def task_preset(name: str) -> SimConfig:
    """The task a preset name means: a task preset, or the task a training preset trains on."""
    _check_name(name)
    return sim_preset(name) if name in SIM_PRESETS else train_preset(name).sim


DEFAULT_PRESET = "paper"
PRESET_HELP = {
    "paper": "the paper's task and Table III, camera + lidar, read so that it learns (hours on a CPU)",
    "paper-literal": "the first reading of Table III, camera + lidar, which does not learn (hours on a CPU)",
    "small": "the small world with Table III's agent as first read (paper-literal's)",
    "paper-lidar": "the paper's task and Table III from lidar + goal with a small net (under an hour on a CPU)",
    "fast": "the small world, lidar + goal, a small net (minutes)",
}
"""What each of `PRESET_NAMES` trains, for --help."""
DEVICES = ("auto", "cpu", "cuda")


def _preset_or_file(preset_name: str | None, path: str | Path | None) -> None:
    if preset_name is not None and path is not None:
        raise ConfigError("give either --preset or --config, not both")


def resolve_task(preset_name: str | None, path: str | Path | None) -> SimConfig:
    """The task of a --preset name or a --config file (at most one of them; neither: `DEFAULT_PRESET`)."""
    from qrkit.config import load_config

    _preset_or_file(preset_name, path)
    return load_config(path) if path is not None else task_preset(preset_name or DEFAULT_PRESET)


def resolve_train_config(preset_name: str | None, path: str | Path | None,
                         overrides: dict[str, Any] | None = None) -> TrainConfig:
    """The training config of a --preset name or a --config file, with `overrides` ("steps",
    "agent.algo", … → value; None leaves the field alone) applied and the result validated."""
    _preset_or_file(preset_name, path)
    config = load_train_config(path) if path is not None else train_preset(preset_name or DEFAULT_PRESET)
    for name, value in (overrides or {}).items():
        if value is not None:
            *parents, leaf = name.split(".")
            target = config
            for parent in parents:
                target = getattr(target, parent)
            if not hasattr(target, leaf):
                raise ConfigError(f"no setting {name!r} to override")
            setattr(target, leaf, value)
    return config.validate()


def resolve_device(device: str, asked_by: str = "--device") -> str:
    """The torch device of `device` (one of `DEVICES`): auto is CUDA when there is one, else the CPU;
    cuda where there is none is an error."""
    import torch

    if device not in DEVICES:
        raise ConfigError(f"{asked_by}: device {device!r}, not one of {', '.join(DEVICES)}")
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"{asked_by}: device cuda, and this machine has no CUDA device")
    return device


def load_train_config(path: str | Path) -> TrainConfig:
    """A YAML or JSON file; keys left out keep `TrainConfig`'s defaults: the paper task with Table III's agent
    as first read (`paper-literal`'s agent; the `paper` preset changes three of its values)."""
    data = read_config_data(path)
    path = Path(path)
    try:
        return TrainConfig.from_dict(data)
    except ConfigError as exc:
        if isinstance(data, dict) and data and data.keys() <= {f.name for f in fields(SimConfig)}:
            raise ConfigError(f"{path}: a task config, not a training config: a training config holds the task "
                              "under sim: (`qrkit config --training` prints one)") from None
        raise ConfigError(f"{path}: {exc}") from None
