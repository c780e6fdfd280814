"""MCAP session recorder: every boundary message, one channel per key, one schema per message type.

Messages are encoded by :mod:`harvest.bridge.codec` (the bytes Zenoh carries), so standard MCAP tools and
Foxglove see protobuf messages with their descriptor sets as schemas, and :mod:`harvest.recordings.reader` decodes them back into the exact dataclasses.
Chunks are zstd-compressed with CRCs; Zenoh callbacks arrive on other threads, so writes are locked.
"""
from __future__ import annotations

import collections
import importlib.metadata
import logging
import os
import shlex
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from harvest.bridge import codec as codec_mod
from harvest.bridge.keys import TopicTypeError, UnknownKey, channel_type

__all__ = ["McapRecorder", "RecorderClosed", "SESSION_METADATA_NAME", "PROFILE"]

log = logging.getLogger(__name__)

SESSION_METADATA_NAME = "harvest.session"
PROFILE = ""  # no well-known MCAP profile fits JSON messages; "" is the spec's "none"
_LIBRARY = "harvest-recordings"
_SEEN_IDS_KEPT = 4096


def _version() -> str:
    """The installed harvest-stack version ("" when run from a tree that is not installed)."""
    try:
        return importlib.metadata.version("harvest-stack")
    except importlib.metadata.PackageNotFoundError:
        return ""


class RecorderClosed(RuntimeError):
    """write() after close(): the file is finished and can take no more messages."""


