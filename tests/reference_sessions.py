"""The committed reference sessions (recordings/reference/) and how a run is compared with them."""
from __future__ import annotations

from pathlib import Path

from harvest.bridge import keys
from harvest.recordings.compare import stage_diff, without_times
from harvest.recordings.reader import read_messages

REFERENCE_DIR = Path(__file__).resolve().parents[1] / "recordings" / "reference"
DEMO_REFERENCE = REFERENCE_DIR / "demo-seed2-fruit2.mcap"
DEMO_SEED, DEMO_FRUIT = 2, 2

#: The stage outputs a run must reproduce: perception, mapping, planning and the timed motions.
STAGE_TOPICS = (keys.labelled_cloud(), keys.obstacle_map(), keys.target(), keys.goal(), keys.plan(),
                keys.arm().goal, keys.rail().goal)
#: Goals are compared by the trajectory they carry (their ids are random, their commander the same).
GOAL_TOPICS = frozenset({keys.arm().goal, keys.rail().goal})
def stage_messages(path) -> dict[str, list]:
    out: dict[str, list] = {t: [] for t in STAGE_TOPICS}
    for key, _, msg in read_messages(path, topics=list(STAGE_TOPICS)):
        out[key].append(without_times(msg.trajectory if key in GOAL_TOPICS else msg))
    return out


def first_difference(expected_path, actual_path, *, final_map_only: bool = False) -> str | None:
    """None when every stage output of the two sessions is equal as replay compares (``stage_diff``), else where
    they first differ.

    ``final_map_only``: compare only the last obstacle maps of ``actual_path``, as many as the expected
    session has (a mapping node publishes a map after every cloud, the in-process scan one at the end;
    then each picked fruit leaves the map, one more map each)."""
    a, b = stage_messages(expected_path), stage_messages(actual_path)
    if final_map_only:
        b[keys.obstacle_map()] = b[keys.obstacle_map()][-len(a[keys.obstacle_map()]):]
    for topic in STAGE_TOPICS:
        if len(a[topic]) != len(b[topic]):
            return f"{topic}: {len(a[topic])} messages != {len(b[topic])}"
        for i, (x, y) in enumerate(zip(a[topic], b[topic])):
            diff = stage_diff(x, y)
            if diff:
                return f"{topic}[{i}]: {diff}"
    return None
