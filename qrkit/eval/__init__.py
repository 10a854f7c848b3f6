"""Evaluation: run policies on seeded worlds and summarise outcomes and path lengths."""

from qrkit.eval.rollout import EpisodeResult, evaluate, run_episode, summarize

__all__ = ["EpisodeResult", "evaluate", "run_episode", "summarize"]
