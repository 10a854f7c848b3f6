"""Evaluation: policies on the same seeded worlds, the paper's path metrics, paired comparisons."""

from qrkit.eval.evaluation import PolicyEvaluation, evaluate
from qrkit.eval.metrics import summarize
from qrkit.rollout.episodes import run_episode
from qrkit.rollout.metrics import EpisodeResult, rounds_within

__all__ = ["EpisodeResult", "PolicyEvaluation", "evaluate", "rounds_within", "run_episode", "summarize"]
