"""Evaluation: policies on the same seeded worlds, the paper's path metrics, paired comparisons."""

from qrkit.eval.metrics import EpisodeResult, rounds_within, summarize
from qrkit.eval.rollout import PolicyEvaluation, evaluate, run_episode

__all__ = ["EpisodeResult", "PolicyEvaluation", "evaluate", "rounds_within", "run_episode", "summarize"]
