"""``file_info``: what an MCAP recording holds, as plain JSON values (the `harvest info` command's data).

A complete file is described from its summary (statistics, channels, chunk and metadata indexes: fast);
an incomplete or damaged one from a full tolerant scan (:mod:`harvest.recordings.mcap_scan`).
"""
from __future__ import annotations

import os
from typing import Any, Optional

from mcap.records import Header

from harvest.recordings import mcap_scan
from harvest.recordings.mcap_scan import ScanResult

__all__ = ["file_info"]

NS_PER_S = 1e9


def _summary_only(path: str, buf) -> Optional[ScanResult]:
    """A ScanResult filled from an intact summary with statistics, or None (then the file needs a scan)."""
    footer, _ = mcap_scan.read_tail(buf)
    if footer is None or not footer.summary_start or buf[:len(mcap_scan.MAGIC)] != mcap_scan.MAGIC:
        return None
    result = ScanResult(path=path, size=len(buf), magic_ok=True, complete=True, footer=footer)
    mcap_scan.read_summary(buf, footer, result)
    if result.problems or result.statistics is None:
        return None
    result.attachments = [mcap_scan.AttachmentInfo(a.offset, a.length, a.name, a.media_type, a.log_time,
                                                   a.create_time, a.data_size, None)
                          for a in result.attachment_indexes]
    for index in result.metadata_indexes:
        record = mcap_scan.read_metadata_at(buf, index.offset)
        if record is None:
            result.problems.append(mcap_scan.Problem(index.offset, f"metadata record at byte {index.offset} "
                                                                   "does not parse"))
        else:
            result.metadata_records.append(mcap_scan.MetadataRecord(index.offset, record.name,
                                                                    dict(record.metadata)))
    return result


def _info(result: ScanResult, from_summary: bool) -> dict[str, Any]:
    """The JSON form of a summary-filled or scanned result."""
    if from_summary:
        stats = result.statistics
        counts = dict(stats.channel_message_counts)
        total, chunk_count = stats.message_count, stats.chunk_count
        start, end = (stats.message_start_time, stats.message_end_time) if total else (None, None)
    else:
        counts = result.channel_counts()
        total, chunk_count = result.message_count, len(result.valid_chunks)
        start, end = result.time_range()
    channels = [{"id": cid, "topic": ch.topic,
                 "schema": result.schemas[ch.schema_id].name if ch.schema_id in result.schemas else "",
                 "encoding": ch.message_encoding, "count": int(counts.get(cid, 0))}
                for cid, ch in sorted(result.channels.items())]
    header = result.header
    return {"file": result.path, "size_bytes": result.size, "complete": result.complete,
            "profile": header.profile if header else None, "library": header.library if header else None,
            "start_ns": start, "end_ns": end,
            "duration_s": (end - start) / NS_PER_S if start is not None else 0.0,
            "message_count": int(total), "chunk_count": int(chunk_count),
            "damaged_chunk_count": sum(1 for c in result.chunks if not c.ok),
            "channels": channels, "metadata": result.metadata,
            "attachments": [{"name": a.name, "media_type": a.media_type, "size_bytes": a.data_size,
                             "offset": a.offset} for a in result.attachments],
            "end": result.describe_end(),
            "problems": [{"offset": p.offset, "reason": p.reason, "kind": p.kind, "length": p.length}
                         for p in result.problems]}


def file_info(path: str | os.PathLike, check: bool = False) -> dict[str, Any]:
    """Keys: complete, duration_s, message_count, channels [{topic, schema, count, ...}], metadata
    {name: {k: v}}, start_ns, end_ns (None without messages), chunk_count, size_bytes, problems
    [{offset, reason, ...}] and more. ``check`` scans (and CRC-checks) every chunk even when the summary
    is intact. Raises NotMcap (not MCAP at all) or OSError."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise mcap_scan.NotMcap(f"{path}: not an MCAP file: it is a directory")
    buf = mcap_scan.open_buffer(path)
    try:
        result = None if check else _summary_only(path, buf)
        if result is not None:
            result.header = _header(buf)
            return _info(result, from_summary=True)
        return _info(mcap_scan.scan_buffer(buf, path), from_summary=False)
    finally:
        if not isinstance(buf, bytes):
            buf.close()


def _header(buf) -> Optional[Header]:
    """The Header record right after the magic, or None."""
    for _, _, rec in mcap_scan.records_in(buf, len(mcap_scan.MAGIC), len(buf), []):
        return rec if isinstance(rec, Header) else None
    return None
