"""Episodes as ROS 2 MCAP logs: CDR messages, the episode writer and reader, dataset folders."""

from qrkit.log.reader import TRANSITION_TOPICS, EpisodeLog, LogError, Transitions, read_episode
from qrkit.log.writer import EpisodeWriter

__all__ = ["TRANSITION_TOPICS", "EpisodeLog", "EpisodeWriter", "LogError", "Transitions", "read_episode"]
