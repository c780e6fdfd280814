"""Zenoh session configuration: the embedded default (peer, loopback, no scouting), JSON5 files and
command-line overrides in the manner of zenoh-python's examples.

Embedded default (DESIGN.md, issue #10): peer mode, listening on ``tcp/127.0.0.1`` only (Zenoh's own
default is every interface), multicast scouting off: a node is reachable from this machine only and finds
others only through the endpoints it is given. Gossip stays on, single-hop: it only tells peers already
connected to a node about each other (so two nodes that both connect to a third can talk), it never
probes the network. Anything wider is configured explicitly (``--listen``, ``--connect``, a JSON5 file).
"""
from __future__ import annotations

import argparse
import json
import os
import socket
from typing import Any, Iterable, Sequence

import zenoh

__all__ = ["DEFAULT_MODE", "free_loopback_endpoint", "zenoh_config", "add_zenoh_arguments", "zenoh_config_from_args"]

DEFAULT_MODE = "peer"
#: Where a node listens when nothing says otherwise: loopback, a port of the OS's choosing.
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)




def free_loopback_endpoint() -> str:
    """``tcp/127.0.0.1:<port>`` with a port the OS reports free now (another process could take it first)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp/127.0.0.1:{port}"


def zenoh_config(mode: str | None = None, listen: Sequence[str] | None = None, connect: Sequence[str] | None = None,
                 multicast_scouting: bool | None = None, *, config_file: str | os.PathLike | None = None,
                 overrides: Iterable[str] = ()) -> zenoh.Config:
    """Build a ``zenoh.Config``: a JSON5 file (optional), then these arguments, then ``key:value`` overrides.

    Without a file the embedded default applies: ``mode="peer"``, listening on loopback only
    (``listen=None``; ``listen=[]`` listens nowhere) and multicast scouting off, so nodes find each other
    only through the ``listen``/``connect`` endpoints (e.g. ``tcp/127.0.0.1:7447``). With a file, an
    argument left at None keeps the file's value. ``overrides`` are zenoh-python's ``--cfg``
    strings: ``"connect/endpoints:[\\"tcp/10.0.0.2:7447\\"]"`` (the value is JSON5); they win over all else.
    """
    if config_file is not None:
        try:
            conf = zenoh.Config.from_file(str(config_file))
        except Exception as exc:
            raise ValueError(f"zenoh config file {config_file}: {exc}") from exc
    else:
        conf = zenoh.Config()
        mode = DEFAULT_MODE if mode is None else mode
        multicast_scouting = False if multicast_scouting is None else multicast_scouting
        if listen is None and mode != "client":
            listen = DEFAULT_LISTEN
    settings: list[tuple[str, Any]] = []
    if mode is not None:
        if mode not in ("peer", "client", "router"):
            raise ValueError(f"zenoh mode must be peer, client or router, got {mode!r}")
        settings.append(("mode", mode))
    if listen is not None:
        settings.append(("listen/endpoints", list(listen)))
    if connect is not None:
        settings.append(("connect/endpoints", list(connect)))
    if multicast_scouting is not None:
        settings.append(("scouting/multicast/enabled", bool(multicast_scouting)))
    for key, value in settings:
        _insert(conf, key, json.dumps(value))
    for override in overrides:
        key, sep, value = str(override).partition(":")
        if not sep or not key:
            raise ValueError(f"zenoh config override {override!r} must be 'key:value' (e.g. mode:\"client\")")
        _insert(conf, key, value)
    return conf


def _insert(conf: zenoh.Config, key: str, json5_value: str) -> None:
    try:
        conf.insert_json5(key, json5_value)
    except Exception as exc:
        raise ValueError(f"zenoh config {key}: cannot set {json5_value}: {exc}") from exc


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """The zenoh-python examples' options: --mode, --connect/-e, --listen/-l, --cfg, and the JSON5 file as
    --zenoh-config (the examples' --config; here --config names the stack's own config file)."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--mode", "-m", choices=["peer", "client", "router"], help="zenoh session mode")
    group.add_argument("--connect", "-e", action="append", metavar="ENDPOINT", help="endpoint to connect to")
    group.add_argument("--listen", "-l", action="append", metavar="ENDPOINT", help="endpoint to listen on")
    group.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 configuration file")
    group.add_argument("--cfg", action="append", default=[], metavar="KEY:VALUE",
                       help="configuration override, e.g. --cfg 'connect/endpoints:[\"tcp/127.0.0.1:7447\"]'")
    group.add_argument("--multicast-scouting", action="store_true", default=None,
                       help="discover peers by UDP multicast (off by default)")


def zenoh_config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """zenoh_config from options added by :func:`add_zenoh_arguments`."""
    return zenoh_config(args.mode, args.listen, args.connect, args.multicast_scouting,
                        config_file=args.zenoh_config, overrides=args.cfg)
