"""Check qrkit episode files and dataset folders: the library behind `qrkit info`.

`inspect_episode` reads one MCAP file record by record (the record classes of the `mcap`
package, a loop of our own so that every record's offset is known) and checks, besides the
per-message decoding, everything that lets a damaged file be told apart from a good one:

* the magic at both ends, the header (profile 'ros2'), and that the file parses record by record
  up to the footer — a truncated file ends inside a record or before the footer;
* every chunk: zstd decompression, its uncompressed size and CRC (a flipped bit in a chunk fails
  one of these), and the records inside it;
* the other checksums the file holds: attachment CRCs, the summary CRC in the footer, and the data
  section CRC when one was written;
* the indexes against what they index: message indexes against their chunk's messages, chunk,
  attachment and metadata indexes against those records, summary offsets against the summary,
  and the statistics (message counts per channel and in total, times, record counts);
* qrkit's own layout: exactly the topics and schemas of its format version (`messages.topic_types`,
  and maybe the optional /qrkit/quantiles) with qrkit's schema text, CDR messages, the 'qrkit' metadata record and
  the world.json attachment, every message decoding with qrkit's decoder, header stamps equal to log
  times, log times non-decreasing per channel, and one message per step on each per-step topic.

Problems are strings that name the file; damaged input never raises. `inspect_dataset` adds the
dataset folder's checks: info.json and episodes.jsonl, each row's file (size, sha256, contents
against the row), stray files in data/ and the totals.

What a lone episode file cannot show: qrkit writes a data-section CRC, so every byte of its files is
under a checksum (the data-section, chunk, attachment and summary CRCs) or is checked as it is read
(the magic at both ends, the data end record that holds the data CRC, the footer's CRC): a flipped
bit anywhere, the metadata record included, is seen by `inspect_episode`. It cannot see a file that
is whole but not the one meant: another good episode in its place, or an edit that rewrote the CRCs;
in a dataset the row (its sha256, episode, seed, steps and outcome) catches those. A file without a
data-section CRC (another writer's, or one rewritten without it) keeps the older blind spot: a
changed value in the metadata record (a version string, a digit of the config or seed) and the rare
flip in zstd data that still decompresses to the same bytes go unseen by `inspect_episode`; there
only the row's sha256 sees them.

The modules: `records` (the record-by-record scan), `chunks` (a chunk and its decompression),
`summary` (the summary section against the data), `content` (qrkit's layout), `episode` (one file),
`dataset` (a folder) and `reports` (what they return).
"""

from qrkit.log.messages import MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING
from qrkit.log.validate.dataset import inspect_dataset, inspect_path
from qrkit.log.validate.episode import inspect_episode
from qrkit.log.validate.records import MAGIC
from qrkit.log.validate.reports import DatasetReport, EpisodeReport, TopicStats

__all__ = [
    "MAGIC", "MESSAGE_ENCODING", "PROFILE", "SCHEMA_ENCODING",
    "DatasetReport", "EpisodeReport", "TopicStats", "inspect_dataset", "inspect_episode", "inspect_path",
]
