"""What `qrkit info` reports: per topic, per episode file and per dataset folder, as JSON-ready dicts."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from qrkit.sim import OUTCOMES


@dataclass
class TopicStats:
    type: str
    """Schema name, e.g. 'sensor_msgs/msg/Image' ('' for a channel without a schema)."""
    message_encoding: str
    count: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.type, "message_encoding": self.message_encoding, "count": self.count}


@dataclass
class EpisodeReport:
    """What one episode file holds, and what is wrong with it."""

    path: Path
    size: int | None = None
    """File size in bytes; None when the file cannot be read."""
    profile: str | None = None
    library: str | None = None
    message_count: int = 0
    chunk_count: int = 0
    topics: dict[str, TopicStats] = field(default_factory=dict)
    start_ns: int | None = None
    """Smallest and largest message log time (sim time), None without messages."""
    end_ns: int | None = None
    metadata: dict[str, str] = field(default_factory=dict)
    """The 'qrkit' metadata record: format_version, config (JSON), episode, episode_seed, versions."""
    episode: int | None = None
    episode_seed: int | None = None
    steps: int | None = None
    """Last step number on /qrkit/step: the number of actions taken."""
    outcome: str | None = None
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "ok": self.ok,
            "size": self.size,
            "profile": self.profile,
            "library": self.library,
            "message_count": self.message_count,
            "chunk_count": self.chunk_count,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "episode": self.episode,
            "episode_seed": self.episode_seed,
            "steps": self.steps,
            "outcome": self.outcome,
            "topics": {topic: stats.to_dict() for topic, stats in self.topics.items()},
            "metadata": {key: value for key, value in self.metadata.items() if key != "config"},
            "problems": list(self.problems),
        }


@dataclass
class DatasetReport:
    """A dataset folder's totals (from its rows), its episodes, and every problem found.

    `problems` holds all of them: the folder's own and, in row order, each episode's (which its
    `EpisodeReport` lists too).
    """

    root: Path
    info: dict[str, Any] | None = None
    """meta/info.json as read, None when it is missing or unreadable."""
    episodes: int = 0
    steps: int = 0
    outcomes: dict[str, int] = field(default_factory=lambda: dict.fromkeys(OUTCOMES, 0))
    success_rate: float | None = None
    bytes: int = 0
    topics: dict[str, TopicStats] = field(default_factory=dict)
    """Summed over the episode files that could be read."""
    episode_reports: list[EpisodeReport] = field(default_factory=list)
    """One per well-formed row, in row order; a missing file's has only its problem."""
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """What is worth knowing but leaves the dataset valid: episodes a stopped recording lost (resuming
    records them), files in data/ that are not the dataset's (left alone)."""

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        return {
            "root": str(self.root),
            "ok": self.ok,
            "episodes": self.episodes,
            "steps": self.steps,
            "outcomes": dict(self.outcomes),
            "success_rate": self.success_rate,
            "bytes": self.bytes,
            "topics": {topic: stats.to_dict() for topic, stats in self.topics.items()},
            "info": self.info,
            "episode_reports": [report.to_dict() for report in self.episode_reports],
            "problems": list(self.problems),
            "notes": list(self.notes),
        }
