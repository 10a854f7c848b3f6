"""The summary section of a scanned MCAP file against what the data section holds.

Where the footer puts it, its one statistics record (message counts per channel and in total,
times, record counts), the chunk, attachment and metadata indexes against those records, and the
summary offsets against the summary. Its CRC is checked by the scan.
"""

from __future__ import annotations

from mcap import records as rec

from qrkit.log.validate.records import RecordScan, opcode_name


def check_summary(scan: RecordScan) -> None:
    footer = scan.footer
    assert footer is not None and scan.data_end is not None
    if footer.summary_start == 0:
        scan.problem("no summary section (no statistics or indexes)")
        return
    if footer.summary_start != scan.data_end:
        scan.problem(f"the footer puts the summary at offset {footer.summary_start}, it starts at {scan.data_end}")
        return
    if not scan.summary_trusted:
        return
    by_type: dict[type, list] = {}
    for _, _, _, record in scan.summary:
        by_type.setdefault(type(record), []).append(record)
    statistics = by_type.get(rec.Statistics, [])
    if len(statistics) != 1:
        scan.problem("the summary has no statistics record" if not statistics else
                     f"the summary has {len(statistics)} statistics records")
    else:
        _check_statistics(scan, statistics[0])
    _check_indexes(scan, by_type)
    _check_summary_offsets(scan)


def _check_statistics(scan: RecordScan, stats: rec.Statistics) -> None:
    counts = {cid: state.count for cid, state in scan.states.items() if state.count}
    found = {
        "schema_count": len(scan.schemas), "channel_count": len(scan.channels),
        "attachment_count": len(scan.attachments), "metadata_count": len(scan.metadata),
        "chunk_count": len(scan.chunks),
    }
    if not scan.damaged:  # with an unreadable chunk, the messages counted here are not all there are
        found |= {"message_count": sum(counts.values()),
                  "message_start_time": scan.min_time or 0, "message_end_time": scan.max_time or 0}
        stated = {cid: n for cid, n in stats.channel_message_counts.items() if n}
        for cid in sorted(set(stated) | set(counts)):
            name = scan.channels[cid].topic if cid in scan.channels else f"channel {cid}"
            if stated.get(cid, 0) != counts.get(cid, 0):
                scan.problem(f"statistics say {stated.get(cid, 0)} messages on {name}, "
                             f"the file holds {counts.get(cid, 0)}")
    for key, value in found.items():
        if getattr(stats, key) != value:
            scan.problem(f"statistics say {key} {getattr(stats, key)}, the file has {value}")


def _check_indexes(scan: RecordScan, by_type: dict[type, list]) -> None:
    expected_chunks = [
        rec.ChunkIndex(
            message_start_time=c.start_ns, message_end_time=c.end_ns, chunk_start_offset=c.offset,
            chunk_length=c.record_length, message_index_offsets=c.index_offsets,
            message_index_length=c.index_end - (c.offset + c.record_length) if c.index_offsets else 0,
            compression=c.compression, compressed_size=c.compressed_size, uncompressed_size=c.uncompressed_size,
        )
        for c in scan.chunks
    ]
    expected_attachments = [
        rec.AttachmentIndex(offset=pos, length=length, log_time=a.log_time, create_time=a.create_time,
                            data_size=len(a.data), name=a.name, media_type=a.media_type)
        for pos, length, a in scan.attachments
    ]
    expected_metadata = [
        rec.MetadataIndex(offset=pos, length=length, name=m.name) for pos, length, m in scan.metadata
    ]
    for cls, expected, what in (
        (rec.ChunkIndex, expected_chunks, "chunk"),
        (rec.AttachmentIndex, expected_attachments, "attachment"),
        (rec.MetadataIndex, expected_metadata, "metadata"),
    ):
        indexes = by_type.get(cls, [])
        if len(indexes) != len(expected):
            scan.problem(f"the summary indexes {len(indexes)} {what} records, the file has {len(expected)}")
            continue
        for index, wanted in zip(indexes, expected):
            if index != wanted:
                fields = [name for name in vars(wanted) if getattr(index, name) != getattr(wanted, name)]
                offset = getattr(wanted, "chunk_start_offset" if what == "chunk" else "offset")
                scan.problem(f"the {what} index for the record at offset {offset} does not match it "
                             f"({', '.join(fields)})")


def _check_summary_offsets(scan: RecordScan) -> None:
    footer = scan.footer
    assert footer is not None  # check_summary runs on a file with a footer
    starts = {pos: (end, opcode) for pos, end, opcode, _ in scan.summary}
    offsets = [(pos, r) for pos, _, _, r in scan.summary if isinstance(r, rec.SummaryOffset)]
    first = offsets[0][0] if offsets else 0
    if footer.summary_offset_start != first:
        scan.problem(f"the footer puts the summary offsets at {footer.summary_offset_start}, they are at {first}")
    for _, offset in offsets:
        pos, group_end = offset.group_start, offset.group_start + offset.group_length
        while pos < group_end and pos in starts and starts[pos][1] == offset.group_opcode:
            pos = starts[pos][0]
        if pos != group_end:
            scan.problem(f"the summary offset for {opcode_name(offset.group_opcode)} records "
                         f"({offset.group_start}+{offset.group_length}) does not match the summary")
