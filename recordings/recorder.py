"""MCAP session recorder: every boundary message, one channel per key, one schema per message type.

Messages are encoded by :mod:`harvest.bridge.codec` (the bytes Zenoh carries), so standard MCAP tools and
Foxglove see protobuf messages with their descriptor sets as schemas, and :mod:`harvest.recordings.reader`
decodes them back into the exact dataclasses. Chunks are zstd-compressed with CRCs.

Crash safety (issue #12). Callers (Zenoh callbacks, the controllers' publisher thread, the pipeline) only
check the key's type and append to a bounded queue; one writer thread owns the mcap Writer and the file,
so a slow, full or broken disk never delays a caller: a full queue drops the message and counts it. A chunk
closes when its oldest message is ``chunk_duration_s`` old or at ``chunk_size``, whichever comes first, and
the file is flushed after every chunk, so a SIGKILL loses at most the open chunk and the queue (under 1 s).
The chunk is closed with mcap's public ``Writer.flush()`` (mcap 1.6: "finishes the chunk in progress ...
and flushes the stream"), checked at import; no private Writer state is touched. Any OSError (ENOSPC, EIO)
or an unwritable path makes the recorder *degraded*: logged once, reported to status listeners, and from
then on every message is dropped and counted, nothing raised into a caller.
"""
from __future__ import annotations

import collections
import dataclasses
import enum
import importlib.metadata
import json
import logging
import os
import queue
import shlex
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from mcap.records import Chunk, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from harvest.bridge import codec as codec_mod
from harvest.bridge.keys import TopicTypeError, UnknownKey, channel_type

__all__ = ["McapRecorder", "RecorderClosed", "RecordingStatus", "SESSION_METADATA_NAME", "CONFIG_METADATA_NAME",
           "PROFILE", "RECORDING", "DEGRADED", "CLOSED", "DEFAULT_CHUNK_DURATION_S", "DEFAULT_MAX_QUEUED_MESSAGES",
           "DEFAULT_MAX_QUEUED_BYTES", "session_config"]

log = logging.getLogger(__name__)

if not callable(getattr(Writer, "flush", None)):   # the one Writer call beyond start/add/finish we rely on
    raise ImportError("harvest.recordings.recorder closes MCAP chunks by time with mcap's Writer.flush(), which "
                      f"the installed mcap {importlib.metadata.version('mcap')} lacks; install mcap>=1.6,<1.7")

SESSION_METADATA_NAME = "harvest.session"
#: Metadata record of the session's configuration: section name -> JSON of a config dataclass.
CONFIG_METADATA_NAME = "harvest.config"
PROFILE = ""  # no well-known MCAP profile fits our protobuf messages; "" is the spec's "none"
_LIBRARY = "harvest-recordings"
_SEEN_IDS_KEPT = 4096

RECORDING, DEGRADED, CLOSED = "recording", "degraded", "closed"   # the states of core.types.RecorderStatus

#: A chunk closes when its oldest message is this old: with the queue's latency it stays under the issue's
#: 1 s of loss on SIGKILL, and at 100 Hz a chunk still holds ~50 messages per stream (compresses well).
DEFAULT_CHUNK_DURATION_S = 0.5
#: Queue bounds between the callers and the disk: seconds of every stream of a robot at once (state,
#: feedback, health at 100 Hz on two controllers is ~600 messages/s), and ~40 full 6 MB labelled clouds.
DEFAULT_MAX_QUEUED_MESSAGES = 4096
DEFAULT_MAX_QUEUED_BYTES = 256 * 1024 * 1024
#: close() waits this long for the writer to drain the queue and finish the file (a hung disk cannot hang
#: the job's exit); what was left is logged and reported.
CLOSE_TIMEOUT_S = 10.0
#: Bytes of an MCAP Message record besides its data (opcode, length, channel, sequence, two stamps).
_MESSAGE_OVERHEAD = 31
_LOG_FIRST_DROPS, _LOG_EVERY_DROPS = 3, 1000   # "queue full" warnings per key, then one in every 1000


