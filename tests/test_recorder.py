"""MCAP recorder and replay: one channel per key with a real schema, CRC-checked read-back, type refusal."""
from __future__ import annotations

import threading

import numpy as np
import pytest
import zstandard
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import make_reader
from mcap.stream_reader import CRCValidationError

from harvest.bridge import codec, keys
from harvest.bridge.codec import message_diff
from harvest.bridge.keys import TopicTypeError
from harvest.control.types import JointState, JointTrajectory
from harvest.recordings.reader import HarvestDecoderFactory, read_messages, session_metadata, summarise
from harvest.recordings.recorder import McapRecorder, RecorderClosed

from message_examples import example, joint_state

TYPES = codec.registered_types()


def _record_all(path) -> dict[str, object]:
    written = {}
    with McapRecorder(path, robot="r7", seed=42, command_line=["harvest", "demo", "--seed", "42"]) as rec:
        for i, cls in enumerate(TYPES):
            key = f"test/{cls.__name__}"
            msg = example(cls, seed=i)
            rec.write(key, msg, log_time_ns=1_000 + i)
            written[key] = msg
        rec.write(keys.arm().state, example(JointState), log_time_ns=5_000)
        rec.write(keys.arm().state, example(JointState, seed=9), log_time_ns=5_001)
    return written


def test_file_reads_back_with_crcs_one_channel_per_key_every_channel_with_schema(tmp_path):
    path = tmp_path / "session.mcap"
    written = _record_all(path)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        topics = sorted(ch.topic for ch in summary.channels.values())
        assert topics == sorted([*written, keys.arm().state])  # one channel per key
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "protobuf" and schema.encoding == "protobuf"
            fds = FileDescriptorSet.FromString(schema.data)   # what Foxglove reads the messages with
            assert f"{fds.file[-1].package}.{fds.file[-1].message_type[0].name}" == schema.name
        assert len(summary.schemas) == len(TYPES)  # one schema per type, shared by channels
        n = 0
        for schema, channel, message in reader.iter_messages():
            msg = codec.decode(schema.name, message.data)
            if channel.topic in written:
                assert message_diff(written[channel.topic], msg) is None
            n += 1
        assert n == len(TYPES) + 2
    chunk_compressions = {ci.compression for ci in summary.chunk_indexes}
    assert chunk_compressions == {"zstd"}


def test_replay_and_summary(tmp_path):
    path = tmp_path / "session.mcap"
    written = _record_all(path)
    replayed = list(read_messages(path))
    assert [t for _, t, _ in replayed] == sorted(t for _, t, _ in replayed)  # log-time order
    by_key = {k: m for k, _, m in replayed if k in written}
    assert all(message_diff(written[k], by_key[k]) is None for k in written)
    summary = summarise(path)
    assert summary[keys.arm().state] == {"schema": "harvest.control.JointState", "count": 2}
    assert summary["test/RgbdFrame"] == {"schema": "harvest.perception.RgbdFrame", "count": 1}
    meta = session_metadata(path)
    assert meta["robot"] == "r7" and meta["seed"] == "42" and meta["command_line"] == "harvest demo --seed 42"


def test_decoder_factory_works_with_mcaps_own_decoded_iterator(tmp_path):
    path = tmp_path / "session.mcap"
    _record_all(path)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[HarvestDecoderFactory()])
        decoded = [m.decoded_message for m in reader.iter_decoded_messages(topics=[keys.arm().state])]
    assert [type(m) for m in decoded] == [JointState, JointState]


def test_refuses_a_second_message_type_on_a_topic(tmp_path):
    with McapRecorder(tmp_path / "s.mcap") as rec:
        rec.write("test/topic", example(JointState))
        with pytest.raises(TopicTypeError) as info:
            rec.write("test/topic", example(JointTrajectory))
        assert info.value.key == "test/topic" and "JointTrajectory" in str(info.value)
        with pytest.raises(TopicTypeError):  # a stack key must carry its type even as the first message
            rec.write(keys.arm().trajectory, example(JointState))
    assert summarise(tmp_path / "s.mcap") == {"test/topic": {"schema": "harvest.control.JointState", "count": 1}}


def test_everything_before_an_exception_is_kept(tmp_path):
    path = tmp_path / "crash.mcap"
    with pytest.raises(RuntimeError, match="stage blew up"):
        with McapRecorder(path) as rec:
            for i in range(3):
                rec.write(keys.arm().state, example(JointState, seed=i))
            raise RuntimeError("stage blew up")
    assert rec.closed
    with pytest.raises(RecorderClosed):
        rec.write(keys.arm().state, example(JointState))
    assert [k for k, _, _ in read_messages(path)] == [keys.arm().state] * 3


def test_concurrent_writers(tmp_path):
    path = tmp_path / "threads.mcap"
    per_thread = 40
    with McapRecorder(path, chunk_size=4096) as rec:
        def work(i: int) -> None:
            rng = np.random.default_rng(i)
            for _ in range(per_thread):
                rec.write(f"test/state{i % 2}", joint_state(rng))
        threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
    summary = summarise(path)
    assert sum(v["count"] for v in summary.values()) == 4 * per_thread
    assert sum(1 for _ in read_messages(path)) == 4 * per_thread


def test_encoded_writes_are_idempotent_per_message_id(tmp_path):
    msg = example(JointState)
    data = codec.encode(msg)
    with McapRecorder(tmp_path / "ids.mcap") as rec:
        assert rec.write_encoded("test/s", "harvest.control.JointState", data, message_id="bus/1")
        assert not rec.write_encoded("test/s", "harvest.control.JointState", data, message_id="bus/1")
        assert rec.message_count == 1


def test_damaged_file_fails_loudly(tmp_path):
    path = tmp_path / "damaged.mcap"
    with McapRecorder(path, chunk_size=1 << 20) as rec:
        rec.write("test/frame", example(codec.perception_types.RgbdFrame))
        rec.write("test/frame", example(codec.perception_types.RgbdFrame, seed=1))
    raw = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    raw[middle] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises((CRCValidationError, zstandard.ZstdError)):  # a CRC mismatch, or zstd refuses first
        list(read_messages(path))


def test_a_recording_of_the_legacy_json_codec_still_reads_back(tmp_path):
    """Sessions written before the protobuf codec (JSON messages, JSON Schemas) replay unchanged."""
    from mcap.writer import Writer

    path = tmp_path / "legacy.mcap"
    written = {}
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        for i, cls in enumerate(TYPES):
            legacy = codec.legacy_codec_for(codec.codec_for(cls).schema_name)
            schema = writer.register_schema(name=legacy.schema_name, encoding="jsonschema", data=legacy.schema_data)
            channel = writer.register_channel(topic=f"old/{cls.__name__}", message_encoding="json", schema_id=schema)
            msg = written[f"old/{cls.__name__}"] = example(cls, seed=i)
            writer.add_message(channel, log_time=i, data=legacy.encode(msg), publish_time=i)
        writer.finish()
    back = {key: msg for key, _, msg in read_messages(path)}
    assert back.keys() == written.keys()
    for key, msg in written.items():
        assert message_diff(msg, back[key]) is None, key
