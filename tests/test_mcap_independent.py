"""Every recording, and every recovered file, reads whole with CRCs checked in a second MCAP implementation:
the TypeScript @mcap/core that Foxglove uses (tools/foxglove-extension/test/mcap-check.mjs), not the Python
``mcap`` package the stack writes with. The node checker streams each file (chunk, data-section and summary
CRCs; Footer and trailing magic) and reads it again through its index; here its counts, total and per topic,
must equal the Python reader's. Damaged copies must fail it, so the check can fail.

Skipped only where ``node`` is not on PATH; the extension's packages are installed on first use."""
import collections
import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from harvest.app.cli import main
from harvest.bridge import keys
from harvest.control.types import Heartbeat
from harvest.mapping.types import ObstacleMap
from harvest.perception.types import LabelledCloud
from harvest.recordings.foxglove_views import FoxgloveViews
from harvest.recordings.reader import VIEW_SUFFIX, read_messages, summarise
from harvest.recordings.recorder import McapRecorder

import message_examples
from message_examples import example
from reference_sessions import DEMO_REFERENCE

EXTENSION = Path(__file__).resolve().parents[1] / "tools" / "foxglove-extension"
NODE = shutil.which("node")
T0 = 1_700_000_000_000_000_000


def _npm(*args: str) -> None:
    npm = shutil.which("npm")
    assert npm is not None, "npm is needed to install the extension's packages (node 18+)"
    done = subprocess.run([npm, *args], cwd=EXTENSION, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"npm {' '.join(args)}: {done.stdout[-2000:]}{done.stderr[-2000:]}"


@pytest.fixture(scope="module")
def mcap_check():
    """``check(*paths) -> [result per file]``: the node checker's JSON lines, exit status checked."""
    if NODE is None:
        pytest.skip("node is not on PATH: the independent MCAP check runs @mcap/core in node 18+")
    if not (EXTENSION / "node_modules" / ".package-lock.json").exists():
        _npm("ci", "--no-audit", "--no-fund")

    def check(*paths) -> list[dict]:
        done = subprocess.run([NODE, "test/mcap-check.mjs", *(str(p) for p in paths)], cwd=EXTENSION,
                              capture_output=True, text=True, timeout=120)
        results = [json.loads(line) for line in done.stdout.splitlines() if line.strip()]
        assert [r["file"] for r in results] == [str(p) for p in paths], done.stdout + done.stderr
        assert done.returncode == (0 if all(r["ok"] for r in results) else 1), done.stderr
        for r in results:   # a failure is one line of message, never a stack trace
            assert r["ok"] or (r["error"] and "\n" not in r["error"]), r
        return results

    return check


def _python_counts(path) -> dict[str, int]:
    """Topic -> messages, read whole by the Python reader with CRCs checked (viewer channels included)."""
    counts: collections.Counter[str] = collections.Counter()
    with open(path, "rb") as stream:
        for _, channel, _ in make_reader(stream, validate_crcs=True).iter_messages(log_time_order=False):
            counts[channel.topic] += 1
    return dict(sorted(counts.items()))


def _chunk_indexes(path):
    with open(path, "rb") as stream:
        return make_reader(stream).get_summary().chunk_indexes


def _assert_read_whole(result: dict, path) -> None:
    """The node checker read ``path`` whole, every CRC present and right, and counted what Python counts."""
    assert result["ok"], result["error"]
    assert result["error"] is None
    assert result["crcs"] == {"chunks": result["chunks"], "chunks_without_crc": 0, "data_section": True,
                              "summary": True}
    counts = _python_counts(path)
    assert result["channels"] == counts
    assert result["messages"] == sum(counts.values()) > 0
    assert {t: e["count"] for t, e in summarise(path).items() if e["count"]} == counts
    assert result["chunks"] == len(_chunk_indexes(path)) > 0


@pytest.fixture(scope="module")
def fresh_recording(tmp_path_factory) -> Path:
    """A recording made here: stage channels, Foxglove views, small chunks (many of them) and a frame larger
    than a chunk."""
    path = tmp_path_factory.mktemp("independent") / "fresh.mcap"
    rng = np.random.default_rng(12)
    t = T0
    with McapRecorder(path, robot="r1", seed=12, chunk_size=16 * 1024, views=FoxgloveViews()) as rec:
        rec.write(keys.rgbd_frame(), message_examples.rgbd_frame(rng, 320, 240), log_time_ns=t)   # ~540 kB
        rec.write(keys.labelled_cloud(), message_examples.labelled_cloud(rng, 4000), log_time_ns=t + 1)
        for i in range(300):
            t += 10_000_000
            rec.write(keys.heartbeat(), example(Heartbeat, i), log_time_ns=t)
            rec.write(keys.arm().state, message_examples.joint_state(rng), log_time_ns=t + 1)
            rec.write(keys.rail().state, message_examples.joint_state(rng, ("rail",)), log_time_ns=t + 2)
            if i % 100 == 50:
                rec.write(keys.obstacle_map(), example(ObstacleMap, i), log_time_ns=t + 3)
    return path


def test_the_reference_session_reads_whole_in_typescript(mcap_check):
    (result,) = mcap_check(DEMO_REFERENCE)
    _assert_read_whole(result, DEMO_REFERENCE)


def test_the_session_the_demo_records_reads_whole_in_typescript(mcap_check, demo_session):
    summary, path = demo_session
    assert Path(summary["record"]) == Path(path)   # the demo's one recording
    (result,) = mcap_check(path)
    _assert_read_whole(result, path)
    for view in (keys.obstacle_map() + VIEW_SUFFIX, keys.arm().state + VIEW_SUFFIX):
        assert result["channels"].get(view, 0) > 0


def test_a_fresh_recording_with_views_and_many_chunks_reads_whole_in_typescript(mcap_check, fresh_recording):
    (result,) = mcap_check(fresh_recording)
    _assert_read_whole(result, fresh_recording)
    assert result["chunks"] >= 10
    channels = result["channels"]
    assert channels[keys.obstacle_map() + VIEW_SUFFIX] == channels[keys.obstacle_map()] == 3
    assert channels[keys.arm().state + VIEW_SUFFIX] == channels[keys.arm().state] == 300
    assert channels[keys.rail().state + VIEW_SUFFIX] == 300
    assert channels[keys.rgbd_frame() + "/tf" + VIEW_SUFFIX] == channels[keys.rgbd_frame()] == 1
    # the frame is bigger than a chunk, and the cloud came back as written
    assert max(c.uncompressed_size for c in _chunk_indexes(fresh_recording)) > 16 * 1024 * 20
    cloud = next(m for _, _, m in read_messages(fresh_recording, topics=[keys.labelled_cloud()]))
    assert isinstance(cloud, LabelledCloud) and len(cloud) == 4000


def test_a_recording_cut_inside_a_chunk_fails_and_its_recovery_reads_whole(mcap_check, fresh_recording, tmp_path):
    data = fresh_recording.read_bytes()
    chunks = _chunk_indexes(fresh_recording)
    k = len(chunks) // 2
    cut_at = chunks[k].chunk_start_offset + chunks[k].chunk_length // 2
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:cut_at])
    (cut_result,) = mcap_check(cut)
    assert not cut_result["ok"] and "truncated" in cut_result["error"]

    out = tmp_path / "recovered.mcap"
    assert main(["recover", str(cut), "-o", str(out)]) == 0
    (result,) = mcap_check(out)
    _assert_read_whole(result, out)
    # Everything in the chunks before the cut is recovered; nothing is invented.
    before = chunks[k - 1].message_end_time
    whole = collections.Counter()
    with open(fresh_recording, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            whole[channel.topic, message.log_time < before] += 1
    assert result["messages"] >= sum(n for (_, early), n in whole.items() if early)
    for topic, n in result["channels"].items():
        assert n <= whole[topic, True] + whole[topic, False]


def _statistics_offset(data: bytes) -> int:
    """Where the Statistics record starts: walked from the Footer's summary_start (records: opcode, u64 length)."""
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)
    at = summary_start
    while data[at] != 0x0B:
        (length,) = struct.unpack_from("<Q", data, at + 1)
        at += 9 + length
    return at