def _version() -> str:
    """The installed harvest-stack version ("" when run from a tree that is not installed)."""
    try:
        return importlib.metadata.version("harvest-stack")
    except importlib.metadata.PackageNotFoundError:
        return ""


def _plain(value: Any) -> Any:
    """JSON-ready plain values of a config dataclass: the conversion of ``core.config_file.save_config_file``,
    so ``build_config(cls, json.loads(...))`` rebuilds an equal config."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, enum.Enum):
        return value.value
    return value


class RecorderClosed(RuntimeError):
    """write() after close(): the file is finished and can take no more messages."""


@dataclasses.dataclass(frozen=True)
class RecordingStatus:
    """What :meth:`McapRecorder.status` reports (the bus's ``RecorderStatus`` carries the totals)."""

    state: str                      # RECORDING | DEGRADED | CLOSED
    reason: str                     # "" unless degraded
    path: str
    written: int                    # on disk: in a chunk flushed to the file
    dropped: int                    # queue full, degraded, or in a chunk the disk refused
    dropped_by_key: Mapping[str, int]
    queued: int                     # accepted, not yet on disk (in the queue or the open chunk)


class McapRecorder:
    """Write one session to an MCAP file; use as ``with McapRecorder(path, robot="r1", seed=3) as rec:``.

    ``write(key, msg)`` encodes with the codec registry and queues it; the key's channel and the type's
    schema are registered on first use, and a second message type on a key is refused (TopicTypeError, in
    the caller). Session metadata (robot, seed, command line, start time, harvest version and any ``extra``
    strings) goes into the ``harvest.session`` metadata record; ``config`` ({section: config dataclass or
    mapping}) into ``harvest.config`` as one JSON string per section. ``close()`` (run by the context
    manager even when the body raises) drains the queue and writes the summary. ``fail_fast``: an
    unwritable path raises OSError instead of starting degraded. ``fsync``: fsync after every chunk.
    """

    def __init__(self, path: str | os.PathLike, *, robot: str = "r1", seed: int | None = None,
                 command_line: Sequence[str] | None = None, extra: Mapping[str, str] | None = None,
                 config: Mapping[str, Any] | None = None, chunk_size: int = 1 << 20,
                 chunk_duration_s: float = DEFAULT_CHUNK_DURATION_S,
                 views: Callable[[str, Any], Iterable[tuple[str, Any]]] | None = None,
                 max_queued_messages: int = DEFAULT_MAX_QUEUED_MESSAGES,
                 max_queued_bytes: int = DEFAULT_MAX_QUEUED_BYTES,
                 fsync: bool = False, fail_fast: bool = False):
        if not chunk_duration_s > 0 or chunk_size < 1 or max_queued_messages < 1 or max_queued_bytes < 1:
            raise ValueError("chunk_duration_s, chunk_size and the queue bounds must be > 0")
        self.path = Path(path)
        # views(key, msg) -> [(topic, protobuf message)]: derived channels for viewers (recordings.foxglove_views),
        # computed on the writer thread.
        self._views = views
        self._chunk_size = int(chunk_size)
        self._chunk_duration_s = float(chunk_duration_s)
        self._max_messages = int(max_queued_messages)
        self._max_bytes = int(max_queued_bytes)
        # SIGKILL keeps the kernel's page cache, so flush() after each chunk is enough for a killed process;
        # only power loss or a kernel crash needs fsync, which costs a disk round trip per chunk.
        self._fsync = bool(fsync)
        self._lock = threading.Lock()
        # caller side (under _lock): what keys carry, dedupe, the queue and the counters
        self._key_schema: dict[str, str] = {}
        self._seen_ids: collections.OrderedDict[str, None] = collections.OrderedDict()
        self._queue: collections.deque = collections.deque()
        self._pending = 0                 # accepted, not yet written or dropped
        self._pending_bytes = 0
        self._written = 0
        self._unflushed: collections.Counter[str] = collections.Counter()   # in the open chunk, per key
        self._dropped: collections.Counter[str] = collections.Counter()
        self._state = RECORDING
        self._reason = ""
        self._closed = False
        self._idle = True                 # the writer waits on _wake
        self._wake: queue.SimpleQueue = queue.SimpleQueue()
        self._listeners: list[Callable[[RecordingStatus], None]] = []
        # writer side (the writer thread only, after __init__)
        self._schemas: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._view_channels: dict[str, int] = {}
        self._sequence: collections.Counter[str] = collections.Counter()
        self._file: Any = None
        self._writer: Writer | None = None
        self._thread: threading.Thread | None = None
        metadata = self._session_metadata(robot, seed, command_line, extra)
        config_record = {str(k): json.dumps(_plain(v)) for k, v in (config or {}).items()}
        try:
            self._open(metadata, config_record)
        except OSError as exc:
            self._discard_file()
            if fail_fast:
                raise
            self._degrade(f"cannot write {self.path}: {exc}")
            return
        self._thread = threading.Thread(target=self._run, name=f"mcap-writer:{self.path.name}", daemon=True)
        self._thread.start()
        log.info("recording to %s", self.path)

    @staticmethod
    def _session_metadata(robot: str, seed: int | None, command_line: Sequence[str] | None,
                          extra: Mapping[str, str] | None) -> dict[str, str]:
        argv = sys.argv if command_line is None else command_line
        metadata = {"robot": str(robot), "seed": "" if seed is None else str(int(seed)),
                    "command_line": shlex.join(str(a) for a in argv),
                    "start_time_ns": str(time.time_ns()), "harvest_version": _version()}
        for k, v in (extra or {}).items():
            metadata[str(k)] = str(v)
        return metadata

    def _open(self, metadata: dict[str, str], config_record: dict[str, str]) -> None:
        """Create the file and write its header and metadata, flushed: an unwritable path fails here."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        # The writer's own size rule is off: _run closes chunks by age and by size, always through flush().
        self._writer = Writer(self._file, chunk_size=sys.maxsize, compression=CompressionType.ZSTD,
                              enable_crcs=True, enable_data_crcs=True)
        self._writer.start(profile=PROFILE, library=_LIBRARY)
        self._writer.add_metadata(SESSION_METADATA_NAME, metadata)
        if config_record:
            self._writer.add_metadata(CONFIG_METADATA_NAME, config_record)
        self._file.flush()

    def _discard_file(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError:   # the buffered bytes cannot reach the disk: that is why we are degraded
                pass

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------ state
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages accepted and not dropped: on disk, or on their way to it."""
        with self._lock:
            return self._written + self._pending + sum(self._unflushed.values())

    def channels(self) -> dict[str, str]:
        """Key -> schema name of every channel so far."""
        with self._lock:
            return dict(self._key_schema)

    def status(self) -> RecordingStatus:
        """State, reason, path, and messages written, dropped (in all and per key) and queued.

        After close() the state is CLOSED, unless the recorder was degraded: that stays, with its reason."""
        with self._lock:
            state = CLOSED if self._closed and self._state == RECORDING else self._state
            return RecordingStatus(state, self._reason, str(self.path), self._written, sum(self._dropped.values()),
                                   dict(self._dropped), self._pending + sum(self._unflushed.values()))

    def degraded_summary(self) -> str:
        """One line for a job's printed summary when the recording is degraded ("" when it is not)."""
        status = self.status()
        if status.state != DEGRADED:
            return ""
        return f"recording DEGRADED: {status.reason}, {status.dropped} messages dropped"

    def add_status_listener(self, callback: Callable[[RecordingStatus], None]) -> None:
        """``callback(status)`` when the state changes (degraded, closed); on the writer's or closer's thread,
        so keep it short (e.g. set an event)."""
        with self._lock:
            self._listeners.append(callback)

    def _notify(self) -> None:
        status = self.status()
        with self._lock:
            listeners = list(self._listeners)
        for callback in listeners:
            try:
                callback(status)
            except Exception:
                log.exception("recorder status listener failed")

    def _degrade(self, reason: str) -> None:
        """Enter the degraded state (once): logged at ERROR, listeners told; messages are dropped from now on."""
        with self._lock:
            if self._state == DEGRADED:
                return
            self._state, self._reason = DEGRADED, reason
        log.error("recording DEGRADED: %s; messages are dropped (and counted) from now on", reason)
        self._notify()

    # ------------------------------------------------------------------------------------------ callers
    def write(self, key: str, msg: Any, log_time_ns: int | None = None) -> None:
        """Encode ``msg`` and record it on channel ``key`` (at ``log_time_ns``, default now).

        Raises TopicTypeError if ``key`` already carries (or, as a stack key, must carry) another type,
        UnknownSchema if ``msg`` is not a registered message type, RecorderClosed after close().
        """
        codec = codec_mod.codec_for(type(msg))
        data = codec.encode(msg)
        header = getattr(msg, "header", None)
        publish_time_ns = getattr(header, "stamp_ns", None)
        self.write_encoded(key, codec.schema_name, data, log_time_ns=log_time_ns,
                           publish_time_ns=publish_time_ns, msg=msg)

    def write_encoded(self, key: str, schema_name: str, data: bytes, *, log_time_ns: int | None = None,
                      publish_time_ns: int | None = None, message_id: str | None = None,
                      msg: Any = None) -> bool:
        """Queue bytes already encoded by the codec for ``schema_name`` (what a Bus sent or received).

        Never blocks: returns True when queued, False when a duplicate ``message_id`` (a message a Bus sent
        and another Bus on the same recorder received is written once), or dropped (queue full, degraded).
        """
        codec = codec_mod.codec_for(schema_name)
        log_time = time.time_ns() if log_time_ns is None else int(log_time_ns)
        publish_time = log_time if publish_time_ns is None else int(publish_time_ns)
        data = data if isinstance(data, bytes) else bytes(data)
        size = len(data)
        with self._lock:
            if self._closed:
                raise RecorderClosed(f"{self.path}: recorder is closed, cannot record on {key}")
            known = self._key_schema.get(key)
            if known is None:
                self._check_stack_key(key, codec)
                self._key_schema[key] = codec.schema_name
            elif known != codec.schema_name:
                raise TopicTypeError(key, known, codec.schema_name)
            if message_id is not None:
                if message_id in self._seen_ids:
                    return False
                self._seen_ids[message_id] = None
                if len(self._seen_ids) > _SEEN_IDS_KEPT:
                    self._seen_ids.popitem(last=False)
            if self._state != RECORDING:
                self._dropped[key] += 1
                return False
            if self._pending >= self._max_messages or (self._pending and self._pending_bytes + size > self._max_bytes):
                self._dropped[key] += 1
                n = self._dropped[key]
                full = True
            else:
                full = False
                self._queue.append((key, codec.schema_name, data, log_time, publish_time, msg, time.monotonic()))
                self._pending += 1
                self._pending_bytes += size
                wake, self._idle = self._idle, False
        if full:
            if n <= _LOG_FIRST_DROPS or n % _LOG_EVERY_DROPS == 0:
                log.warning("recorder queue full (the disk is not keeping up): dropped %s #%d", key, n)
            return False
        if wake:
            self._wake.put(None)
        return True

    @staticmethod
    def _check_stack_key(key: str, codec: codec_mod.Codec) -> None:
        try:  # a stack key must carry its one type, even as the channel's first message
            expected = channel_type(key)
        except UnknownKey:
            return
        if expected is not codec.type:
            raise TopicTypeError(key, codec_mod.schema_name_for(expected), codec.schema_name)

    # ------------------------------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        """The writer thread: drain the queue into chunks, close each by age or size, finish on close()."""
        chunk_start: float | None = None   # monotonic enqueue time of the open chunk's oldest message
        chunk_bytes = 0
        while True:
            with self._lock:
                item = self._queue.popleft() if self._queue else None
                if item is None:
                    if self._closed:
                        break
                    self._idle = True
            if item is None:
                timeout = None if chunk_start is None else max(0.0, chunk_start + self._chunk_duration_s
                                                               - time.monotonic())
                try:
                    self._wake.get(timeout=timeout)
                except queue.Empty:
                    pass
                if chunk_start is not None and time.monotonic() >= chunk_start + self._chunk_duration_s:
                    self._end_chunk()
                    chunk_start, chunk_bytes = None, 0
                continue
            key, schema_name, data, log_time, publish_time, msg, enqueued = item
            added = False
            try:
                if self._state == RECORDING and chunk_start is not None \
                        and enqueued - chunk_start >= self._chunk_duration_s:
                    self._end_chunk()
                    chunk_start, chunk_bytes = None, 0
                if self._state == RECORDING:
                    chunk_bytes += self._add(key, schema_name, data, log_time, publish_time)
                    added = True
                    chunk_start = enqueued if chunk_start is None else chunk_start
            except Exception as exc:   # anything but the disk's errors (those degrade in _end_chunk) is a bug
                log.exception("recording %s failed", key)
                self._degrade(f"writing {self.path}: {exc}")
            with self._lock:           # before the chunk may close below, so its count includes this message
                self._pending -= 1
                self._pending_bytes -= len(data)
                if added:
                    self._unflushed[key] += 1
                else:
                    self._dropped[key] += 1
            if added:
                if self._views is not None and msg is not None:
                    chunk_bytes += self._write_views(key, msg, log_time, publish_time)
                if chunk_bytes >= self._chunk_size:
                    self._end_chunk()
                    chunk_start, chunk_bytes = None, 0
        self._finish()

    def _end_chunk(self) -> None:
        """Close the open chunk and flush the file (fsync if asked); an error degrades the recorder."""
        self._durably(self._writer.flush, f"writing {self.path}")

    def _durably(self, step: Callable[[], None], what: str) -> None:
        """Run a write ``step``, flush (and fsync if asked); the open chunk's messages then count as written,
        or, when the disk refused, as dropped and the recorder degrades naming ``what``."""
        try:
            step()
            self._file.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
        except Exception as exc:
            self._chunk_done(False)
            self._degrade(f"{what}: {exc}")
        else:
            self._chunk_done(True)

    def _chunk_done(self, on_disk: bool) -> None:
        """The open chunk's messages are now written (on disk) or dropped (the disk refused them)."""
        with self._lock:
            if on_disk:
                self._written += sum(self._unflushed.values())
            else:
                self._dropped.update(self._unflushed)
            self._unflushed.clear()

    def _finish(self) -> None:
        """Summary and footer (when still recording), then close the file."""
        if self._state == RECORDING:
            self._durably(self._writer.finish, f"finishing {self.path}")
        self._chunk_done(False)   # degraded with a chunk open: its messages never reach the disk
        self._discard_file()

    def _add(self, key: str, schema_name: str, data: bytes, log_time: int, publish_time: int) -> int:
        """Write one message (registering its schema and channel on first use); the bytes it adds to the chunk."""
        added = len(data) + _MESSAGE_OVERHEAD
        channel_id = self._channel_ids.get(key)
        if channel_id is None:
            codec = codec_mod.codec_for(schema_name)
            schema_id = self._schemas.get(schema_name)
            if schema_id is None:
                schema_id = self._writer.register_schema(name=schema_name, encoding=codec.schema_encoding,
                                                         data=codec.schema_data)
                self._schemas[schema_name] = schema_id
                added += len(codec.schema_data)
            channel_id = self._channel_ids[key] = self._writer.register_channel(
                topic=key, message_encoding=codec.message_encoding, schema_id=schema_id)
            log.debug("recording channel %s as %s", key, schema_name)
        self._sequence[key] += 1
        self._writer.add_message(channel_id, log_time=log_time, data=data, publish_time=publish_time,
                                 sequence=self._sequence[key] & 0xFFFFFFFF)
        return added

    def _write_views(self, key: str, msg: Any, log_time: int, publish_time: int) -> int:
        """Derived viewer channels (protobuf); a failing view is logged, never loses the canonical message."""
        try:
            views = [(topic, proto, proto.SerializeToString()) for topic, proto in self._views(key, msg)]
        except Exception:
            log.exception("view of %s failed; the canonical message is recorded", key)
            return 0
        try:
            return self._add_views(views, log_time, publish_time)
        except Exception:   # registering or adding a view (in memory): lose the view, keep recording
            log.exception("view of %s not recorded", key)
            return 0

    def _add_views(self, views: list, log_time: int, publish_time: int) -> int:
        """Write (topic, proto, bytes) views on their channels; the bytes they add to the chunk."""
        added = 0
        for topic, proto, data in views:
            channel_id = self._view_channels.get(topic)
            if channel_id is None:
                name = proto.DESCRIPTOR.full_name
                schema_id = self._schemas.get(name)
                if schema_id is None:
                    fds = build_file_descriptor_set(type(proto)).SerializeToString()
                    schema_id = self._schemas[name] = self._writer.register_schema(name=name, encoding="protobuf",
                                                                                   data=fds)
                channel_id = self._view_channels[topic] = self._writer.register_channel(
                    topic=topic, message_encoding="protobuf", schema_id=schema_id)
            self._writer.add_message(channel_id, log_time=log_time, data=data, publish_time=publish_time)
            added += len(data) + _MESSAGE_OVERHEAD
        return added

    # ------------------------------------------------------------------------------------------ close
    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Drain the queue (up to ``timeout_s``) and finish the file (summary, statistics, footer); idempotent.

        A writer still stuck on the disk after ``timeout_s`` leaves the file unfinished (its complete chunks
        stay readable): logged with the number of messages left, and the recorder reports degraded.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._wake.put(None)
        if self._thread is not None and threading.current_thread() is not self._thread:
            self._thread.join(timeout=timeout_s)
            if self._thread.is_alive():
                left = self.status().queued
                problem = (f"{self.path} not finished: the disk did not take the last {left} messages "
                           f"within {timeout_s:g} s")
                if self._state == DEGRADED:
                    log.warning("%s", problem)   # the degradation itself was logged (once) already
                else:
                    self._degrade(problem)
        status = self.status()
        log.info("recorded %d messages on %d channels to %s (%s%s, %d dropped)", status.written,
                 len(self._key_schema), self.path, status.state, f": {status.reason}" if status.reason else "",
                 status.dropped)
        self._notify()


def session_config(path: str | os.PathLike) -> dict[str, dict]:
    """The ``harvest.config`` record of a session: section -> plain values (``build_config(cls, d)`` rebuilds
    the config); {} if absent. Reads only the file's head, so it works on a file cut short by a crash."""
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream, emit_chunks=True, validate_crcs=True).records:
                if isinstance(record, Metadata) and record.name == CONFIG_METADATA_NAME:
                    return {name: json.loads(text) for name, text in record.metadata.items()}
                if isinstance(record, (Chunk, Message)):   # metadata is written before any message
                    break
        except Exception as exc:   # a file cut inside its head: no config to be had
            log.warning("%s: no readable %s record: %s", path, CONFIG_METADATA_NAME, exc)
    return {}
