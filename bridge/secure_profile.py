"""The secure profile: every node on ``tls/`` endpoints with mutual TLS, through one router whose Zenoh
access control decides, per certificate common name, what each node may send.

Roles (each a set of common names; ``harvest keys init`` writes the files):

* **controllers** (``robot``): serve goals, publish controller states, feedback, results and health, hold
  controller liveliness tokens;
* **commanders** (``planner``): send goals, cancels, heartbeats and e-stop resets, hold commander tokens;
* **stages** (every other node but the viewers: ``camera``, ``perception``, ...): publish stage data
  (frames, clouds, maps, targets, goals, plans, trajectories) and serve stage services (a triggered
  camera's capture, which only commanders may ask for);
* **viewers** (``viewer``): subscribe only;
* everyone authenticated: subscribe to anything, and put the e-stop.

The router denies by default; nodes are clients of it, so every message passes its access control. A
node without a certificate of the profile's CA cannot even connect (mutual TLS).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from harvest.bridge.identity import NodeIdentity

__all__ = ["Roles", "router_config", "node_config", "write_profile", "DEFAULT_PORT"]

DEFAULT_PORT = 7447

#: Data a stage node may publish (robot-relative key expressions).
STAGE_KEYS = ("camera/**", "perception/**", "mapping/**", "planning/**", "control/*/trajectory")
#: What a commander may send: goals (queries), cancels, heartbeats, e-stop resets.
COMMAND_QUERY_KEYS = ("control/*/goal",)
COMMAND_PUT_KEYS = ("control/*/cancel", "control/heartbeat", "control/estop/reset", "control/*/trajectory")
#: Stage services (queryables): a stage node serves them, a commander asks (a triggered camera's capture).
STAGE_SERVICE_KEYS = ("camera/capture",)
#: What the controllers publish.
CONTROLLER_KEYS = ("control/*/state", "control/*/feedback", "control/*/result", "control/*/health")
#: Every message kind of Zenoh 1.10's access control.
DECLARATIONS = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")


@dataclass(frozen=True, slots=True)
class Roles:
    controllers: tuple[str, ...] = ("robot",)
    commanders: tuple[str, ...] = ("planner",)
    viewers: tuple[str, ...] = ("viewer",)
    stages: tuple[str, ...] = field(default=())

    def all(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys((*self.controllers, *self.commanders, *self.stages, *self.viewers)))


def _keys(robot_keys: tuple[str, ...]) -> list[str]:
    return [f"harvest/*/{k}" for k in robot_keys]


def _tls(ca: Path, cert: Path, key: Path) -> dict:
    return {"root_ca_certificate": str(ca), "enable_mtls": True, "verify_name_on_connect": True,
            "listen_certificate": str(cert), "listen_private_key": str(key),
            "connect_certificate": str(cert), "connect_private_key": str(key)}


def access_control(roles: Roles) -> dict:
    """The router's ``access_control`` block for these roles (default: deny)."""
    everyone = list(roles.all())

    def rule(rid, messages, flows, key_exprs):
        return {"id": rid, "messages": list(messages), "flows": list(flows), "permission": "allow",
                "key_exprs": list(key_exprs)}

    rules = [
        rule("subscribe", DECLARATIONS, ["ingress", "egress"], ["harvest/**"]),
        rule("deliver", ("put", "delete", "reply", "liveliness_token"), ["egress"], ["harvest/**"]),
        rule("deliver-queries", ("query", "declare_queryable"), ["egress"], ["harvest/**"]),
        rule("estop", ("put",), ["ingress"], ["harvest/*/control/estop"]),
        rule("stage-data", ("put",), ["ingress"], _keys(STAGE_KEYS)),
        rule("stage-services", ("declare_queryable", "reply"), ["ingress"], _keys(STAGE_SERVICE_KEYS)),
        rule("stage-requests", ("query",), ["ingress"], _keys(STAGE_SERVICE_KEYS)),
        rule("commands", ("query",), ["ingress"], _keys(COMMAND_QUERY_KEYS)),
        rule("command-puts", ("put",), ["ingress"], _keys(COMMAND_PUT_KEYS)),
        rule("commander-tokens", ("liveliness_token",), ["ingress"], ["harvest/*/alive/commander/*"]),
        rule("serve-goals", ("declare_queryable", "reply"), ["ingress"], _keys(COMMAND_QUERY_KEYS)),
        rule("controller-reports", ("put",), ["ingress"], _keys(CONTROLLER_KEYS)),
        rule("controller-tokens", ("liveliness_token",), ["ingress"], ["harvest/*/alive/controller/*"]),
    ]
    subjects = [{"id": name, "cert_common_names": [name]} for name in everyone]

    def policy(rules_, names):
        return {"rules": list(rules_), "subjects": list(names)} if names else None

    policies = [p for p in (
        policy(["subscribe", "deliver", "deliver-queries", "estop"], everyone),
        policy(["stage-data", "stage-services"], [*roles.stages, *roles.commanders, *roles.controllers]),
        policy(["commands", "stage-requests", "command-puts", "commander-tokens"], roles.commanders),
        policy(["serve-goals", "controller-reports", "controller-tokens"], roles.controllers),
    ) if p]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_config(ca: Path, router: NodeIdentity, roles: Roles, listen: list[str]) -> dict:
    return {"mode": "router", "listen": {"endpoints": listen},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tls": _tls(ca, router.certificate, router.private_key)}},
            "access_control": access_control(roles)}


def node_config(ca: Path, node: NodeIdentity, connect: list[str]) -> dict:
    return {"mode": "client", "connect": {"endpoints": connect},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tls": _tls(ca, node.certificate, node.private_key)}}}


def write_profile(directory: Path, ca: Path, identities: dict[str, NodeIdentity], roles: Roles,
                  router_host: str, port: int = DEFAULT_PORT) -> list[Path]:
    """``router.json5`` and one ``<node>.json5`` per node, next to the keys; returns the files."""
    endpoint = f"tls/{router_host}:{port}"
    written = []
    path = directory / "router.json5"
    path.write_text("// harvest secure profile: the router (mTLS, access control; see README.md here)\n"
                    + json.dumps(router_config(ca, identities["router"], roles, [endpoint]), indent=2) + "\n")
    written.append(path)
    for name, ident in identities.items():
        if name == "router":
            continue
        path = directory / f"{name}.json5"
        path.write_text(f"// harvest secure profile: node {name}, a client of the router at {endpoint}\n"
                        + json.dumps(node_config(ca, ident, [endpoint]), indent=2) + "\n")
        written.append(path)
    return written
