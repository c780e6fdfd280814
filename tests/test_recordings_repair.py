"""Recordings that survive damage (issue #12): cut and flipped files never give a traceback; `harvest info`
describes them, `harvest recover` keeps every intact chunk, the reader replays a truncated file up to its
last complete chunk and names the offset of corrupt content."""
from __future__ import annotations

import io
import json
import logging
import random
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from harvest.app.cli import main
from harvest.bridge import keys
from harvest.bridge.codec import CodecError
from harvest.core.header import InvalidMessage
from harvest.recordings.info import file_info
from harvest.recordings.mcap_scan import NotMcap, scan
from harvest.recordings.reader import (
    RecordingDamaged,
    ReplayError,
    describe_end,
    read_messages,
    session_metadata,
    summarise,
)
from harvest.recordings.recorder import McapRecorder
from harvest.recordings.recover import RecoverError, recover

from message_examples import joint_state, labelled_cloud, rgbd_frame

CHUNK_SIZE = 4096
N_STATES = 300
FRAME_EVERY = 30           # an RgbdFrame (~20 kB) every FRAME_EVERY joint states
CLOUD_EVERY = 45
CUTS = 50
FLIPS = 50
GARBAGE_RUNS = 5
REPLAY_CALLS = 4           # cuts also sent through `harvest replay --json` (it re-runs perception)
MAGIC_AND_HEADER = 8 + 9 + 40   # bytes of magic and header record (profile "", library "harvest-recordings")
CHUNK_DATA_AT = 9 + 40 + 4      # a zstd chunk's data: after the record header, fixed fields and "zstd"
START_NS = 1_800_000_000_000_000_000
STEP_NS = 1_000_000


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A real session: many small JointStates, big RgbdFrames and clouds, several chunks per second."""
    path = tmp_path_factory.mktemp("rec") / "session.mcap"
    rng = np.random.default_rng(12)
    t = START_NS
    with McapRecorder(path, robot="r4", seed=9, chunk_size=CHUNK_SIZE,
                      command_line=["harvest", "demo", "--seed", "9"]) as rec:
        for i in range(N_STATES):
            rec.write(keys.arm().state, joint_state(rng), log_time_ns=t)
            t += STEP_NS
            if i % FRAME_EVERY == 0:
                rec.write(keys.rgbd_frame(), rgbd_frame(rng, 64, 48), log_time_ns=t)
                t += STEP_NS
            if i % CLOUD_EVERY == 0:
                rec.write(keys.labelled_cloud(), labelled_cloud(rng, 40), log_time_ns=t)
                t += STEP_NS
    return path


@pytest.fixture(scope="module")
def layout(recording):
    """The original's chunks as (start, end, message count), from mcap's own index and chunk parser."""
    with open(recording, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
        out = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)
            records = breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True)
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length,
                        sum(isinstance(r, Message) for r in records)))
    assert len(out) > 20 and sum(n for *_, n in out) == summary.statistics.message_count
    return out


def _cli(argv: list[str]) -> tuple[int, str, str]:
    """Run `harvest ARGV`; (exit status, stdout, stderr). Any exception fails the test (a traceback)."""
    out, err = io.StringIO(), io.StringIO()
    handler = logging.StreamHandler(err)
    logging.getLogger().addHandler(handler)
    try:
        with redirect_stdout(out), redirect_stderr(err):
            code = main(argv)
    finally:
        logging.getLogger().removeHandler(handler)
    assert "Traceback" not in err.getvalue()
    return code, out.getvalue(), err.getvalue()


def _messages(path) -> list[tuple[str, int, int, int, bytes]]:
    """(topic, log time, publish time, sequence, data) of every message, via mcap with CRCs and a summary."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_summary() is not None
        return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                for _, c, m in reader.iter_messages(log_time_order=False)]


def _read_all(path) -> int:
    """Messages read_messages yields; a damaged file may raise only the reader's typed errors."""
    try:
        return len(list(read_messages(path)))
    except (RecordingDamaged, ReplayError, CodecError, InvalidMessage):
        return -1


