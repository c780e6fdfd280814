"""Re-run each stage of a recorded session on its recorded inputs and diff its outputs with the recorded ones.

Every stage is deterministic given the session's configuration (the ``harvest.config`` metadata record) and
seed (each fruit's goal and plan draw from their own streams, :func:`harvest.app.pipeline.stage_rng`), so
the comparison is exact, header stamps and planning times aside, and floats to a nanometre per metre of
their array's largest magnitude (float32: half a micrometre; a rebuilt environment or another CPU may round
differently; :mod:`harvest.recordings.compare`):

- perception: each RGB-D frame → the labelled cloud recorded after it;
- mapping: the clouds recorded since the last map, fused into the map so far → the next map; a map with no
  new cloud before it is a pick: the previous recorded map without the last target → that map;
- goal: the target on the map in effect → the goal configuration recorded after it;
- plan: the goal, from the arm's recorded state, on the map in effect → the plan recorded after it;
- control: a plan's path timed (FCL-checked splines) → the trajectory of the arm goal sent for it, the next
  one its reverse (the way home), and each rail goal's trajectory re-timed between its recorded ends.

A recorded message a stage cannot pair with its inputs (a way home after a failure, a map published
before any cloud) is counted as skipped, with the reason, never as identical.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from harvest.app.pipeline import (
    HOME_TOLERANCE,
    PLAN_STREAM,
    MapCollision,
    PipelineConfig,
    collision_world,
    plan_checked,
    planning_checkers,
    reversed_trajectory,
    search_goal,
    stage_rng,
    timed_path,
)
from harvest.bridge import keys
from harvest.core.config_file import ConfigError, build_config
from harvest.mapping.map_edits import remove_fruit
from harvest.mapping.obstacle_map_builder import ObstacleMapBuilder
from harvest.mapping.octomap_fusion import MappingError
from harvest.mapping.types import ObstacleMap
from harvest.perception.rgbd_cloud import rgbd_to_cloud
from harvest.perception.segmenters import make_segmenter
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.goal_configuration import home_configuration
from harvest.planning.types import GoalStatus, PlanStatus
from harvest.recordings.compare import stage_diff
from harvest.recordings.info import file_info
from harvest.recordings.reader import VIEW_SUFFIX, describe_end, read_messages, summarise
from harvest.recordings.recorder import CONFIG_METADATA_NAME, SESSION_METADATA_NAME
from harvest.recordings.replay import SessionNotFound

STAGES = ("perception", "mapping", "goal", "plan", "control")


@dataclass
class StageReplay:
    """One stage's re-run: recorded outputs seen, how many re-ran identically, differently, or could not."""

    messages: int = 0
    identical: int = 0
    different: int = 0
    skipped: int = 0
    first_difference: str | None = None
    skip_reasons: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def compare(self, what: str, expected: Any, recorded: Any) -> None:
        diff = stage_diff(expected, recorded)
        if diff is None:
            self.identical += 1
            return
        self.different += 1
        if self.first_difference is None:
            self.first_difference = f"{what}: {diff}"

    def skip(self, reason: str) -> None:
        self.skipped += 1
        if reason not in self.skip_reasons:
            self.skip_reasons.append(reason)

    def as_dict(self) -> dict:
        return {"messages": self.messages, "identical": self.identical, "different": self.different,
                "skipped": self.skipped, "first_difference": self.first_difference,
                "skip_reasons": self.skip_reasons, "seconds": round(self.seconds, 3)}


def _metadata(path: str) -> dict[str, dict[str, str]]:
    """Every metadata record of the session, name -> content (read tolerantly: a truncated file keeps them)."""
    return file_info(path)["metadata"]


def session_pipeline_config(meta: dict[str, dict[str, str]]) -> tuple[PipelineConfig, str]:
    """The session's PipelineConfig from its ``harvest.config`` record, and where it came from."""
    text = meta.get(CONFIG_METADATA_NAME, {}).get("pipeline")
    if not text:
        return PipelineConfig(), "defaults (the session has no harvest.config record)"
    try:
        recorded = json.loads(text)
        if isinstance(recorded, dict):
            # Sessions recorded before the segmenter could be chosen were segmented by the colour rules.
            recorded.setdefault("segmenter", "colour")
        return build_config(PipelineConfig, recorded), "the session's harvest.config record"
    except (ValueError, ConfigError) as exc:
        raise ConfigError(f"the session's recorded pipeline configuration does not load: {exc}") from None


