"""Rows for the studies from recorded sessions (``--from FILE...``): the fruit and stems fitted from the clouds
a camera recorded, instead of a generated row.

Each session's labelled clouds are fused again by the session's own mapping configuration (its
``harvest.config`` record; defaults for a session without one) into one map, so the study sees every fruit
the scan saw, not the last map of the session (from which the picked fruit are gone). A session that holds
RGB-D frames but no labelled clouds (a camera capture, ``harvest record``) is segmented first, by the
session's segmenter.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from harvest.mapping.types import FruitPrimitive, ObstacleMap


class RecordedRowError(ValueError):
    """A recording a study cannot use: missing, unreadable, or with neither clouds nor frames in it."""


@dataclass(frozen=True)
class RecordedRow:
    """One recorded session as a study row: the map fitted from its clouds and the fruit on it."""

    source: str
    obstacle_map: ObstacleMap
    clouds: int          # labelled clouds fused (segmented from frames when the session had none)
    segmented: bool      # the clouds were segmented here from the session's RGB-D frames

    @property
    def fruit(self) -> tuple[FruitPrimitive, ...]:
        return self.obstacle_map.fruit


def load_recorded_rows(paths: Iterable[str | Path], progress=None) -> list[RecordedRow]:
    """One :class:`RecordedRow` per MCAP session in ``paths``; raises :class:`RecordedRowError`.

    ``progress(done, total)`` is called after each session.
    """
    paths = [str(p) for p in paths]
    if not paths:
        raise RecordedRowError("--from: no recording given")
    rows = []
    for i, path in enumerate(paths):
        rows.append(load_recorded_row(path))
        if progress:
            progress(i + 1, len(paths))
    return rows


def load_recorded_row(path: str) -> RecordedRow:
    """The row of one session: its clouds (or its frames, segmented) fused into one map."""
    from harvest.app.stage_replay import session_pipeline_config
    from harvest.bridge.keys import LABELLED_CLOUD_TOPIC, RGBD_FRAME_TOPIC, UnknownKey, parse
    from harvest.mapping.obstacle_map_builder import ObstacleMapBuilder
    from harvest.mapping.octomap_fusion import MappingError
    from harvest.recordings.info import file_info
    from harvest.recordings.reader import read_messages

    if not Path(path).is_file():
        raise RecordedRowError(f"--from {path}: no such file")
    try:
        config, _ = session_pipeline_config(file_info(path)["metadata"])
        clouds, frames, last = [], [], 0
        for key, log_time, msg in read_messages(path):
            try:
                topic = parse(key)[1]
            except UnknownKey:
                continue
            if topic == LABELLED_CLOUD_TOPIC:
                clouds.append(msg)
            elif topic == RGBD_FRAME_TOPIC:
                frames.append(msg)
            last = max(last, log_time)
    except (OSError, ValueError) as exc:   # ReplayError, RecordingDamaged, CodecError, ConfigError: all ValueErrors
        raise RecordedRowError(f"--from {path}: {exc}") from None
    segmented = not clouds and bool(frames)
    if segmented:
        from harvest.perception.rgbd_cloud import rgbd_to_cloud
        from harvest.perception.segmenters import make_segmenter

        segmenter = make_segmenter(config.segmenter)
        clouds = [segmenter.segment(rgbd_to_cloud(f, config.cloud)) for f in frames]
    if not clouds:
        raise RecordedRowError(f"--from {path}: the session holds no labelled clouds and no RGB-D frames")
    builder = ObstacleMapBuilder(config.mapping)
    try:
        for cloud in clouds:
            builder.insert(cloud)
        omap = builder.build(last)
    except MappingError as exc:
        raise RecordedRowError(f"--from {path}: mapping its clouds failed: {exc}") from None
    return RecordedRow(path, omap, len(clouds), segmented)
