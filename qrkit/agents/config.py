"""The agent's configuration: algorithm switches and Table III's hyper-parameters."""

from __future__ import annotations

from dataclasses import dataclass

from qrkit.config import check_limits, check_numbers
from qrkit.errors import ConfigError
from qrkit.typed import shown

# Each algorithm is a combination of three switches (PER is a fourth, independent one).
ALGORITHMS: dict[str, dict[str, bool]] = {
    "dqn": {"distributional": False, "double": False, "dueling": False},
    "double-dqn": {"distributional": False, "double": True, "dueling": False},
    "dueling-dqn": {"distributional": False, "double": False, "dueling": True},
    "d3qn": {"distributional": False, "double": True, "dueling": True},  # the paper's comparison
    "qr-dqn": {"distributional": True, "double": False, "dueling": False},
    "qr-d3qn": {"distributional": True, "double": True, "dueling": True},  # the paper's method
}
OBSERVATIONS = ("camera+lidar", "camera", "lidar")
PRECISIONS = ("float32", "bfloat16")
OBJECTIVES = ("td", "cql", "bc")
"""What an update minimises: the algorithm's TD loss (QR's quantile Huber loss, or the Huber TD loss), the TD loss
plus `cql_alpha` times CQL(H)'s regulariser (Kumar et al. 2020), or behaviour cloning's cross-entropy on the logged
actions alone (`losses.logged_action_cross_entropy`). The last two are for learning from logs (`train --offline`)."""


