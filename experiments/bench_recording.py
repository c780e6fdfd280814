"""`harvest bench recording`: what crash-safe recording (issue #12) costs and keeps, measured on real demos.

Issue #12's targets: a SIGKILL loses at most 1 s of messages; recording costs at most 5 % of `harvest demo`'s
wall time (on against off, same run); perception and mapping replay at 10x real time or faster. Measured:

* ``sigkill``: ``--kills`` times, `harvest demo --seed S+k --fruit N --record FILE` runs as a real child
  process in its own session (the demo and its `harvest controllers` child are one process group); once it
  prints its first ``fruit 1/`` line, a seeded random 0-4 s later the whole group gets SIGKILL. The killed
  file is read with the tolerant reader (every complete chunk of a truncated file). ``loss_s``: kill time
  minus the log time (wall clock) of the newest message the file keeps. Each killed file is also rewritten
  by ``recover`` and replayed stage by stage (``replay_stages``): ``replayed`` is true when every stage
  reproduced what was recorded (``different == 0``). Medians and maxima over the runs.
* ``overhead``: ``--overhead-runs`` pairs of the same demo (seed S, N fruit) as child processes, one with
  ``--no-record`` and one recording, alternating which goes first; ``wall_s`` is the demo's own (its
  ``--json``), ``cpu_s`` the user+system CPU of the demo and its controllers child
  (``getrusage(RUSAGE_CHILDREN)`` deltas). Most of the demo's wall time is the arm moving on the wall clock,
  so ``cpu_ratio`` shows what recording costs the machine. Medians over the pairs; ratio = on / off.
* ``replay``: the recording of the overhead step (a complete file) replayed: perception and mapping alone
  (``real_time_factor`` = the session time they cover / their re-run time, ``replay_stages``' definition;
  ``scan_real_time_factor`` the same against the scan alone, first frame to the map of the last cloud),
  then every stage (``all_stages_s``, wall time of the call).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

#: Issue #12's targets, printed beside the measurements.
TARGETS = {"sigkill_loss_s": 1.0, "overhead_ratio": 1.05, "replay_real_time_factor": 10}
#: The random wait after the ready line before the SIGKILL, seconds (uniform).
KILL_DELAY_S = (0.0, 4.0)
#: The demo line after which a run is killed.
READY_MARKER = "fruit 1/"
#: Generous bounds on waiting for a child, never a measurement.
READY_TIMEOUT_S = 600.0
DEMO_TIMEOUT_S = 1200.0


class ChildFailed(RuntimeError):
    """A child process exited or hung before it could be measured; the message says how (with its stderr)."""


def _demo_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "harvest.app.cli", "demo", *args]


def _tail(path: Path, lines: int = 6) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(text[-lines:])


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def kill_when_ready(cmd: list[str], ready: str, delay_s: float, stderr_path: Path,
                    timeout_s: float = READY_TIMEOUT_S) -> int:
    """Run ``cmd`` in a new session, wait for a stdout line starting with ``ready``, ``delay_s`` more, then
    SIGKILL its whole process group; the kill time (``time.time_ns()``, taken just before the signal).

    Raises ChildFailed when the child exits before it is ready or before the kill, or is not ready in time."""
    with open(stderr_path, "wb") as err:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err,
                                start_new_session=True, text=True)
    seen = threading.Event()

    def drain():       # read every line, so the child never blocks on a full pipe
        for line in proc.stdout:
            if line.startswith(ready):
                seen.set()
        seen.set()     # EOF: the child is gone (or closed stdout); poll() below says which

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    pgid = proc.pid    # start_new_session: the child leads its own process group
    try:
        if not seen.wait(timeout_s):
            raise ChildFailed(f"no line starting with {ready!r} within {timeout_s:.0f} s")
        deadline = time.monotonic() + delay_s
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                break
            time.sleep(min(0.01, max(0.0, deadline - time.monotonic())))
        if proc.poll() is not None:
            raise ChildFailed(f"exited with status {proc.returncode} before the kill"
                              + (f": {_tail(stderr_path)}" if _tail(stderr_path) else ""))
        killed_ns = time.time_ns()
        os.killpg(pgid, signal.SIGKILL)
        proc.wait(timeout=30)
        return killed_ns
    finally:
        if proc.poll() is None:
            try:
                os.killpg(pgid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(timeout=30)
        reader.join(timeout=5)
        proc.stdout.close()


def measure_killed_file(path: Path, killed_ns: int, workdir: Path, replay: bool = True) -> dict:
    """Read a killed recording with the tolerant reader, recover it and (``replay``) re-run its stages."""
    from harvest.recordings.info import file_info
    from harvest.recordings.reader import describe_end, read_messages
    from harvest.recordings.recover import recover

    if not path.is_file():
        raise ChildFailed(f"the killed demo left no file at {path}")
    newest, count = None, 0
    for _, log_time, _ in read_messages(path):
        count += 1
        newest = log_time if newest is None else max(newest, log_time)
    info = file_info(path)
    out = {"file_bytes": path.stat().st_size, "complete": info["complete"],
           "messages_read": count, "info_message_count": info["message_count"],
           "loss_s": None if newest is None else round((killed_ns - newest) / 1e9, 3),
           "loss_by_info_end_s": None if info["end_ns"] is None else round((killed_ns - info["end_ns"]) / 1e9, 3),
           "problems": len(info["problems"]), "end": describe_end(path)}
    rec = recover(path, workdir / f"{path.stem}-recovered.mcap")
    out["recovered"] = {"messages_kept": rec.messages_kept, "chunks_kept": rec.chunks_kept,
                        "chunks_dropped": rec.chunks_dropped, "complete": file_info(rec.dst)["complete"]}
    if replay:
        from harvest.app.stage_replay import replay_stages

        t0 = time.perf_counter()
        report = replay_stages(str(path))
        out["replay"] = {"stage_messages_read": report["stage_messages_read"], "different": report["different"],
                         "seconds": round(time.perf_counter() - t0, 2)}
        out["replayed"] = report["different"] == 0
    return out


def _sigkill(seed: int, fruit: int, kills: int, tmp: Path, progress, step=lambda: None) -> dict:
    rng = np.random.default_rng(seed)
    delays = rng.uniform(*KILL_DELAY_S, size=kills)
    runs = []
    for k in range(kills):
        s, path = seed + k, tmp / f"killed-{k}.mcap"
        run = {"seed": s, "delay_s": round(float(delays[k]), 3)}
        progress(f"sigkill {k + 1}/{kills}: harvest demo --seed {s} --fruit {fruit}, SIGKILL "
                 f"{run['delay_s']:.2f} s after its first '{READY_MARKER}' line")
        try:
            killed_ns = kill_when_ready(_demo_cmd("--seed", str(s), "--fruit", str(fruit), "--record", str(path)),
                                        READY_MARKER, float(delays[k]), tmp / f"killed-{k}.stderr")
            run.update(measure_killed_file(path, killed_ns, tmp))
        except ChildFailed as exc:
            run["error"] = f"demo --seed {s}: {exc}"
        except Exception as exc:   # a file the tolerant reader cannot read is a result, not a crash
            run["error"] = f"demo --seed {s}: reading the killed file: {type(exc).__name__}: {exc}"
        runs.append(run)
        step()
        if "error" in run:
            progress(f"  failed: {run['error']}")
        else:
            progress(f"  loss {run['loss_s']} s, {run['messages_read']} messages read, "
                     f"replay {'reproduced every stage' if run.get('replayed') else 'DIFFERED'} "
                     f"({run['replay']['stage_messages_read']} stage messages)")
    losses = [r["loss_s"] for r in runs if r.get("loss_s") is not None]
    return {"runs": runs,
            "loss_s": {"median": round(float(np.median(losses)), 3) if losses else None,
                       "max": round(float(np.max(losses)), 3) if losses else None},
            "all_replayed": bool(runs) and all(r.get("replayed") is True for r in runs)}


def _run_demo(args: list[str], stderr_path: Path) -> tuple[dict, float, float]:
    """One `harvest demo --json` child: (its JSON, its process wall seconds, its and its children's CPU s)."""
    cpu0, t0 = _cpu_children(), time.perf_counter()
    with open(stderr_path, "wb") as err:
        try:
            done = subprocess.run(_demo_cmd(*args, "--json"), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                  stderr=err, text=True, timeout=DEMO_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise ChildFailed(f"harvest demo {' '.join(args)}: no result within {DEMO_TIMEOUT_S:.0f} s") from None
    wall, cpu = time.perf_counter() - t0, _cpu_children() - cpu0
    lines = done.stdout.strip().splitlines()
    try:
        summary = json.loads(lines[-1]) if lines else None
    except json.JSONDecodeError:
        summary = None
    if done.returncode != 0 or not isinstance(summary, dict):
        tail = _tail(stderr_path)
        raise ChildFailed(f"harvest demo {' '.join(args)} exited with status {done.returncode}"
                          + ("" if isinstance(summary, dict) else ", no JSON summary") + (f": {tail}" if tail else ""))
    return summary, wall, cpu


def _median(values) -> float | None:
    return round(float(np.median(values)), 3) if len(values) else None


def _ratio(a, b) -> float | None:
    return round(a / b, 4) if a is not None and b else None


def _overhead(seed: int, fruit: int, runs: int, tmp: Path, progress, step=lambda: None) -> tuple[dict, Path | None]:
    demo = ["--seed", str(seed), "--fruit", str(fruit)]
    off, on = [], []
    last_file = None
    for r in range(runs):
        order = ("off", "on") if r % 2 == 0 else ("on", "off")
        for which in order:
            progress(f"overhead pair {r + 1}/{runs}: harvest demo --seed {seed} --fruit {fruit} "
                     f"{'--no-record' if which == 'off' else '(recording)'}")
            path = tmp / f"overhead-{r}.mcap"
            extra = ["--no-record"] if which == "off" else ["--record", str(path)]
            summary, wall, cpu = _run_demo(demo + extra, tmp / f"overhead-{r}-{which}.stderr")
            row = {"wall_s": summary["wall_s"], "process_wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
                   "executed": summary["executed"], "fruit_total": summary["fruit_total"],
                   "recording": summary.get("recording")}
            (off if which == "off" else on).append(row)
            if which == "on":
                last_file = path
            step()
            progress(f"  {which}: {row['wall_s']} s wall, {row['cpu_s']} s CPU, {row['executed']}/"
                     f"{row['fruit_total']} executed" + (f", recorder {row['recording']}" if which == "on" else ""))
    w_off, w_on = _median([r["wall_s"] for r in off]), _median([r["wall_s"] for r in on])
    c_off, c_on = _median([r["cpu_s"] for r in off]), _median([r["cpu_s"] for r in on])
    rec = on[-1]["recording"] or {}
    return ({"wall_s_off": w_off, "wall_s_on": w_on, "ratio": _ratio(w_on, w_off),
             "cpu_s_off": c_off, "cpu_s_on": c_on, "cpu_ratio": _ratio(c_on, c_off),
             "process_wall_s_off": _median([r["process_wall_s"] for r in off]),
             "process_wall_s_on": _median([r["process_wall_s"] for r in on]),
             "written": rec.get("written"), "dropped": rec.get("dropped"),
             "pairs": [{"off": a, "on": b} for a, b in zip(off, on)]}, last_file)


def _replay(path: Path, progress, warm: bool) -> dict:
    from harvest.app.stage_replay import replay_stages
    from harvest.recordings.info import file_info

    if not warm:   # load the numba kernels and imports outside the timing (the SIGKILL step does it otherwise)
        progress("replay: warm-up run of perception and mapping")
        replay_stages(str(path), ("perception", "mapping"))
    progress(f"replay: perception and mapping of {path.name}")
    fast = replay_stages(str(path), ("perception", "mapping"))
    progress("replay: every stage")
    t0 = time.perf_counter()
    full = replay_stages(str(path))
    all_s = time.perf_counter() - t0
    return {"duration_s": fast["duration_s"], "perception_s": fast["perception"]["seconds"],
            "mapping_s": fast["mapping"]["seconds"], "real_time_factor": fast["real_time_factor"],
            "scan_s": fast["scan_s"], "scan_real_time_factor": fast["scan_real_time_factor"],
            "all_stages_s": round(all_s, 2), "session_duration_s": round(file_info(path)["duration_s"], 3),
            "frames": fast["perception"]["frames"], "all_stages_different": full["different"],
            "fast_stages_different": fast["different"]}


def run_bench(seed: int = 11, fruit: int = 3, kills: int = 3, overhead_runs: int = 1,
              progress=lambda line: None, steps=None) -> dict:
    """Every measurement of the module docstring; raises ChildFailed when an overhead demo fails.
    ``progress(line)`` narrates; ``steps(done, total)`` counts the demo children run."""
    done = [0]

    def step() -> None:
        done[0] += 1
        if steps is not None:
            steps(done[0], kills + 2 * overhead_runs)

    with tempfile.TemporaryDirectory(prefix="harvest-bench-recording-") as tmp:
        tmp = Path(tmp)
        sigkill = _sigkill(seed, fruit, kills, tmp, progress, step)
        overhead, recorded = _overhead(seed, fruit, overhead_runs, tmp, progress, step)
        warm = any("replay" in r for r in sigkill["runs"])
        replay = _replay(recorded, progress, warm) if recorded is not None else None
    return {"sigkill": sigkill, "overhead": overhead, "replay": replay, "targets": dict(TARGETS),
            "config": {"seed": seed, "fruit": fruit, "kills": kills, "overhead_runs": overhead_runs,
                       "kill_delay_s": list(KILL_DELAY_S), "cores": os.cpu_count()}}


def _verdict(value, target, higher_is_better=False) -> str:
    if value is None:
        return "not measured"
    ok = value >= target if higher_is_better else value <= target
    return "meets" if ok else "MISSES"


def run(args: argparse.Namespace) -> int:
    for name, low in (("fruit", 1), ("kills", 0), ("overhead_runs", 1)):
        if getattr(args, name) < low:
            print(f"harvest bench recording: --{name.replace('_', '-')} must be >= {low}", file=sys.stderr)
            return 2
    from harvest.experiments.progress import eta_progress, narrate

    try:
        out = run_bench(args.seed, args.fruit, args.kills, args.overhead_runs, narrate("bench recording: ", args.json),
                        eta_progress("demo runs", args.json))
    except ChildFailed as exc:
        print(f"harvest bench recording: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(out))
        return 0
    t, k, o, r = out["targets"], out["sigkill"], out["overhead"], out["replay"]
    for run_ in k["runs"]:
        if "error" in run_:
            print(f"sigkill seed {run_['seed']}: FAILED: {run_['error']}")
        else:
            print(f"sigkill seed {run_['seed']} (+{run_['delay_s']:.2f} s): lost {run_['loss_s']} s, "
                  f"{run_['messages_read']} messages read, recover kept {run_['recovered']['messages_kept']}, "
                  f"replay {'identical' if run_.get('replayed') else 'DIFFERENT'} "
                  f"({run_['replay']['stage_messages_read']} stage messages)")
    print(f"SIGKILL loss: median {k['loss_s']['median']} s, max {k['loss_s']['max']} s (target <= "
          f"{t['sigkill_loss_s']} s: {_verdict(k['loss_s']['max'], t['sigkill_loss_s'])}); every killed file "
          f"replayed: {k['all_replayed']}")
    pairs = out["config"]["overhead_runs"]
    print(f"demo wall time (median of {pairs} pair{'s' if pairs > 1 else ''}): {o['wall_s_on']} s recording, "
          f"{o['wall_s_off']} s not, ratio {o['ratio']} "
          f"(target <= {t['overhead_ratio']}: {_verdict(o['ratio'], t['overhead_ratio'])}); "
          f"recorder wrote {o['written']}, dropped {o['dropped']}")
    print(f"demo CPU time (with its controllers): {o['cpu_s_on']} s recording, {o['cpu_s_off']} s not, "
          f"ratio {o['cpu_ratio']}")
    if r is not None:
        print(f"replay: perception {r['perception_s']} s + mapping {r['mapping_s']} s for {r['duration_s']} s of "
              f"session, {r['real_time_factor']}x real time (target >= {t['replay_real_time_factor']}x: "
              f"{_verdict(r['real_time_factor'], t['replay_real_time_factor'], True)}; against the scan's "
              f"{r['scan_s']} s alone {r['scan_real_time_factor']}x); every stage "
              f"{r['all_stages_s']} s ({r['all_stages_different']} different)")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("recording", help="recording's cost and crash safety: SIGKILL loss, overhead, "
                                                "replay speed (issue #12's targets)",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=11, help="seed of the demo row (default 11); kill k uses S+k")
    p.add_argument("--fruit", type=int, default=3, help="fruit per demo (default 3)")
    p.add_argument("--kills", type=int, default=3, help="demos killed with SIGKILL (default 3)")
    p.add_argument("--overhead-runs", type=int, default=1,
                   help="pairs of demos, recording and --no-record, for the overhead (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)
