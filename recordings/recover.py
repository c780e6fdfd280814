"""Rewrite a truncated or damaged MCAP file into a valid indexed one, keeping every intact chunk.

The source is walked by :func:`harvest.recordings.mcap_scan.scan`; every chunk whose CRC verifies and every
message outside chunks is copied, message by message (same topics, schemas, encodings, log and publish
times, sequence numbers), with every metadata record and attachment, into a new file with zstd chunks,
CRCs and a summary. Source chunk boundaries are kept (one output chunk per source chunk).
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

from mcap.records import Channel, Message, Schema
from mcap.writer import CompressionType, Writer

from harvest.recordings import mcap_scan
from harvest.recordings.mcap_scan import ChunkDamaged, NotMcap, ScanError

__all__ = ["RecoverError", "DroppedRegion", "RecoverReport", "recover", "describe"]

_CHUNK_SIZE = 1 << 62          # never close a chunk on size: recover closes one per source chunk
_LIBRARY = "harvest-recover"
_PARTIAL_SUFFIX = ".partial"


class RecoverError(ScanError):
    """recover() refused: the source and destination are one file."""


@dataclass
class DroppedRegion:
    """Bytes of the source not carried over, and why."""
    offset: int
    length: int
    reason: str


@dataclass
class RecoverReport:
    """What ``recover`` kept and dropped; ``to_dict()`` is its JSON form."""
    src: str
    dst: str
    source_complete: bool
    source_size: int
    messages_kept: int = 0
    chunks_kept: int = 0
    loose_messages_kept: int = 0
    metadata_kept: int = 0
    attachments_kept: int = 0
    chunks_dropped: int = 0
    messages_dropped: int = 0        # messages known lost (in verified chunks, channel unknown)
    dropped: list[DroppedRegion] = field(default_factory=list)
    end: Optional[str] = None        # where an incomplete source ends (mcap_scan.ScanResult.describe_end)

    def to_dict(self) -> dict:
        return asdict(self)


class _Output:
    """The destination writer, with source ids mapped to the writer's own ids on first use."""

    def __init__(self, writer: Writer, schemas: dict[int, Schema], channels: dict[int, Channel]):
        self.writer, self.schemas, self.channels = writer, schemas, channels
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}

    def channel(self, source_id: int) -> Optional[int]:
        """The output channel id for a source channel id (registering it and its schema), None if unknown."""
        if source_id in self.channel_ids:
            return self.channel_ids[source_id]
        channel = self.channels.get(source_id)
        if channel is None:
            return None
        schema_id = 0
        if channel.schema_id:
            schema = self.schemas.get(channel.schema_id)
            if schema is None:
                return None
            if channel.schema_id not in self.schema_ids:
                self.schema_ids[channel.schema_id] = self.writer.register_schema(schema.name, schema.encoding,
                                                                                  schema.data)
            schema_id = self.schema_ids[channel.schema_id]
        self.channel_ids[source_id] = self.writer.register_channel(channel.topic, channel.message_encoding,
                                                                   schema_id, dict(channel.metadata))
        return self.channel_ids[source_id]

    def message(self, message: Message) -> bool:
        """Copy one message; False when its channel (or the channel's schema) is unknown."""
        channel_id = self.channel(message.channel_id)
        if channel_id is None:
            return False
        self.writer.add_message(channel_id, log_time=message.log_time, data=message.data,
                                publish_time=message.publish_time, sequence=message.sequence)
        return True