class McapRecorder:
    """Write one session to an MCAP file; use as ``with McapRecorder(path, robot="r1", seed=3) as rec:``.

    ``write(key, msg)`` encodes with the codec registry, registers the type's schema and the key's channel
    on first use, and refuses (TopicTypeError) a second message type on a key. Session metadata (robot,
    seed, command line, start time, harvest version and any ``extra`` strings) goes into one MCAP metadata record named
    ``harvest.session``. ``close()`` (run by the context manager even when the body raises) writes the
    summary, so everything recorded before an exception stays readable with CRC checks.
    """

    def __init__(self, path: str | os.PathLike, *, robot: str = "r1", seed: int | None = None,
                 command_line: Sequence[str] | None = None, extra: Mapping[str, str] | None = None,
                 chunk_size: int = 1 << 20,
                 views: Callable[[str, Any], Iterable[tuple[str, Any]]] | None = None):
        self.path = Path(path)
        # views(key, msg) -> [(topic, protobuf message)]: derived channels for viewers (recordings.foxglove_views).
        self._views = views
        self._view_channels: dict[str, int] = {}
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}               # schema name -> MCAP schema id
        self._channels: dict[str, tuple[int, str]] = {}  # key -> (channel id, schema name)
        self._sequence: dict[str, int] = {}
        self._seen_ids: collections.OrderedDict[str, None] = collections.OrderedDict()
        self._count = 0
        self._closed = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                                  enable_crcs=True, enable_data_crcs=True)
            self._writer.start(profile=PROFILE, library=_LIBRARY)
            argv = sys.argv if command_line is None else command_line
            metadata = {"robot": str(robot), "seed": "" if seed is None else str(int(seed)),
                        "command_line": shlex.join(str(a) for a in argv),
                        "start_time_ns": str(time.time_ns()), "harvest_version": _version()}
            for k, v in (extra or {}).items():
                metadata[str(k)] = str(v)
            self._writer.add_metadata(SESSION_METADATA_NAME, metadata)
        except BaseException:
            self._file.close()
            raise
        log.info("recording to %s", self.path)

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        return self._count

    def channels(self) -> dict[str, str]:
        """Key -> schema name of every channel so far."""
        with self._lock:
            return {k: schema for k, (_, schema) in self._channels.items()}

    def write(self, key: str, msg: Any, log_time_ns: int | None = None) -> None:
        """Encode ``msg`` and record it on channel ``key`` (at ``log_time_ns``, default now).

        Raises TopicTypeError if ``key`` already carries (or, as a stack key, must carry) another type,
        UnknownSchema if ``msg`` is not a registered message type, RecorderClosed after close().
        """
        codec = codec_mod.codec_for(type(msg))
        data = codec.encode(msg)  # outside the lock: encoding a frame costs milliseconds
        header = getattr(msg, "header", None)
        publish_time_ns = getattr(header, "stamp_ns", None)
        self.write_encoded(key, codec.schema_name, data, log_time_ns=log_time_ns,
                           publish_time_ns=publish_time_ns, msg=msg)

    def write_encoded(self, key: str, schema_name: str, data: bytes, *, log_time_ns: int | None = None,
                      publish_time_ns: int | None = None, message_id: str | None = None,
                      msg: Any = None) -> bool:
        """Record bytes already encoded by the codec for ``schema_name`` (what a Bus sent or received).

        ``message_id`` (unique per sent message) makes recording idempotent: a message that a Bus sent
        and another Bus on the same recorder received is written once. Returns whether it was written.
        """
        codec = codec_mod.codec_for(schema_name)
        log_time = time.time_ns() if log_time_ns is None else int(log_time_ns)
        publish_time = log_time if publish_time_ns is None else int(publish_time_ns)
        with self._lock:
            if self._closed:
                raise RecorderClosed(f"{self.path}: recorder is closed, cannot record on {key}")
            channel = self._channels.get(key)
            if channel is None:
                channel = self._register_channel(key, codec)
            elif channel[1] != codec.schema_name:
                raise TopicTypeError(key, channel[1], codec.schema_name)
            if message_id is not None:
                if message_id in self._seen_ids:
                    return False
                self._seen_ids[message_id] = None
                if len(self._seen_ids) > _SEEN_IDS_KEPT:
                    self._seen_ids.popitem(last=False)
            sequence = self._sequence[key] = self._sequence[key] + 1
            self._writer.add_message(channel[0], log_time=log_time, data=bytes(data),
                                     publish_time=publish_time, sequence=sequence & 0xFFFFFFFF)
            self._count += 1
        if self._views is not None and msg is not None:
            self._write_views(key, msg, log_time, publish_time)
        return True

    def _write_views(self, key: str, msg: Any, log_time: int, publish_time: int) -> None:
        """Derived viewer channels (protobuf); a failing view is logged, never loses the canonical message."""
        try:
            views = list(self._views(key, msg))
        except Exception:
            log.exception("view of %s failed; the canonical message is recorded", key)
            return
        for topic, proto in views:
            data = proto.SerializeToString()
            with self._lock:
                if self._closed:
                    return
                channel_id = self._view_channels.get(topic)
                if channel_id is None:
                    channel_id = self._register_view_channel(topic, proto)
                self._writer.add_message(channel_id, log_time=log_time, data=data, publish_time=publish_time)

    def _register_view_channel(self, topic: str, proto: Any) -> int:
        name = proto.DESCRIPTOR.full_name
        schema_id = self._schemas.get(name)
        if schema_id is None:
            fds = build_file_descriptor_set(type(proto))
            schema_id = self._writer.register_schema(name=name, encoding="protobuf", data=fds.SerializeToString())
            self._schemas[name] = schema_id
        channel_id = self._writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema_id)
        self._view_channels[topic] = channel_id
        return channel_id

    def _register_channel(self, key: str, codec: codec_mod.Codec) -> tuple[int, str]:
        try:  # a stack key must carry its one type, even as the channel's first message
            expected = channel_type(key)
        except UnknownKey:
            expected = None
        if expected is not None and expected is not codec.type:
            raise TopicTypeError(key, codec_mod.schema_name_for(expected), codec.schema_name)
        schema_id = self._schemas.get(codec.schema_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(name=codec.schema_name, encoding=codec.schema_encoding,
                                                     data=codec.schema_data)
            self._schemas[codec.schema_name] = schema_id
        channel_id = self._writer.register_channel(topic=key, message_encoding=codec.message_encoding,
                                                   schema_id=schema_id)
        self._channels[key] = (channel_id, codec.schema_name)
        self._sequence[key] = 0
        log.debug("recording channel %s as %s", key, codec.schema_name)
        return self._channels[key]

    def close(self) -> None:
        """Finish the file (summary, statistics, footer); idempotent. The file is closed even if finishing fails."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()
        log.info("recorded %d messages on %d channels to %s", self._count, len(self._channels), self.path)
