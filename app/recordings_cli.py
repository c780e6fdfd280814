"""`harvest info FILE` and `harvest recover FILE -o OUT`: inspect and repair MCAP recordings.

``info`` prints a table like ``mcap info`` (complete or not, duration, chunks, messages per channel, metadata,
problems with byte offsets); ``recover`` rewrites a truncated or damaged recording into a valid indexed one
keeping every intact chunk, and says what it kept and what it dropped. Both take ``--json``.
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys

NS_PER_S = 1_000_000_000


def _iso(ns) -> str:
    """A log time as ISO 8601 UTC (log times are ns since the Unix epoch)."""
    if ns is None:
        return "-"
    stamp = datetime.datetime.fromtimestamp(ns // NS_PER_S, tz=datetime.timezone.utc)
    return f"{stamp:%Y-%m-%dT%H:%M:%S}.{ns % NS_PER_S:09d}Z ({ns} ns)"


#: A metadata value longer than this (a configuration as JSON) is shortened in the text table; --json has all.
METADATA_TEXT_CHARS = 120


def _short(value: str) -> str:
    return value if len(value) <= METADATA_TEXT_CHARS else \
        f"{value[:METADATA_TEXT_CHARS]}… ({len(value)} chars; --json shows all)"


def _fail(command: str, exc: Exception) -> int:
    """One line on stderr for an error the user caused (bad path, not MCAP, same file); exit status 1."""
    print(f"harvest {command}: {type(exc).__name__}: {exc}", file=sys.stderr)
    return 1


def _info_text(info: dict) -> str:
    """The info dict as an aligned table."""
    rows = [("file", info["file"]), ("size", f"{info['size_bytes']} bytes"),
            ("complete", "yes" if info["complete"] else "no"),
            ("library", info["library"] or "-"), ("duration", f"{info['duration_s']:.3f} s"),
            ("start", _iso(info["start_ns"])), ("end", _iso(info["end_ns"])),
            ("chunks", str(info["chunk_count"]) + (f" ({info['damaged_chunk_count']} damaged)"
                                                   if info["damaged_chunk_count"] else "")),
            ("messages", str(info["message_count"]))]
    lines = [f"{name + ':':<10} {value}" for name, value in rows]
    if info["end"]:
        lines.append(f"{'note:':<10} {info['end']}")
    lines.append(f"channels:  {len(info['channels'])}")
    width = max([len(str(ch["count"])) for ch in info["channels"]] + [1])
    topic_width = max([len(ch["topic"]) for ch in info["channels"]] + [1])
    for ch in info["channels"]:
        lines.append(f"  {ch['count']:>{width}}  {ch['topic']:<{topic_width}}  [{ch['schema']}]")
    lines.append(f"metadata:  {len(info['metadata'])}")
    for name, values in info["metadata"].items():
        lines.append(f"  {name}: " + ", ".join(f"{k}={_short(v)}" for k, v in values.items()))
    if info["attachments"]:
        lines.append(f"attachments: {len(info['attachments'])}")
        for a in info["attachments"]:
            lines.append(f"  {a['name']} [{a['media_type']}] {a['size_bytes']} bytes")
    lines.append(f"problems:  {len(info['problems'])}")
    for p in info["problems"]:
        lines.append(f"  byte {p['offset']}: {p['reason']}")
    return "\n".join(lines)


def cmd_info(args: argparse.Namespace) -> int:
    """Print what a recording holds; exit 1 when it is not MCAP at all (damage is reported, not an error)."""
    from harvest.recordings.info import file_info
    from harvest.recordings.mcap_scan import ScanError

    try:
        info = file_info(args.file, check=args.check)
    except FileNotFoundError:
        raise  # the harvest command prints it as one line
    except (ScanError, OSError) as exc:
        return _fail("info", exc)
    print(json.dumps(info) if args.json else _info_text(info))
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    """Rewrite FILE's intact content to OUT; exit 0 when OUT was written, 1 when FILE is not MCAP at all."""
    from harvest.recordings.mcap_scan import ScanError
    from harvest.recordings.recover import describe, recover

    try:
        report = recover(args.file, args.output)
    except FileNotFoundError:
        raise
    except (ScanError, OSError) as exc:
        return _fail("recover", exc)
    print(json.dumps(report.to_dict()) if args.json else describe(report))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("info", help="what an MCAP recording holds, and any damage",
                              description="Print a recording's channels (messages, topic, schema), duration, "
                                          "chunks, metadata records and problems. A complete file is read from "
                                          "its summary (--check scans it anyway); a truncated or damaged one is "
                                          "scanned record by record, and each problem is named with its byte "
                                          "offset.")
    p.add_argument("file", help="the .mcap recording")
    p.add_argument("--check", action="store_true",
                   help="scan every record and verify every chunk's CRC even when the summary is intact "
                        "(slower: decompresses the whole file)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=cmd_info)

    p = subparsers.add_parser("recover", help="rewrite a truncated or damaged recording into a valid one",
                              description="Copy every intact chunk (CRC verified), every message outside "
                                          "chunks and every metadata record of FILE into OUT, a valid indexed "
                                          "MCAP with zstd chunks, CRCs and a summary; print what was kept and "
                                          "what was dropped (byte offset, length, reason). Exit status 0 when "
                                          "OUT was written, 1 when FILE is not MCAP at all.")
    p.add_argument("file", help="the damaged .mcap recording (read only)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="the recovered file to write")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=cmd_recover)