class _Timer:
    def __init__(self, stage: StageReplay):
        self.stage = stage

    def __enter__(self):
        self.t0 = time.perf_counter()

    def __exit__(self, *exc):
        self.stage.seconds += time.perf_counter() - self.t0


class SessionReplay:
    """Walks a session's stage messages in log-time order, re-running the chosen stages as their inputs pass."""

    def __init__(self, path: str, stages: tuple[str, ...], config: PipelineConfig, seed: int | None, robot: str):
        self.path = path
        self.stages = stages
        self.config = config
        self.seed = seed
        self.robot = robot
        self.report = {s: StageReplay() for s in stages}
        self.arm = build_crops_arm()
        self.home = home_configuration(self.arm)
        self.segmenter = make_segmenter(config.segmenter)
        self.builder = ObstacleMapBuilder(config.mapping)
        self._frames: list = []
        self._pending_clouds: list = []
        self._map: ObstacleMap | None = None
        self._world: MapCollision | None = None
        self._target = None
        self._goal = None
        self._plan = None
        self._arm_q: np.ndarray | None = None
        self._arm_trajectory = None       # the last recorded arm trajectory, for its reverse
        self._expect = ""                 # what the next arm trajectory is: "plan", "reverse" or ""
        self._sent = {"arm": 0, "rail": 0}    # trajectories seen per controller, to name them
        self._now = 0                         # log time of the message being handled
        self.scan_span: list[int | None] = [None, None]   # first frame .. last map fused from new clouds

    def topics(self) -> dict[str, Callable[[Any], None]]:
        k, arm, rail = keys, keys.arm(self.robot), keys.rail(self.robot)
        return {k.rgbd_frame(self.robot): self._on_frame, k.labelled_cloud(self.robot): self._on_cloud,
                k.obstacle_map(self.robot): self._on_map, k.target(self.robot): self._on_target,
                k.goal(self.robot): self._on_goal, k.plan(self.robot): self._on_plan,
                arm.state: self._on_arm_state, arm.goal: self._on_arm_goal, rail.goal: self._on_rail_goal}

    def _on_arm_goal(self, goal) -> None:
        self._on_arm_trajectory(goal.trajectory)

    def _on_rail_goal(self, goal) -> None:
        self._on_rail_trajectory(goal.trajectory)

    def run(self, messages: Iterator[tuple[str, int, Any]]) -> None:
        handlers = self.topics()
        for key, log_time, msg in messages:
            self._now = log_time
            handlers[key](msg)

    def _on(self, stage: str) -> StageReplay | None:
        return self.report.get(stage)

    # ------------------------------------------------------------------ perception
    def _on_frame(self, frame) -> None:
        self._frames.append(frame)
        if self.scan_span[0] is None:
            self.scan_span[0] = self._now

    def _on_cloud(self, cloud) -> None:
        self._pending_clouds.append(cloud)
        stage = self._on("perception")
        if stage is None:
            return
        stage.messages += 1
        if not self._frames:
            stage.skip("a labelled cloud with no recorded frame before it")
            return
        frame = self._frames.pop(0)
        with _Timer(stage):
            stage.compare(f"labelled_cloud[{stage.messages - 1}]",
                          self.segmenter.segment(rgbd_to_cloud(frame, self.config.cloud)), cloud)

    # ------------------------------------------------------------------ mapping
    def _on_map(self, omap: ObstacleMap) -> None:
        if self._pending_clouds:
            self.scan_span[1] = self._now
        stage = self._on("mapping")
        if stage is not None:
            stage.messages += 1
            with _Timer(stage):
                expected = self._expected_map(stage, omap)
            if expected is not None:
                stage.compare(f"obstacle_map[{stage.messages - 1}]", expected, omap)
        else:
            self._pending_clouds.clear()
        self._map, self._world = omap, None

    def _expected_map(self, stage: StageReplay, omap: ObstacleMap) -> ObstacleMap | None:
        if self._pending_clouds:
            for cloud in self._pending_clouds:
                try:
                    self.builder.insert(cloud)
                except MappingError:
                    pass       # the pipeline leaves a refused frame out the same way
            self._pending_clouds.clear()
            return self.builder.build(omap.header.stamp_ns)
        if self._map is not None and self._target is not None:
            try:
                return remove_fruit(self._map, self._target.fruit.instance)
            except KeyError:
                stage.skip("a map after a pick whose fruit is not in the previous map")
                return None
        stage.skip("a map with neither new clouds nor a picked target before it")
        return None

    def _world_now(self) -> MapCollision | None:
        if self._world is None and self._map is not None:
            self._world = collision_world(self.arm, self._map, self.config)
        return self._world

    # ------------------------------------------------------------------ goal
    def _seeded(self, stage: StageReplay) -> bool:
        """Count a goal or plan; False (skipped, with why) when the session names no seed to re-draw from."""
        stage.messages += 1
        if self.seed is None:
            stage.skip("the session names no seed")
            return False
        return True

    def _on_target(self, target) -> None:
        self._target = target

    def _on_goal(self, goal) -> None:
        self._goal = goal
        stage = self._on("goal")
        if stage is None:
            return
        if not self._seeded(stage):
            return
        if self._target is None or self._map is None:
            stage.skip("a goal with no target or map before it")
            return
        with _Timer(stage):
            world = self._world_now()
            expected = search_goal(world, self._target.fruit, self.seed, self.home, goal.header.stamp_ns)
        stage.compare(f"goal[{stage.messages - 1}] (fruit {self._target.fruit.instance})", expected, goal)

    # ------------------------------------------------------------------ plan
    def _on_arm_state(self, state) -> None:
        self._arm_q = np.asarray(state.position, float)

    def _start(self) -> np.ndarray:
        q = self._arm_q
        if q is None or np.max(np.abs(q - self.home)) <= HOME_TOLERANCE:
            return self.home.copy()
        return q.copy()

    def _on_plan(self, plan) -> None:
        self._plan = plan
        self._expect = "plan" if plan.status is PlanStatus.SUCCESS else ""
        stage = self._on("plan")
        if stage is None:
            return
        if not self._seeded(stage):
            return
        if self._goal is None or self._goal.status is not GoalStatus.FOUND or self._target is None \
                or self._map is None:
            stage.skip("a plan with no found goal, target or map before it")
            return
        fruit = self._target.fruit.instance
        with _Timer(stage):
            fast, fcl, _ = planning_checkers(self.arm, self._world_now(), self._goal.rail_position, fruit,
                                             self._goal.q)
            expected = plan_checked(self.arm, self.config, fast, fcl, self._start(), self._goal.q,
                                    stage_rng(self.seed, fruit, PLAN_STREAM))
        stage.compare(f"plan[{stage.messages - 1}] (fruit {fruit})", expected, plan)

    # ------------------------------------------------------------------ control
    def _on_arm_trajectory(self, traj) -> None:
        stage = self._on("control")
        expect, previous = self._expect, self._arm_trajectory
        self._arm_trajectory = traj
        self._expect = "reverse" if expect == "plan" else ""
        if stage is None:
            return
        stage.messages += 1
        name = f"arm trajectory[{self._sent['arm']}]"
        self._sent["arm"] += 1
        if expect == "plan" and self._plan is not None and self._target is not None and self._map is not None:
            arm = self.arm
            with _Timer(stage):
                _, fcl, _ = planning_checkers(arm, self._world_now(), self._plan.rail_position,
                                              self._target.fruit.instance, self._plan.path[-1])
                expected = timed_path(self.config, self._plan.path, arm.joint_names, arm.velocity_limit,
                                      arm.acceleration_limit, fcl, (arm.lower, arm.upper), traj.header.stamp_ns)
            stage.compare(f"{name} (the plan timed)", expected, traj)
        elif expect == "reverse" and previous is not None:
            stage.compare(f"{name} (the way back)", reversed_trajectory(previous, traj.header), traj)
        else:
            stage.skip("an arm trajectory that is neither a plan's nor its way back (a way home after a failure)")

    def _on_rail_trajectory(self, traj) -> None:
        stage = self._on("control")
        if stage is None:
            return
        stage.messages += 1
        p = self.config.platform
        with _Timer(stage):
            expected = timed_path(self.config, np.stack([traj.q[0], traj.q[-1]]), p.joint_names,
                                  p.array("velocity_m_s"), p.array("acceleration_m_s2"), None,
                                  (p.array("lower_m"), p.array("upper_m")), traj.header.stamp_ns)
        stage.compare(f"rail trajectory[{self._sent['rail']}]", expected, traj)
        self._sent["rail"] += 1