def test_info_of_a_complete_file_matches_summarise_and_metadata(recording, layout):
    info = file_info(recording)
    assert info["complete"] and info["problems"] == [] and info["chunk_count"] == len(layout)
    assert {c["topic"]: {"schema": c["schema"], "count": c["count"]} for c in info["channels"]} == \
        summarise(recording)
    assert info["metadata"]["harvest.session"] == session_metadata(recording)
    assert info["metadata"]["harvest.session"]["robot"] == "r4"
    assert info["message_count"] == sum(n for *_, n in layout) == len(list(read_messages(recording)))
    assert info["start_ns"] == START_NS and info["duration_s"] == pytest.approx(
        (info["end_ns"] - START_NS) / 1e9) and info["size_bytes"] == recording.stat().st_size
    code, out, _ = _cli(["info", str(recording), "--json"])
    assert code == 0 and json.loads(out)["message_count"] == info["message_count"]
    code, out, _ = _cli(["info", str(recording)])
    assert code == 0 and "complete:  yes" in out and keys.arm().state in out and "harvest.session" in out
    assert describe_end(recording) is None


def test_a_complete_file_recovers_to_an_equivalent_file(recording, tmp_path):
    out = tmp_path / "same.mcap"
    report = recover(recording, out)
    assert report.source_complete and report.dropped == [] and report.chunks_dropped == 0
    assert sorted(_messages(out)) == sorted(_messages(recording))
    assert session_metadata(out) == session_metadata(recording) and summarise(out) == summarise(recording)
    with pytest.raises(RecoverError):
        recover(recording, recording)
    code, _, err = _cli(["recover", str(recording), "-o", str(recording)])
    assert code == 1 and err.count("\n") == 1


