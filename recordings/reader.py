"""Read a recorded session back as the exact stage messages, through the same codec registry.

Reading always checks chunk and data CRCs (``validate_crcs=True``; the Python ``mcap`` reader skips them
otherwise), so a damaged file fails loudly instead of replaying garbage.
"""
from __future__ import annotations

import os
from typing import Any, Callable, Iterable, Iterator, Optional

from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema

from harvest.bridge import codec as codec_mod
from harvest.recordings.recorder import SESSION_METADATA_NAME

# Suffix of derived viewer channels; defined here (not imported from foxglove_views) so reading a session
# needs no viewer dependencies.
VIEW_SUFFIX = "/foxglove"

__all__ = ["HarvestDecoderFactory", "ReplayError", "read_messages", "summarise", "session_metadata"]


class ReplayError(ValueError):
    """A recording holds a channel this stack cannot decode (wrong encoding, no schema, unknown schema)."""


class HarvestDecoderFactory(DecoderFactory):
    """mcap DecoderFactory over the codec registry: ``make_reader(f, decoder_factories=[HarvestDecoderFactory()])``."""

    def decoder_for(self, message_encoding: str, schema: Optional[Schema]) -> Optional[Callable[[bytes], Any]]:
        if schema is None:
            return None
        try:
            return codec_mod.codec_for_channel(schema.name, message_encoding, schema.encoding).decode
        except codec_mod.UnknownSchema:
            return None


def read_messages(path: str | os.PathLike, topics: Iterable[str] | str | None = None
                  ) -> Iterator[tuple[str, int, Any]]:
    """Yield (key, log_time_ns, message) in log-time order, decoded and validated by the codec.

    Viewer channels (``.../foxglove``) are skipped; channels of the pre-1.0 JSON codec are decoded by it.
    Raises ReplayError for a channel the registry cannot decode, CodecError/InvalidMessage for a bad message,
    and mcap's CRC errors for a damaged file.
    """
    with open(path, "rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            if channel.topic.endswith(VIEW_SUFFIX) and channel.message_encoding == "protobuf":
                continue  # a derived viewer channel (recordings.foxglove_views), not a stage message
            if schema is None:
                raise ReplayError(f"{path}: channel {channel.topic} has no schema")
            try:
                codec = codec_mod.codec_for_channel(schema.name, channel.message_encoding, schema.encoding)
            except codec_mod.UnknownSchema as exc:
                raise ReplayError(f"{path}: channel {channel.topic}: {exc}") from None
            yield channel.topic, message.log_time, codec.decode(message.data)


def summarise(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Channel topic -> {"schema": schema name, "count": messages}, from the summary section when present."""
    with open(path, "rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        if summary is not None and summary.statistics is not None:
            counts = summary.statistics.channel_message_counts
            return {ch.topic: {"schema": summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else "",
                               "count": int(counts.get(ch_id, 0))}
                    for ch_id, ch in sorted(summary.channels.items())}
        out: dict[str, dict[str, Any]] = {}
        for schema, channel, _ in reader.iter_messages(log_time_order=False):
            entry = out.setdefault(channel.topic, {"schema": schema.name if schema else "", "count": 0})
            entry["count"] += 1
        return out


def session_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The ``harvest.session`` metadata record (robot, seed, command line, ...); {} if absent."""
    with open(path, "rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        for record in reader.iter_metadata():
            if record.name == SESSION_METADATA_NAME:
                return dict(record.metadata)
    return {}
