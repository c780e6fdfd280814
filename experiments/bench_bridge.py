"""`harvest bench bridge`: the bus on loopback, our codec included, beside raw zenoh-python in the same run.

A child process (``python -m harvest.experiments.bench_bridge echo``) answers; this process measures:

* ``small_one_way_us``: a ~1 KB ControllerResult on a result key (command QoS: reliable, express, delivered
  on Zenoh's thread) to the child, decoded, encoded and sent back on another; half the round trip (one way
  = RTT / 2, as zenoh's own z_ping reports);
* ``stream_small_one_way_us``: the same with a ~1 KB JointState on state keys (stream QoS: drop-oldest, each
  subscription's callback on its own thread, so a slow one never holds the session);
* ``cloud_300k_per_s``: 300k-point LabelledClouds published back to back by the child (encoded each time)
  and decoded here, messages per second at the receiver;
* ``cloud_300k_codec_ms``: encode and decode of one such cloud, in process (medians);
* ``goal_roundtrip_ms``: a ControllerGoal (a 9-joint, 300-point trajectory) request to its reply;
* ``tls``: the small round trip again between two peers on ``tls/`` endpoints with mutual TLS.

``raw_zenoh`` holds the same measurements with zenoh-python alone (bytes of the same sizes, no codec);
``ratio`` ours / raw. Medians and p99 over ``--pings`` / ``--goals`` / ``--clouds``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROBOT = "bench"
SMALL_BYTES = 1024          # the "1 KB" message of the targets
CLOUD_POINTS = 300_000
GOAL_POINTS = 300           # a 3 s trajectory at 100 Hz
RAW_PING, RAW_PONG, RAW_CLOUD, RAW_GOAL, CONTROL = ("bench/raw/ping", "bench/raw/pong", "bench/raw/cloud",
                                                    "bench/raw/goal", "bench/control")


def _keys():
    from harvest.bridge import keys

    arm, rail = keys.arm(ROBOT), keys.rail(ROBOT)
    return arm.state, rail.state, keys.labelled_cloud(ROBOT), arm.goal


def _command_keys():
    from harvest.bridge import keys

    return keys.arm(ROBOT).result, keys.rail(ROBOT).result


def small_result():
    """A ControllerResult whose encoding is at least SMALL_BYTES (its final state has enough joints)."""
    from harvest.bridge.codec import codec_for
    from harvest.control.types import ControllerResult, ControllerStatus

    state = small_state(SMALL_BYTES - 120)
    msg = ControllerResult(state.header, "arm-0123456789abcdef", ControllerStatus.SUCCEEDED, state, "")
    while len(codec_for(ControllerResult).encode(msg)) < SMALL_BYTES:
        state = small_state(len(codec_for(ControllerResult).encode(msg)) + 40)
        msg = ControllerResult(state.header, "arm-0123456789abcdef", ControllerStatus.SUCCEEDED, state, "")
    return msg


def small_state(at_least: int = SMALL_BYTES):
    """A JointState whose encoding is at least ``at_least`` bytes."""
    from harvest.bridge.codec import codec_for
    from harvest.control.types import JointState
    from harvest.core.header import Header

    n = 8
    while True:
        names = tuple(f"joint_{i:02d}" for i in range(n))
        msg = JointState(Header(time.time_ns(), "base"), names, np.linspace(-1, 1, n), np.zeros(n))
        if len(codec_for(JointState).encode(msg)) >= at_least:
            return msg
        n += 1


def cloud(rng: np.random.Generator):
    from harvest.core.header import Header
    from harvest.perception.types import LabelledCloud

    n = CLOUD_POINTS
    return LabelledCloud(Header(time.time_ns(), "world"), rng.uniform(-1, 1, (n, 3)).astype(np.float32),
                         rng.integers(0, 255, (n, 3), dtype=np.uint8), rng.integers(0, 5, n, dtype=np.uint8),
                         rng.integers(-1, 10, n).astype(np.int32), np.zeros(3),
                         pixels=rng.integers(0, 480, (n, 2)).astype(np.uint16))   # as a camera's cloud carries


def goal(rng: np.random.Generator):
    from harvest.control.types import ControllerGoal, JointTrajectory
    from harvest.core.header import Header

    k, n = GOAL_POINTS, 9
    traj = JointTrajectory(Header(time.time_ns(), "base"), tuple(f"j{i + 1}" for i in range(n)),
                           np.linspace(0.0, 3.0, k), rng.normal(size=(k, n)), rng.normal(size=(k, n)),
                           rng.normal(size=(k, n)))
    return ControllerGoal(Header(time.time_ns(), "world"), "bench-goal", "planner", traj)


# ------------------------------------------------------------------------------------------------ the child
def echo(args: argparse.Namespace) -> int:
    """Answer pings (ours and raw), serve goals, send clouds on request, until stdin closes."""
    import zenoh

    from harvest.bridge.bus import Bus
    from harvest.bridge.codec import codec_for
    from harvest.control.types import ControllerResult, ControllerStatus

    ping, pong, cloud_key, goal_key = _keys()
    conf = _config(args.connect, [], args.tls)
    rng = np.random.default_rng(0)
    with Bus.open(conf) as bus:
        session = bus.session
        bus.subscribe(ping, lambda msg: bus.publish(pong, msg))
        cmd_ping, cmd_pong = _command_keys()
        bus.subscribe(cmd_ping, lambda msg: bus.publish(cmd_pong, msg))
        raw_pong = session.declare_publisher(RAW_PONG, express=True)
        session.declare_subscriber(RAW_PING, lambda s: raw_pong.put(s.payload.to_bytes()))
        state = small_state()
        result = ControllerResult(state.header, "bench-goal", ControllerStatus.ACCEPTED, state, "")
        bus.serve(goal_key, lambda g: result)
        reply = os.urandom(len(codec_for(type(result)).encode(result)))
        session.declare_queryable(RAW_GOAL, lambda q: (q.reply(q.key_expr, reply), q.drop()))
        big = cloud(rng)
        raw_big = os.urandom(len(codec_for(type(big)).encode(big)))
        raw_cloud = session.declare_publisher(RAW_CLOUD, congestion_control=zenoh.CongestionControl.BLOCK)

        def on_control(sample) -> None:
            kind, n = sample.payload.to_bytes().decode().split()
            def send():
                for _ in range(int(n)):
                    if kind == "ours":
                        bus.publish(cloud_key, big)
                    else:
                        raw_cloud.put(raw_big)
            threading.Thread(target=send, daemon=True).start()

        session.declare_subscriber(CONTROL, on_control)
        print("ready", flush=True)
        sys.stdin.read()
    return 0


def _config(connect: str | None, listen: list[str], tls_dir: str | None):

    from harvest.bridge.zenoh_config import zenoh_config

    if tls_dir is None:
        return zenoh_config(listen=listen, connect=[connect] if connect else None)
    d = Path(tls_dir)
    name = "echo" if connect else "bench"
    tls = {"root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True, "verify_name_on_connect": True,
           "listen_certificate": str(d / f"{name}.pem"), "listen_private_key": str(d / f"{name}.key"),
           "connect_certificate": str(d / f"{name}.pem"), "connect_private_key": str(d / f"{name}.key")}
    conf = zenoh_config(listen=listen, connect=[connect] if connect else None)
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    return conf


# ------------------------------------------------------------------------------------------------ the bench
class _Child:
    def __init__(self, endpoint: str, tls_dir: str | None):
        cmd = [sys.executable, "-m", "harvest.experiments.bench_bridge", "echo", "--connect", endpoint]
        if tls_dir:
            cmd += ["--tls", tls_dir]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"bench echo process did not start (exit {self.proc.poll()})")

    def close(self) -> None:
        self.proc.stdin.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _pingpong(send, echoed: threading.Event, n: int, warmup: int, timeout_s: float = 2.0) -> list[float]:
    """Round trips (µs) of ``send()``, each ended by its echo setting ``echoed``."""
    out = []
    for i in range(warmup + n):
        echoed.clear()
        t0 = time.perf_counter_ns()
        send()
        if not echoed.wait(timeout_s):
            raise RuntimeError(f"no echo within {timeout_s} s")
        if i >= warmup:
            out.append((time.perf_counter_ns() - t0) / 1e3)
    return out


def _small(bus, session, n: int) -> dict[str, list[float]]:
    """One-way µs (RTT/2): ours on command keys, ours on stream keys, raw zenoh with the same bytes."""
    from harvest.bridge.codec import codec_for

    msg = small_result()
    raw = os.urandom(len(codec_for(type(msg)).encode(msg)))
    got = threading.Event()
    session.declare_subscriber(RAW_PONG, lambda s: got.set())
    raw_pub = session.declare_publisher(RAW_PING, express=True)
    out = {}
    for kind, (ping, pong), m in (("command", _command_keys(), msg), ("stream", _keys()[:2], small_state())):
        bus.subscribe(pong, lambda _m: got.set())
        bus.wait_for_subscribers(ping, 10.0)
        time.sleep(0.3)
        out[kind] = [v / 2 for v in _pingpong(lambda: bus.publish(ping, m), got, n, 50)]
    out["raw"] = [v / 2 for v in _pingpong(lambda: raw_pub.put(raw), got, n, 50)]
    return out


def _clouds(bus, session, n: int) -> tuple[float, float]:
    import zenoh

    _, _, cloud_key, _ = _keys()
    arrivals: dict[str, list[float]] = {"ours": [], "raw": []}
    done = threading.Event()

    def arrived(kind):
        arrivals[kind].append(time.perf_counter())
        if len(arrivals[kind]) == n:
            done.set()

    bus.subscribe(cloud_key, lambda m: arrived("ours"))
    session.declare_subscriber(RAW_CLOUD, lambda s: (s.payload.to_bytes(), arrived("raw")))
    control = session.declare_publisher(CONTROL, congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.3)
    rates = []
    for kind in ("ours", "raw"):
        done.clear()
        control.put(f"{kind} {n}".encode())
        if not done.wait(120):
            raise RuntimeError(f"{kind}: {len(arrivals[kind])} of {n} clouds arrived in 120 s")
        t = arrivals[kind]
        rates.append((len(t) - 1) / (t[-1] - t[0]))
    return rates[0], rates[1]


def _goals(bus, session, n: int) -> tuple[list[float], list[float]]:
    _, _, _, goal_key = _keys()
    g = goal(np.random.default_rng(1))
    from harvest.bridge.codec import codec_for

    raw = os.urandom(len(codec_for(type(g)).encode(g)))
    bus.wait_for_queryable(goal_key, 10.0)
    ours, theirs = [], []
    for i in range(n + 10):
        t0 = time.perf_counter()
        bus.request(goal_key, g, timeout_s=5.0)
        if i >= 10:
            ours.append(1e3 * (time.perf_counter() - t0))
    for i in range(n + 10):
        t0 = time.perf_counter()
        replies = list(session.get(RAW_GOAL, payload=raw, timeout=5.0))
        if not replies or replies[0].ok is None:
            raise RuntimeError("raw goal: no reply")
        replies[0].ok.payload.to_bytes()
        if i >= 10:
            theirs.append(1e3 * (time.perf_counter() - t0))
    return ours, theirs


def _codec_ms(runs: int) -> dict:
    from harvest.bridge.codec import codec_for

    c = cloud(np.random.default_rng(2))
    codec = codec_for(type(c))
    enc, dec = [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        data = codec.encode(c)
        t1 = time.perf_counter()
        codec.decode(data)
        enc.append(1e3 * (t1 - t0))
        dec.append(1e3 * (time.perf_counter() - t1))
    return {"encode": round(float(np.median(enc)), 2), "decode": round(float(np.median(dec)), 2),
            "bytes": len(data)}


def _stats(v, digits: int = 1) -> dict:
    v = np.asarray(v, float)
    return {"p50": round(float(np.percentile(v, 50)), digits), "p99": round(float(np.percentile(v, 99)), digits)}


def _network(tls_dir: str | None, args, progress) -> dict:
    from harvest.bridge.bus import Bus
    from harvest.bridge.zenoh_config import free_loopback_endpoint

    endpoint = free_loopback_endpoint()
    if tls_dir:
        endpoint = "tls/" + endpoint.split("/", 1)[1].replace("127.0.0.1", "localhost")
    with Bus.open(_config(None, [endpoint], tls_dir)) as bus:
        child = _Child(endpoint, tls_dir)
        try:
            session = bus.session
            progress(f"{'tls' if tls_dir else 'tcp'}: {args.pings} small round trips each, ours and raw")
            small = _small(bus, session, args.pings)
            if tls_dir:
                return {"small": small}
            progress(f"tcp: {args.clouds} clouds of {CLOUD_POINTS} points each, ours and raw")
            clouds = _clouds(bus, session, args.clouds)
            progress(f"tcp: {args.goals} goal round trips each, ours and raw")
            goals = _goals(bus, session, args.goals)
            return {"small": small, "clouds": clouds, "goals": goals}
        finally:
            child.close()


def run_bench(args, progress=lambda line: None) -> dict:
    from harvest.bridge.identity import create_identities

    plain = _network(None, args, progress)
    with tempfile.TemporaryDirectory(prefix="harvest-bench-tls-") as tmp:
        create_identities(tmp, ["bench", "echo"], ["localhost", "127.0.0.1"])
        tls = _network(tmp, args, progress)
    progress("codec: 300k-point cloud encode and decode")
    codec = _codec_ms(args.codec_runs)
    ours_small, stream_small, raw_small = (plain["small"][k] for k in ("command", "stream", "raw"))
    tls_ours, tls_raw = tls["small"]["command"], tls["small"]["raw"]
    ours_rate, raw_rate = plain["clouds"]
    ours_goal, raw_goal = plain["goals"]
    out = {
        "small_one_way_us": _stats(ours_small),
        "stream_small_one_way_us": _stats(stream_small),
        "cloud_300k_per_s": round(ours_rate, 1),
        "cloud_300k_codec_ms": codec,
        "goal_roundtrip_ms": _stats(ours_goal, 2),
        "tls": {"small_one_way_us": _stats(tls_ours)},
        "raw_zenoh": {"small_one_way_us": _stats(raw_small), "cloud_300k_per_s": round(raw_rate, 1),
                      "goal_roundtrip_ms": _stats(raw_goal, 2), "tls": {"small_one_way_us": _stats(tls_raw)}},
        "ratio": {"small_one_way_p50_ours_over_raw": round(float(np.median(ours_small) / np.median(raw_small)), 2),
                  "stream_small_one_way_p50_ours_over_raw": round(float(np.median(stream_small) /
                                                                        np.median(raw_small)), 2),
                  "cloud_per_s_ours_over_raw": round(ours_rate / raw_rate, 2),
                  "tls_over_plain_small_p50": round(float(np.median(tls_ours) / np.median(ours_small)), 2)},
        "sizes_bytes": {"small": len(_small_bytes()), "stream_small": _stream_bytes(), "cloud_300k": codec["bytes"], "goal": _goal_bytes()},
        "runs": {"pings": args.pings, "clouds": args.clouds, "goals": args.goals, "codec": args.codec_runs},
    }
    return out


def _small_bytes() -> bytes:
    from harvest.bridge.codec import codec_for

    m = small_result()
    return codec_for(type(m)).encode(m)


def _stream_bytes() -> int:
    from harvest.bridge.codec import codec_for

    m = small_state()
    return len(codec_for(type(m)).encode(m))


def _goal_bytes() -> int:
    from harvest.bridge.codec import codec_for

    g = goal(np.random.default_rng(1))
    return len(codec_for(type(g)).encode(g))


#: The bench's phases, each announced by one progress line: plain small, clouds, goals; TLS small; codec.
PHASES = 5


def run(args: argparse.Namespace) -> int:
    from harvest.experiments.progress import eta_progress, narrate

    line, bar, started = narrate("bench bridge: ", args.json), eta_progress("phases", args.json), [0]

    def say(text: str) -> None:          # a phase starts: the previous one is done
        bar(started[0], PHASES)
        started[0] += 1
        line(text)
    for name in ("pings", "clouds", "goals", "codec_runs"):
        if getattr(args, name) < 2:
            print(f"harvest bench bridge: --{name.replace('_', '-')} must be at least 2", file=sys.stderr)
            return 2
    out = run_bench(args, say)
    bar(PHASES, PHASES)
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=2))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("bridge", help="bus latency, cloud throughput, goal round trip, TLS; beside raw zenoh",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--pings", type=int, default=2000, help="small round trips per variant (default 2000)")
    p.add_argument("--clouds", type=int, default=60, help="300k-point clouds per variant (default 60)")
    p.add_argument("--goals", type=int, default=200, help="goal round trips per variant (default 200)")
    p.add_argument("--codec-runs", type=int, default=20, help="in-process encode/decode runs (default 20)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m harvest.experiments.bench_bridge")
    sub = parser.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("echo", help="the bench's answering process")
    e.add_argument("--connect", required=True)
    e.add_argument("--tls", default=None)
    a = parser.parse_args()
    sys.exit(echo(a))