def test_cut_files_replay_up_to_the_last_complete_chunk_and_recover_every_complete_chunk(recording, layout,
                                                                                          tmp_path, caplog):
    data = recording.read_bytes()
    rng = random.Random(2026)
    cuts = sorted(rng.sample(range(1, len(data)), CUTS - 2)) + [layout[3][1], layout[-1][1] + 3]
    meta = session_metadata(recording)
    for n, cut in enumerate(cuts):
        path, out = tmp_path / f"cut{n}.mcap", tmp_path / f"cut{n}.out.mcap"
        path.write_bytes(data[:cut])
        expected = sum(count for _, end, count in layout if end <= cut)
        code, text, err = _cli(["info", str(path), "--json"])
        code_r, _, err_r = _cli(["recover", str(path), "-o", str(out)])
        if cut < 8:   # not even the magic: not MCAP
            assert code == code_r == 1 and err.count("\n") == 1
            with pytest.raises(RecordingDamaged):
                list(read_messages(path))
            continue
        info = json.loads(text)
        assert code == 0 and code_r == 0 and not info["complete"] and info["message_count"] == expected
        assert any(str(cut) in p["reason"] for p in info["problems"]) or cut > layout[-1][1]
        assert len(_messages(out)) == expected, cut
        if cut > layout[0][0]:   # the metadata record precedes the first chunk
            assert session_metadata(out) == meta
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="harvest.recordings.reader"):
            assert _read_all(path) == expected
        assert len(caplog.records) == 1 and "incomplete recording" in caplog.records[0].getMessage()
        if n % (CUTS // REPLAY_CALLS) == 0:
            assert _cli(["replay", str(path), "--json"])[0] in (0, 1)


def test_a_cut_file_padded_with_zeros_is_truncated_not_corrupt(recording, layout, tmp_path):
    """After a power cut a file is often longer than what reached the disk, the rest zeros."""
    data = recording.read_bytes()
    for n, (cut, pad) in enumerate([(layout[6][0] + 500, 9000), (layout[6][1] + 7, 100), (layout[6][0] + 3, 4)]):
        path = tmp_path / f"zeros{n}.mcap"
        path.write_bytes(data[:cut] + bytes(pad))
        expected = sum(count for _, end, count in layout if end <= cut)
        assert _read_all(path) == expected
        assert "zeros" in describe_end(path) or "inside" in describe_end(path)
        assert recover(path, tmp_path / f"zeros{n}.out.mcap").messages_kept == expected


def _touched(layout, start: int, end: int) -> int:
    """Messages in chunks overlapping bytes [start, end)."""
    return sum(count for c0, c1, count in layout if c0 < end and start < c1)


def test_flipped_bytes_and_garbage_lose_only_the_chunks_they_touch(recording, layout, tmp_path):
    data = recording.read_bytes()
    total = sum(n for *_, n in layout)
    rng = random.Random(12)
    damage = [(off, bytes([data[off] ^ rng.randrange(1, 256)])) for off in rng.sample(range(len(data)), FLIPS)]
    for _ in range(GARBAGE_RUNS):
        off = rng.randrange(len(data) - 300)
        damage.append((off, bytes(rng.randrange(256) for _ in range(rng.randrange(8, 300)))))
    damage.append((layout[5][0] + 60, b"\xff" * 40))   # certainly inside a chunk's compressed data
    # and the framing around the chunks: magic, header length, a chunk's length and time fields, the message
    # index after a chunk, the data end, the summary and the footer
    for off in (3, 9, 12, layout[2][0] + 1, layout[2][0] + 5, layout[2][0] + 12, layout[2][1] + 1,
                layout[2][1] + 12, layout[-1][1] + 30, len(data) - 200, len(data) - 20):
        damage.append((off, bytes([data[off] ^ 0x40])))
    for n, (off, patch) in enumerate(damage):
        end = off + len(patch)
        path, out = tmp_path / f"flip{n}.mcap", tmp_path / f"flip{n}.out.mcap"
        path.write_bytes(data[:off] + patch + data[end:])
        code, text, _ = _cli(["info", str(path), "--json", "--check"])
        code_r, report_text, _ = _cli(["recover", str(path), "-o", str(out), "--json"])
        assert code in (0, 1) and code_r in (0, 1)
        if code_r == 1:   # only a destroyed magic and header make a file "not MCAP"
            assert off < MAGIC_AND_HEADER
            continue
        kept = len(_messages(out))
        assert total - _touched(layout, off, end) <= kept <= total, (off, len(patch))
        report = json.loads(report_text)
        in_data = [c0 for c0, c1, _ in layout if c0 + CHUNK_DATA_AT <= off and end <= c1 and end - off < 100]
        if in_data:   # bytes of a chunk's compressed data changed: that chunk is named as dropped
            assert any(region["offset"] == in_data[0] for region in report["dropped"]), report["dropped"]
            assert any(p["offset"] == in_data[0] for p in json.loads(text)["problems"])
        got = _read_all(path)
        assert got in (-1, total) or got >= total - _touched(layout, off, end)


def test_messages_outside_chunks_and_attachments_survive_a_cut(tmp_path):
    from mcap.writer import Writer

    from harvest.bridge import codec

    rng = np.random.default_rng(3)
    state = codec.codec_for(type(joint_state(rng)))
    path = tmp_path / "unchunked.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, use_chunking=False, enable_data_crcs=True)
        writer.start()
        writer.add_metadata("harvest.session", {"robot": "r2"})
        channel = writer.register_channel(keys.arm().state, state.message_encoding,
                                          writer.register_schema(state.schema_name, state.schema_encoding,
                                                                 state.schema_data))
        writer.add_attachment(5, 6, "calibration.txt", "text/plain", b"fx=500")
        for i in range(40):
            writer.add_message(channel, log_time=START_NS + i, data=state.encode(joint_state(rng)),
                               publish_time=START_NS + i, sequence=i)
        writer.finish()
    data = path.read_bytes()
    loose = scan(path).loose_messages
    assert len(loose) == 40 and len(list(read_messages(path))) == 40
    cut = loose[25].offset + 5
    path.write_bytes(data[:cut])
    assert len(list(read_messages(path))) == 25 and "outside chunks" in describe_end(path)
    report = recover(path, tmp_path / "out.mcap")
    assert report.messages_kept == report.loose_messages_kept == 25 and report.attachments_kept == 1
    info = file_info(tmp_path / "out.mcap")
    assert info["complete"] and info["message_count"] == 25 and info["metadata"] == {"harvest.session": {"robot": "r2"}}
    assert [a["name"] for a in info["attachments"]] == ["calibration.txt"]
    assert [m[3] for m in _messages(tmp_path / "out.mcap")] == list(range(25))


def test_not_mcap_empty_and_directory_are_one_line_errors(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("this is not a recording\n" * 10)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for path in (text, empty, tmp_path):
        with pytest.raises(NotMcap):
            scan(path) if path != tmp_path else file_info(path)
        with pytest.raises(RecordingDamaged, match="not an MCAP file"):
            list(read_messages(path))
        for argv in (["info", str(path)], ["info", str(path), "--json"],
                     ["recover", str(path), "-o", str(tmp_path / "out.mcap")], ["replay", str(path)]):
            code, _, err = _cli(argv)
            assert code == 1 and err.strip().count("\n") == 0 and "harvest" in err, (argv, err)
    code, _, err = _cli(["info", str(tmp_path / "missing.mcap")])
    assert code == 1 and "FileNotFoundError" in err
