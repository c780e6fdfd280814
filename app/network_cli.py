"""Commands for a robot network: `harvest keys init` (identities and the secure profile) and
`harvest router` (a Zenoh router for the nodes of a robot, with its access control).

    harvest keys init keys/ --nodes robot,planner,viewer --hosts localhost,127.0.0.1
    harvest router --zenoh-config keys/router.json5
    harvest controllers --zenoh-config keys/robot.json5
    harvest run --zenoh-config keys/planner.json5 ...
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

PROFILE_README = """# harvest secure profile

Made by `harvest keys init`. Every node connects to the router over mutual TLS with its own certificate
(common name = node name); the router's access control (router.json5, `access_control`) lets

* controllers ({controllers}) serve goals and publish controller states, feedback, results and health;
* commanders ({commanders}) send goals, cancels, heartbeats and e-stop resets;
* stage nodes ({stages}) publish stage data (frames, clouds, maps, plans, trajectories);
* viewers ({viewers}) only subscribe;
* every node put the e-stop; nothing else is allowed.

Start the router first, then the nodes, each with its own file:

    harvest router --zenoh-config {dir}/router.json5
    harvest controllers --zenoh-config {dir}/robot.json5

`ca.key` signs new certificates: keep it off the robot. `*.key` files are readable by their owner only.
"""


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


def cmd_keys(args: argparse.Namespace) -> int:
    from harvest.bridge.identity import NODE_NAME_RE, IdentityError, create_identities
    from harvest.bridge.secure_profile import Roles, write_profile

    nodes = _names(args.nodes)
    commanders, controllers, viewers = _names(args.commanders), _names(args.controllers), _names(args.viewers)
    try:
        bad = [n for n in nodes if not NODE_NAME_RE.fullmatch(n)]
        if bad or not nodes:
            raise IdentityError(f"node names must match {NODE_NAME_RE.pattern} (got {bad or 'none'})")
        if "router" in nodes:
            raise IdentityError("'router' is the router's own identity; do not list it in --nodes")
        missing = [n for n in (*commanders, *controllers, *viewers) if n not in nodes]
        if missing:
            raise IdentityError(f"roles name nodes not in --nodes: {missing}")
        hosts = _names(args.hosts)
        ca, identities = create_identities(Path(args.dir).resolve(), ["router", *nodes], hosts, args.days)
    except IdentityError as exc:
        print(f"harvest keys init: {exc}", file=sys.stderr)
        return 2
    stages = tuple(n for n in nodes if n not in (*commanders, *controllers, *viewers))
    roles = Roles(tuple(controllers), tuple(commanders), tuple(viewers), stages)
    files = write_profile(Path(args.dir).resolve(), ca, identities, roles, hosts[0], args.port)
    (Path(args.dir) / "README.md").write_text(PROFILE_README.format(
        controllers=", ".join(controllers) or "none", commanders=", ".join(commanders) or "none",
        stages=", ".join(stages) or "none", viewers=", ".join(viewers) or "none", dir=args.dir))
    summary = {"ca": str(ca), "nodes": {n: {"certificate": str(i.certificate), "key": str(i.private_key)}
                                        for n, i in identities.items()},
               "configs": [str(f) for f in files],
               "roles": {"controllers": controllers, "commanders": commanders, "stages": list(stages),
                         "viewers": viewers}}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"certificate authority {ca}; {len(identities)} identities; configs: "
              + ", ".join(Path(f).name for f in files))
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """A Zenoh router until SIGINT/SIGTERM (its config: --zenoh-config, e.g. the secure profile's)."""
    import zenoh

    from harvest.app.serving import until_signalled
    from harvest.bridge.zenoh_config import zenoh_config_from_args

    args.mode = "router"
    conf = zenoh_config_from_args(args)
    # Leaving both blocks closes the session, then marks args for cli.exit_now.
    with until_signalled(args) as stop, zenoh.open(conf) as session:
        print(json.dumps({"router": str(session.info.zid())}), flush=True)
        stop.wait()
    return 0


def register(subparsers) -> None:
    from harvest.bridge.zenoh_config import add_zenoh_arguments

    p = subparsers.add_parser("keys", help="identities for the secure profile (a CA, a certificate per node)")
    sub = p.add_subparsers(dest="keys_action", required=True)
    k = sub.add_parser("init", help="a certificate authority, one certificate per node and the profile's configs",
                       description="Write a CA, a certificate and key per node (common name = node name), "
                                   "router.json5 with mutual TLS and access control, and <node>.json5 for "
                                   "every node, into DIR.")
    k.add_argument("dir", help="directory for the keys and configs (must not hold a CA yet)")
    k.add_argument("--nodes", required=True, help="node names, e.g. robot,planner,viewer,camera")
    k.add_argument("--commanders", default="planner", help="nodes that may command the controllers (default planner)")
    k.add_argument("--controllers", default="robot", help="nodes that run the controllers (default robot)")
    k.add_argument("--viewers", default="viewer", help="nodes that may only subscribe (default viewer)")
    k.add_argument("--hosts", default="localhost,127.0.0.1",
                   help="DNS names or IPs the router is reached at; the first is its endpoint (default localhost,127.0.0.1)")
    k.add_argument("--port", type=int, default=7447, help="the router's TLS port (default 7447)")
    k.add_argument("--days", type=int, default=365, help="certificate lifetime (default 365)")
    k.add_argument("--json", action="store_true", help="print one JSON object")
    k.set_defaults(func=cmd_keys)

    p = subparsers.add_parser("router", help="a Zenoh router for a robot network",
                              description="Run a Zenoh router (router mode) until interrupted; give it the secure "
                                          "profile's router.json5 with --zenoh-config.")
    add_zenoh_arguments(p)
    p.set_defaults(func=cmd_router)
