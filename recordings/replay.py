"""Replay a recorded session: decode everything, feed recorded stage inputs back through the stage code."""
from __future__ import annotations

from pathlib import Path

from harvest.bridge import keys
from harvest.bridge.codec import message_diff
from harvest.perception.colour_segmenter import ColourSegmenter
from harvest.perception.rgbd_cloud import rgbd_to_cloud
from harvest.recordings.reader import VIEW_SUFFIX, read_messages, summarise


class SessionNotFound(FileNotFoundError):
    pass


def replay_session(path: str) -> dict:
    """Decode every message of ``path``; re-run perception on each RgbdFrame and diff the LabelledCloud.

    Frames and clouds pair up in recording order (the pipeline publishes a frame, then its cloud).
    """
    if not Path(path).is_file():
        raise SessionNotFound(f"no such session file: {path}")
    channels = summarise(path)
    frames, clouds, total = [], [], 0
    for key, _, msg in read_messages(path):
        total += 1
        topic = keys.parse(key)[1]
        if topic == keys.RGBD_FRAME_TOPIC:
            frames.append(msg)
        elif topic == keys.LABELLED_CLOUD_TOPIC:
            clouds.append(msg)
    segmenter = ColourSegmenter()
    identical, diffs = 0, []
    for frame, recorded in zip(frames, clouds):
        diff = message_diff(segmenter.segment(rgbd_to_cloud(frame)), recorded)
        if diff is None:
            identical += 1
        else:
            diffs.append(diff)
    stage_channels = {t: c for t, c in channels.items() if not t.endswith(VIEW_SUFFIX)}
    views = {t: c for t, c in channels.items() if t.endswith(VIEW_SUFFIX)}
    return {"file": path, "messages": total, "channels": stage_channels, "view_channels": views,
            "perception": {"frames": min(len(frames), len(clouds)), "identical": identical,
                           "different": len(diffs), "first_difference": diffs[0] if diffs else None}}


class ReplayRefused(RuntimeError):
    """Playing the session back would drive live controllers."""


#: Topics a playback leaves out unless asked for: everything that commands, stops or reports a controller.
CONTROL_PREFIX = "control/"


def is_control_key(key: str) -> bool:
    try:
        return keys.parse(key)[1].startswith(CONTROL_PREFIX)
    except keys.UnknownKey:
        return False


def play_session(path: str, bus, speed: str = "max", wait_for_subscriber_s: float = 10.0,
                 progress=lambda n, total: None, include_control: bool = False,
                 liveliness_timeout_s: float = 1.0) -> int:
    """Publish every recorded stage message of ``path`` on its key, in log-time order; returns the count.

    Control messages (goals, cancels, e-stops, heartbeats, states, results: ``.../control/...``) are left
    out unless ``include_control``, and even then refused (ReplayRefused) while any controller of the
    recording's robot is alive on the bus: a playback never drives a live arm. ``speed`` "recorded"
    keeps the recorded gaps between messages, "max" sends as fast as Zenoh takes them. Waits up to
    ``wait_for_subscriber_s`` for a subscriber on the first key so nothing is sent into the void.
    """
    import time

    if speed not in ("recorded", "max"):
        raise ValueError(f"speed must be 'recorded' or 'max', got {speed!r}")
    if not Path(path).is_file():
        raise SessionNotFound(f"no such session file: {path}")
    channels = {t: c for t, c in summarise(path).items() if not t.endswith(VIEW_SUFFIX)}
    if include_control:
        robots = sorted({keys.parse(t)[0] for t in channels if is_control_key(t)})
        live = [k for robot in robots for k in bus.alive(f"{keys.PREFIX}/{robot}/alive/controller/*",
                                                          liveliness_timeout_s)]
        if live:
            raise ReplayRefused(f"controllers are up ({', '.join(sorted(live))}): refusing to replay control "
                                "messages onto a live robot")
    topics = [t for t in channels if include_control or not is_control_key(t)]
    total = sum(channels[t]["count"] for t in topics)
    sent, first_log, wall0 = 0, None, time.monotonic()
    if not topics:
        return 0
    for key, log_time, msg in read_messages(path, topics=topics):
        if first_log is None:
            first_log = log_time
            if wait_for_subscriber_s > 0:
                bus.wait_for_subscribers(key, wait_for_subscriber_s)
        elif speed == "recorded":
            ahead = (log_time - first_log) * 1e-9 - (time.monotonic() - wall0)
            if ahead > 0:
                time.sleep(ahead)
        bus.publish(key, msg)
        sent += 1
        progress(sent, total)
    return sent
