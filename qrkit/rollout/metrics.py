"""The paper's path metrics per episode, and the rounds a policy drives within a step budget.

Reference length ℓ: an episode succeeds once the robot is within `reward.goal_distance` of the goal
centre, so the shortest drive is ℓ = max(straight line − goal_distance, 0). The obstacle-avoidance
path is path − ℓ (0 for a straight drive), SPL is S · ℓ / max(path, ℓ), and the pace is path / steps, the
metres a step drives (rounds in a budget ≈ budget · pace / route: a shorter route and a faster pace are its two
parts). `qrkit.eval.metrics` aggregates them; docs/eval-report.md defines every field.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_STEP_BUDGET = 10**8
"""The largest rounds budget: the rounds run drives that many env steps (10^8 take weeks on a CPU)."""
LOOP_STEPS = 20
"""A timeout is a loop when its last LOOP_STEPS actions were one action and the robot's position moved less
than LOOP_RADIUS over them: standing still, or turning in place, in a static world, where the observation
then repeats (exactly, or with the turn's period) and a greedy policy repeats its action to the end."""
LOOP_RADIUS = 0.01


def is_loop(outcome: str, actions: list[int], path: np.ndarray) -> bool:
    """Whether a timeout ended in a loop (`LOOP_STEPS`); `path` holds the poses (steps + 1, 3)."""
    if outcome != "timeout" or len(actions) < LOOP_STEPS:
        return False
    tail = path[-LOOP_STEPS - 1:, :2]  # the positions before and after each of the last actions
    return len(set(actions[-LOOP_STEPS:])) == 1 and bool(np.linalg.norm(tail - tail[-1], axis=1).max() < LOOP_RADIUS)


def shortest_path_length(straight_line_distance: float, goal_distance: float) -> float:
    return max(straight_line_distance - goal_distance, 0.0)


def avoidance_path(path_length: float, shortest: float) -> float:
    """The paper's obstacle-avoidance path: metres driven beyond the shortest drive."""
    return path_length - shortest


def pace(path_length: float, steps: int) -> float:
    """Metres driven per step (0 for an episode of no step, which a reset on the goal would give)."""
    return path_length / steps if steps > 0 else 0.0


def spl(success: bool, path_length: float, shortest: float) -> float:
    """Success weighted by path length (Anderson et al. 2018)."""
    if not success:
        return 0.0
    longest = max(path_length, shortest)
    return 1.0 if longest == 0 else shortest / longest


@dataclass(frozen=True)
class EpisodeResult:
    episode: int
    seed: int
    outcome: str
    steps: int
    episode_return: float
    path_length: float
    straight_line_distance: float
    shortest_path_length: float
    path: np.ndarray
    """Poses (x, y, yaw) after reset and after each step, (steps + 1, 3)."""
    loop: bool = False
    """A timeout that ended in a loop (`is_loop`)."""

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    @property
    def avoidance_path(self) -> float:
        return avoidance_path(self.path_length, self.shortest_path_length)

    @property
    def spl(self) -> float:
        return spl(self.success, self.path_length, self.shortest_path_length)

    @property
    def pace(self) -> float:
        return pace(self.path_length, self.steps)

    def to_dict(self) -> dict:
        return {
            "episode": self.episode, "seed": self.seed, "outcome": self.outcome, "success": self.success,
            "steps": self.steps, "return": self.episode_return, "path_length": self.path_length,
            "straight_line_distance": self.straight_line_distance,
            "shortest_path_length": self.shortest_path_length, "avoidance_path": self.avoidance_path,
            "spl": self.spl, "loop": self.loop, "path": np.round(self.path, 4).tolist(),
        }


@dataclass(frozen=True)
class Rounds:
    """The paper's rounds metric for one policy (`rounds_within`)."""

    step_budget: int
    rounds: int
    """Rounds (episodes 0, 1, …, driven back to back) that end within the budget."""
    goals: int
    collisions: int
    timeouts: int
    steps: int
    """The steps those rounds took."""

    def check(self) -> None:
        """Raise ValueError for counts no rounds run gives (for rounds read back from a stranger's report)."""
        counts = {"rounds": self.rounds, "goals": self.goals, "collisions": self.collisions,
                  "timeouts": self.timeouts, "steps": self.steps}
        for name, count in counts.items():
            if count < 0:
                raise ValueError(f"rounds.{name} {count} is negative")
        if self.step_budget < 1 or self.steps > self.step_budget:
            raise ValueError(f"rounds.steps {self.steps} are not within a step budget of {self.step_budget}")
        if self.goals + self.collisions + self.timeouts != self.rounds:
            raise ValueError(f"rounds: {self.goals} goals, {self.collisions} collisions and {self.timeouts} timeouts "
                             f"are not {self.rounds} rounds")


def rounds_within(results: list[EpisodeResult], step_budget: int) -> Rounds:
    """The paper's rounds metric: rounds (episodes 0, 1, …, driven back to back) that end within
    `step_budget` steps, and how they ended. `results` must reach the budget."""
    if sum(r.steps for r in results) < step_budget:
        raise ValueError(f"{len(results)} episodes cover fewer than {step_budget} steps")
    counted, used = [], 0
    for result in results:
        if used + result.steps > step_budget:
            break
        counted.append(result.outcome)
        used += result.steps
    return Rounds(step_budget, len(counted), counted.count("success"), counted.count("collision"),
                  counted.count("timeout"), used)