@dataclass
class AgentConfig:
    algo: str = "qr-d3qn"
    """One of ALGORITHMS."""
    per: bool = True
    """Prioritized experience replay (eq. 9)."""
    observation: str = "camera+lidar"
    """What the network sees besides the goal state: 'camera+lidar' (paper), or one sensor alone,
    'camera' or 'lidar' (ablations; 'lidar' is the fast preset's)."""
    quantiles: int = 30
    """Quantiles of the return distribution (Table III: 30); non-distributional algorithms use 1."""
    gamma: float = 0.99
    """Discount (Table III)."""
    learning_rate: float = 1e-4
    """Adam step size (Table III)."""
    adam_eps: float = 1e-8
    """Adam's ε, the floor of its step's denominator (torch's default; sb3-contrib's QRDQN uses 0.01 / batch_size,
    which damps the steps of parameters whose gradients are rare and small). The paper does not say."""
    batch_size: int = 32
    """Transitions per update (Table III)."""
    replay_size: int = 40000
    """Replay capacity in transitions (Table III: experience pool 40000)."""
    target_update: int = 800
    """Steps between target-network copies (Table III)."""
    epsilon_start: float = 1.0
    """Exploration rate at step 0."""
    epsilon_final: float = 0.1
    """Exploration rate after the decay (Table III: 0.1)."""
    epsilon_decay_steps: int = 200000
    """Steps of linear decay from epsilon_start to epsilon_final (the paper does not say)."""
    learning_starts: int = 1000
    """Steps of pure exploration before the first update."""
    train_freq: int = 1
    """Env steps per gradient update."""
    per_alpha: float = 0.6
    """Priority exponent."""
    per_beta_start: float = 0.4
    """Importance-sampling exponent at step 0, annealed linearly to 1 over training. Eq. 9 writes the
    exponent as 0.4 + 0.6/N (N the number of training steps), which would stay at 0.4; qrkit reads it
    as Schaul et al.'s annealed beta, 0.4 at the start and 1 at the end (docs/paper-mapping.md)."""
    per_eps: float = 1e-6
    """Added to every priority so no transition is never sampled again."""
    kappa: float = 1.0
    """Huber threshold (eq. 8)."""
    objective: str = "td"
    """One of OBJECTIVES: 'td' (the paper's), 'cql' or 'bc' (offline). Under PER a transition's priority is its
    whole loss, the TD loss and α times the cross-entropy for 'cql', the cross-entropy for 'bc': logged actions
    that the network finds unlikely are drawn more often (`per: false` samples uniformly)."""
    cql_alpha: float = 0.5
    """CQL's weight α on its regulariser beside the TD loss (objective 'cql'). Kumar et al. use 1.0 with 10 % of an
    Atari replay and 4.0 with 1 %, d3rlpy's DiscreteCQL defaults to 1.0. On the small task from the scripted
    driver's logs 0.5 reached 93.8 % over 3 seeds, 1.0 86.8 % and 4.0 78 % (docs/results.md, "Learning from logs"):
    qrkit's QR loss sums over the quantiles, so the same α weighs less beside it than beside a scalar TD loss, and
    still 1.0 copies too much of the driver's turning in place."""
    max_grad_norm: float = 10.0
    """Gradient clipping by global norm."""
    conv_channels: tuple[int, int, int] = (32, 64, 64)
    camera_projection: int = 0
    """0 splices the flattened conv output unnormalised (the paper's Fig. 4 as drawn); P > 0 first projects it
    to P features through Linear → LayerNorm → tanh (`networks.CameraExtractor`)."""
    lstm_hidden: int = 64
    hidden: int = 256
    scan_chunk: int = 10
    """The scan enters the LSTM as beams/scan_chunk steps of scan_chunk beams."""
    precision: str = "float32"
    """'bfloat16' runs convolutions and matrix products in bfloat16 (torch autocast; weights, optimizer
    and loss stay float32): the training loop about 1.1x faster on CPUs with AMX or AVX512-BF16
    (bench/bench_agent.py), faster still on recent GPUs, slower where the CPU has neither, and not the
    same numbers as float32."""

    @property
    def switches(self) -> dict[str, bool]:
        return ALGORITHMS[self.algo]

    @property
    def sensors(self) -> tuple[str, ...]:
        """What the network reads, one extractor each (`networks.EXTRACTORS`), their features spliced in
        this order: the sensors `observation` names, then the goal state."""
        return (*self.observation.split("+"), "goal")

    @property
    def effective_quantiles(self) -> int:
        return self.quantiles if self.switches["distributional"] else 1

    def validate(self) -> AgentConfig:
        if self.algo not in ALGORITHMS:
            raise ConfigError(f"agent.algo: unknown algorithm {shown(self.algo)} "
                              f"(choose from: {', '.join(ALGORITHMS)})")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"agent.precision: must be one of {', '.join(PRECISIONS)}, got {shown(self.precision)}")
        if self.objective not in OBJECTIVES:
            raise ConfigError(f"agent.objective: must be one of {', '.join(OBJECTIVES)}, got {shown(self.objective)}")
        if self.observation not in OBSERVATIONS:
            raise ConfigError(f"agent.observation: must be one of {', '.join(OBSERVATIONS)}, "
                              f"got {shown(self.observation)}")
        checks = [
            ("agent.quantiles", self.quantiles >= 1),
            ("agent.gamma", 0 <= self.gamma <= 1),
            ("agent.learning_rate", self.learning_rate > 0),
            ("agent.adam_eps", self.adam_eps > 0),
            ("agent.camera_projection", self.camera_projection >= 0),
            ("agent.batch_size", self.batch_size >= 1),
            ("agent.replay_size", self.replay_size >= self.batch_size),
            ("agent.target_update", self.target_update >= 1),
            ("agent.epsilon_final", 0 <= self.epsilon_final <= self.epsilon_start <= 1),
            ("agent.epsilon_decay_steps", self.epsilon_decay_steps >= 1),
            ("agent.learning_starts", self.learning_starts >= self.batch_size),
            ("agent.train_freq", self.train_freq >= 1),
            ("agent.per_alpha", self.per_alpha >= 0),
            ("agent.per_beta_start", 0 <= self.per_beta_start <= 1),
            ("agent.per_eps", self.per_eps > 0),
            ("agent.kappa", self.kappa > 0),
            ("agent.cql_alpha", self.cql_alpha >= 0),
            ("agent.max_grad_norm", self.max_grad_norm > 0),
            ("agent.scan_chunk", self.scan_chunk >= 1),
        ]
        for name, ok in checks:
            if not ok:
                raise ConfigError(f"{name}: impossible value {shown(getattr(self, name.split('.')[1]))}")
        check_limits(self, AGENT_LIMITS, prefix="agent.")
        check_numbers(self, prefix="agent.")
        return self


# Upper bounds on what is allocated up front, each with its reason (see qrkit.config.SIM_LIMITS).
AGENT_LIMITS: dict[str, tuple[float, str]] = {
    "quantiles": (1024, "the head has actions × quantiles outputs"),
    "batch_size": (65536, "each update holds a batch of observations"),
    "replay_size": (10_000_000, "the replay buffer is allocated up front"),
    "hidden": (16384, "a dense layer is hidden² weights"),
    "lstm_hidden": (16384, "an LSTM layer is 4 × lstm_hidden² weights"),
    "conv_channels": (4096, "a convolution is channels² × kernel weights"),
    "camera_projection": (16384, "the projection is conv features × camera_projection weights"),
    "scan_chunk": (10000, "no lidar has more beams"),
    "target_update": (10**10, "a step count"),
    "epsilon_decay_steps": (10**10, "a step count"),
    "learning_starts": (10**10, "a step count"),
    "train_freq": (10**10, "a step count"),
}
