"""`harvest run`: the harvest job against a robot on the network (camera and controllers as Zenoh nodes)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from harvest.app.pipeline import (
    FruitOutcome,
    HarvestPipeline,
    JobStopped,
    PipelineConfig,
    ScanOutcome,
    harvest_row,
)
from harvest.app.remote_stages import RemoteStages
from harvest.bridge.bus import Bus
from harvest.bridge.camera_node import ZenohCamera
from harvest.bridge.recorder_status import RecorderStatusPublisher
from harvest.recordings.foxglove_views import FoxgloveViews
from harvest.recordings.recorder import McapRecorder


@dataclass(frozen=True, slots=True)
class RunConfig:
    """A deployment: which row segment to harvest, how many fruit, where to record."""

    row_x_range_m: tuple[float, float] = (0.0, 1.0)   # rail coordinates of the row segment to harvest
    fruit: int = 0                                     # 0 = every mapped fruit
    seed: int = 0                                      # seeds the planner's random choices
    record: str = ""                                   # "" = sessions/run-<time>.mcap
    camera_timeout_s: float = 10.0
    # "local": perception and mapping in this process on the frames a streaming camera node sends;
    # "remote": the scan through a triggered camera, perception and mapping nodes (`harvest node ...`).
    stages: str = "local"
    stage_timeout_s: float = 30.0                      # a remote stage's answer per frame
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)


@dataclass(frozen=True, slots=True)
class RunReport:
    record: str
    scan: ScanOutcome
    fruit: tuple[FruitOutcome, ...]
    wall_s: float
    stopped: str = ""          # why the job stopped before its last fruit ("" when it did not)

    @property
    def summary(self) -> dict:
        return {"fruit_total": len(self.fruit), "goal_found": sum(f.goal_found for f in self.fruit),
                "path_found": sum(f.path_found for f in self.fruit), "executed": sum(f.executed for f in self.fruit),
                "record": self.record, "frames": self.scan.frames, "wall_s": round(self.wall_s, 2),
                "stopped": self.stopped,
                "fruit": [{"instance": f.instance, "side": f.side, "centre": list(f.centre),
                           "executed": f.executed, "reason": f.reason} for f in self.fruit]}


def run_session(config: RunConfig, zenoh_conf, progress: Callable[[str], None] = lambda line: None) -> RunReport:
    if config.stages not in ("local", "remote"):
        raise ValueError(f"RunConfig.stages: 'local' or 'remote', got {config.stages!r}")
    t0 = time.perf_counter()
    record = config.record or str(Path("sessions") / f"run-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    with McapRecorder(record, robot=config.pipeline.robot, seed=config.seed, views=FoxgloveViews(),
                      config={"run": config, "pipeline": config.pipeline}) as recorder, \
            Bus.open(zenoh_conf, recorder=recorder) as bus, \
            RecorderStatusPublisher(bus, config.pipeline.robot, recorder):
        robot = config.pipeline.robot
        if config.stages == "remote":
            remote = RemoteStages(bus, robot, config.stage_timeout_s)
            pipeline = HarvestPipeline(bus, None, config.seed, config.pipeline, publish_frames=False,
                                       scanner=remote)
        else:
            remote = None
            camera = ZenohCamera(bus, robot, config.camera_timeout_s)
            pipeline = HarvestPipeline(bus, camera.capture, config.seed, config.pipeline,
                                       publish_frames=False)
        stopped = ""
        try:
            scan, outcomes = harvest_row(pipeline, config.row_x_range_m, config.fruit, progress)
        except JobStopped as stop:
            scan, outcomes, stopped = stop.scan, stop.outcomes, str(stop)
        finally:
            pipeline.close()
            if remote is not None:
                remote.close()
    if recorder.degraded_summary():
        progress(recorder.degraded_summary())
    return RunReport(record, scan, tuple(outcomes), time.perf_counter() - t0, stopped)


def print_report(report: RunReport, as_json: bool) -> None:
    """What `harvest run` and `harvest node planner` print: the summary JSON, or one line."""
    import json

    summary = report.summary
    if as_json:
        print(json.dumps(summary))
    else:
        print(f"{summary['executed']}/{summary['fruit_total']} fruit executed; recorded: {summary['record']}")
