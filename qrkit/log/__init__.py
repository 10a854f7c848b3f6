"""Episodes as ROS 2 MCAP logs: CDR messages, the episode writer and reader, dataset folders."""

from qrkit.log.dataset import Dataset, DatasetError, open_dataset
from qrkit.log.reader import TRANSITION_TOPICS, EpisodeLog, LogError, Transitions, read_episode
from qrkit.log.writer import EpisodeWriter

__all__ = ["TRANSITION_TOPICS", "Dataset", "DatasetError", "EpisodeLog", "EpisodeWriter", "LogError", "Transitions",
           "open_dataset", "read_episode"]