def replay_stages(path: str, stages: tuple[str, ...] = STAGES,
                  messages: Callable[[str, list[str]], Iterator[tuple[str, int, Any]]] | None = None) -> dict:
    """Re-run ``stages`` of the session at ``path`` on its recorded inputs; the per-stage report.

    The report has the file's ``messages``, ``channels`` and ``view_channels``, the session's
    ``duration_s``, where the configuration came from, one entry per stage (messages, identical, different,
    skipped, first_difference, seconds) and ``real_time_factor`` (session time / re-run time) for perception
    and mapping together, ``scan_real_time_factor`` the same against the scan's time only; ``different`` is 0 everywhere when the stages reproduce the recording."""
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise ValueError(f"unknown stage {unknown[0]!r}: one of {', '.join(STAGES)} or all")
    if not Path(path).is_file():
        raise SessionNotFound(f"no such session file: {path}")
    end = describe_end(path)       # None for a complete file; else where it ends (reading stops there)
    channels = summarise(path)
    meta = _metadata(path)
    session = meta.get(SESSION_METADATA_NAME, {})
    seed = int(session["seed"]) if session.get("seed", "").strip().lstrip("-").isdigit() else None
    robot = session.get("robot") or keys.DEFAULT_ROBOT
    config, config_source = session_pipeline_config(meta)
    replay = SessionReplay(path, tuple(stages), config, seed, robot)
    topics = [t for t in replay.topics() if t in channels]
    reader = messages or (lambda p, t: read_messages(p, topics=t))
    first = last = None
    total = 0

    def timed_messages():
        nonlocal first, last, total
        for key, log_time, msg in reader(path, topics):
            first = log_time if first is None else first
            last = log_time
            total += 1
            yield key, log_time, msg

    replay.run(timed_messages())
    stage_channels = {t: c for t, c in channels.items() if not t.endswith(VIEW_SUFFIX)}
    views = {t: c for t, c in channels.items() if t.endswith(VIEW_SUFFIX)}
    duration = 1e-9 * (last - first) if first is not None and last is not None else 0.0
    report: dict[str, Any] = {
        "file": path, "messages": sum(int(c["count"]) for c in channels.values()), "channels": stage_channels,
        "view_channels": views, "stage_messages_read": total, "duration_s": round(duration, 3),
        "seed": seed, "robot": robot, "config": config_source, "stages": list(stages), "end": end}
    for name, stage in replay.report.items():
        report[name] = stage.as_dict()
    if "perception" in replay.report:
        report["perception"]["frames"] = replay.report["perception"].messages
    fast = [replay.report[s].seconds for s in ("perception", "mapping") if s in replay.report]
    report["real_time_factor"] = round(duration / sum(fast), 1) if fast and sum(fast) > 0 else None
    # The same against the scan alone (first frame to the last map fused from new clouds): the part of the
    # session perception and mapping ran in. Rail moves between frames are most of it.
    scan = replay.scan_span
    scan_s = 1e-9 * (scan[1] - scan[0]) if scan[0] is not None and scan[1] is not None else 0.0
    report["scan_s"] = round(scan_s, 3)
    report["scan_real_time_factor"] = round(scan_s / sum(fast), 1) if fast and sum(fast) > 0 and scan_s else None
    report["different"] = sum(s.different for s in replay.report.values())
    return report


__all__ = ["STAGES", "StageReplay", "SessionReplay", "replay_stages", "session_pipeline_config",
           "CONFIG_METADATA_NAME", "SessionNotFound"]
