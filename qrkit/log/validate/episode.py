"""One episode file: the record scan, then the summary and layout checks, into an `EpisodeReport`."""

from __future__ import annotations

from pathlib import Path

from qrkit.errors import QrkitError
from qrkit.files import read_regular
from qrkit.log.reader import MAX_EPISODE_BYTES
from qrkit.log.validate.content import ContentCheck, decodable
from qrkit.log.validate.records import RecordScan
from qrkit.log.validate.reports import EpisodeReport, TopicStats
from qrkit.log.validate.summary import check_summary


def inspect_episode(path: str | Path) -> EpisodeReport:
    path = Path(path)
    try:
        data = read_regular(path, limit=MAX_EPISODE_BYTES)
    except QrkitError as exc:
        return EpisodeReport(path=path, problems=[str(exc)])
    return inspect_bytes(path, data)


def inspect_bytes(path: Path, data: bytes) -> EpisodeReport:
    """The report on `data`, the contents of the file at `path` (which problems name)."""
    report = EpisodeReport(path=path, size=len(data))
    scan = RecordScan(data, decodable)
    if scan.run():
        content = ContentCheck(scan, report)
        content.check_channels()
        content.check_metadata()
        content.check_attachments()
        content.decode_messages()
        if not scan.fatal:
            check_summary(scan)
            content.check_contents()
    _fill_report(report, scan)
    report.problems.extend(f"{path}: {text}" for text in scan.problems + scan.tally.lines())
    return report


def _fill_report(report: EpisodeReport, scan: RecordScan) -> None:
    if scan.header is not None:
        report.profile, report.library = scan.header.profile, scan.header.library
    report.chunk_count = len(scan.chunks)
    report.start_ns, report.end_ns = scan.min_time, scan.max_time
    for channel_id, channel in sorted(scan.channels.items()):
        schema = scan.schemas.get(channel.schema_id)
        stats = report.topics.setdefault(
            channel.topic, TopicStats(schema.name if schema else "", channel.message_encoding)
        )
        stats.count += scan.states[channel_id].count
    report.message_count = sum(state.count for state in scan.states.values())