def _flip(src: Path, dst: Path, offset: int) -> Path:
    data = bytearray(src.read_bytes())
    data[offset] ^= 0x5A
    dst.write_bytes(bytes(data))
    return dst


def test_a_flipped_byte_in_a_chunk_the_data_or_the_summary_fails_the_check(mcap_check, fresh_recording, tmp_path):
    with open(fresh_recording, "rb") as stream:
        summary = make_reader(stream).get_summary()
    (metadata,) = summary.metadata_indexes
    statistics_at = _statistics_offset(fresh_recording.read_bytes())
    biggest = max(summary.chunk_indexes, key=lambda c: c.chunk_length)
    in_chunk = _flip(fresh_recording, tmp_path / "chunk.mcap", biggest.chunk_start_offset + biggest.chunk_length // 2)
    # a byte of the metadata record's last value: it still parses, only the data-section CRC sees it
    in_data = _flip(fresh_recording, tmp_path / "data.mcap", metadata.offset + metadata.length - 2)
    # the low byte of the Statistics' message_start_time (after count, and schema to chunk counts)
    in_summary = _flip(fresh_recording, tmp_path / "summary.mcap", statistics_at + 9 + 8 + 2 + 4 * 4)
    results = mcap_check(in_chunk, in_data, in_summary)
    assert not any(r["ok"] for r in results), results
    chunk, data, summary_ = (r["error"] for r in results)
    assert "chunk CRC" in chunk, chunk
    assert "data section CRC" in data, data
    assert "summary CRC" in summary_, summary_
