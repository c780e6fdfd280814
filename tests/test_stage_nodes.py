"""The stack as a robot network: a Zenoh router and one process per node (`harvest node arm|rail|camera|
perception|mapping|planner`) harvest the reference row end to end, recorded, with the outcome of
`harvest demo` on that seed, stage output by stage output."""
import json
import queue
import signal
import subprocess
import sys
import threading

import pytest

from harvest.bridge.zenoh_config import free_loopback_endpoint

from reference_sessions import DEMO_FRUIT, DEMO_REFERENCE, DEMO_SEED, first_difference

CLI = [sys.executable, "-m", "harvest.app.cli"]
READY_TIMEOUT_S = 120.0


def _lines(proc: subprocess.Popen) -> "queue.Queue[str]":
    out: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [out.put(line) for line in proc.stdout], daemon=True).start()
    return out


def _ready(proc: subprocess.Popen, lines: "queue.Queue[str]", what: str) -> dict:
    try:
        line = lines.get(timeout=READY_TIMEOUT_S)
    except queue.Empty:
        raise AssertionError(f"{what} printed nothing in {READY_TIMEOUT_S} s (exit {proc.poll()})") from None
    return json.loads(line)


@pytest.fixture(scope="module")
def network():
    endpoint = free_loopback_endpoint()
    client = ["--mode", "client", "--connect", endpoint]
    procs: dict[str, subprocess.Popen] = {}
    try:
        procs["router"] = subprocess.Popen([*CLI, "router", "--listen", endpoint], stdout=subprocess.PIPE, text=True)
        assert "router" in _ready(procs["router"], _lines(procs["router"]), "router")
        commands = {"arm": [], "rail": [], "perception": [], "mapping": [],
                    "camera": ["--seed", str(DEMO_SEED), "--fruit", str(DEMO_FRUIT)]}
        for name, extra in commands.items():   # start them all, then wait: they import in parallel
            procs[name] = subprocess.Popen([*CLI, "node", name, *client, *extra], stdout=subprocess.PIPE, text=True)
        ready = {name: _ready(procs[name], _lines(procs[name]), name) for name in commands}
        yield endpoint, procs, ready
    finally:
        for proc in reversed(list(procs.values())):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs.values():
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_a_router_and_six_node_processes_harvest_the_demo_row_as_the_demo_does(network, demo_session, tmp_path):
    endpoint, procs, ready = network
    assert all(r["ready"] for r in ready.values()) and ready["camera"]["trigger"] is True
    x0, x1 = ready["camera"]["row_x_range_m"]
    record = tmp_path / "network.mcap"
    planner = subprocess.run([*CLI, "node", "planner", "--mode", "client", "--connect", endpoint,
                              f"--row={x0!r},{x1!r}", "--seed", str(DEMO_SEED), "--fruit", str(DEMO_FRUIT),
                              "--record", str(record), "--json"], capture_output=True, text=True, timeout=600)
    assert planner.returncode == 0, planner.stderr
    summary = json.loads(planner.stdout.strip().splitlines()[-1])
    demo, _ = demo_session

    # The same outcome as `harvest demo` on the seed: the same fruit, each executed as in the demo.
    assert summary["stopped"] == "" and summary["frames"] == demo["scan"]["frames"]
    assert [(f["instance"], f["side"], f["centre"], f["executed"]) for f in summary["fruit"]] == \
        [(f["instance"], f["side"], f["centre"], f["executed"]) for f in demo["fruit"]]
    assert summary["executed"] == demo["executed"] == DEMO_FRUIT

    # Recorded, and every stage output (clouds, the final map, targets, goals, plans, timed motions) equal
    # field by field to the committed reference session of `harvest demo` on this seed.
    diff = first_difference(DEMO_REFERENCE, record, final_map_only=True)
    assert diff is None, diff

    # Every node still up after the job, and each stops cleanly on SIGTERM.
    for name, proc in procs.items():
        assert proc.poll() is None, f"{name} exited with {proc.returncode}"
    for name in ("camera", "perception", "mapping", "arm", "rail"):
        procs[name].send_signal(signal.SIGTERM)
        assert procs[name].wait(timeout=20) == 0, name