def _same_file(src: Path, dst: Path) -> bool:
    """Whether ``dst`` names ``src`` (also through links)."""
    if src.resolve() == dst.resolve():
        return True
    try:
        return dst.exists() and os.path.samefile(src, dst)
    except OSError:
        return False


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> RecoverReport:
    """Write the intact content of ``src`` to ``dst`` (atomically: via ``dst.partial``); see the module doc.

    Raises NotMcap when ``src`` is not MCAP at all, RecoverError when ``dst`` is ``src``, OSError from the
    file system."""
    src_path, dst_path = Path(src), Path(dst)
    if _same_file(src_path, dst_path):
        raise RecoverError(f"{dst}: the destination is the source file; write the recovered copy elsewhere")
    if src_path.is_dir():
        raise NotMcap(f"{src}: not an MCAP file: it is a directory")
    result = mcap_scan.scan(src_path)
    report = RecoverReport(src=str(src), dst=str(dst), source_complete=result.complete,
                           source_size=result.size, end=result.describe_end())
    for problem in result.problems:
        report.dropped.append(DroppedRegion(problem.offset, problem.length, problem.reason))
    report.chunks_dropped = sum(1 for c in result.chunks if not c.ok)
    partial = dst_path.with_name(dst_path.name + _PARTIAL_SUFFIX)
    try:
        with open(src_path, "rb") as stream, open(partial, "wb") as out:
            _write(stream, out, result, report)
        os.replace(partial, dst_path)
    finally:
        if partial.exists():
            partial.unlink()
    return report


def _write(stream, out, result: mcap_scan.ScanResult, report: RecoverReport) -> None:
    """Copy metadata, attachments, then chunks and loose messages in file order into ``out``."""
    writer = Writer(out, chunk_size=_CHUNK_SIZE, compression=CompressionType.ZSTD, enable_crcs=True,
                    enable_data_crcs=True)
    header = result.header
    writer.start(profile=header.profile if header else "", library=header.library if header else _LIBRARY)
    for record in result.metadata_records:
        writer.add_metadata(record.name, record.metadata)
        report.metadata_kept += 1
    output = _Output(writer, result.schemas, result.channels)
    for attachment in result.attachments:
        if attachment.crc_ok is not False:
            stream.seek(attachment.offset)
            _copy_attachment(stream, attachment, writer)
            report.attachments_kept += 1
    items = [(c.offset, c) for c in result.valid_chunks] + [(m.offset, m) for m in result.loose_messages]
    for offset, item in sorted(items, key=lambda pair: pair[0]):
        if isinstance(item, mcap_scan.LooseMessage):
            if output.message(mcap_scan.read_loose_message(stream, item)):
                report.loose_messages_kept += 1
                report.messages_kept += 1
            else:
                report.messages_dropped += 1
            continue
        try:
            records = mcap_scan.chunk_records(stream, item)
        except ChunkDamaged as exc:   # the file changed since the scan
            report.dropped.append(DroppedRegion(item.offset, item.length, str(exc)))
            report.chunks_dropped += 1
            continue
        kept = 0
        for _, record in records:
            if isinstance(record, Message):
                if output.message(record):
                    kept += 1
                else:
                    report.messages_dropped += 1
        report.messages_kept += kept
        report.chunks_kept += 1 if kept else 0
        writer.flush()   # one output chunk per source chunk
    writer.finish()


def _copy_attachment(stream, attachment: mcap_scan.AttachmentInfo, writer: Writer) -> None:
    """Re-add the attachment record at ``attachment.offset``."""
    from mcap.records import Attachment
    from mcap.stream_reader import StreamReader

    record = next(StreamReader(stream, skip_magic=True).records)
    if isinstance(record, Attachment):
        writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)


def describe(report: RecoverReport) -> str:
    """The report as lines of text for a terminal."""
    lines = [f"{report.src} -> {report.dst}: kept {report.messages_kept} messages in {report.chunks_kept} chunks"
             + (f" and {report.loose_messages_kept} outside chunks" if report.loose_messages_kept else "")
             + f", {report.metadata_kept} metadata records, {report.attachments_kept} attachments",
             f"source: {report.source_size} bytes, " + ("complete" if report.source_complete else "incomplete")]
    if report.end:
        lines.append(report.end)
    if report.chunks_dropped or report.messages_dropped:
        lines.append(f"dropped {report.chunks_dropped} damaged chunks, {report.messages_dropped} messages "
                     "whose channel is lost")
    for region in report.dropped:
        lines.append(f"  dropped at byte {region.offset} ({region.length} bytes): {region.reason}")
    return "\n".join(lines)
