"""Shared helpers of the daemon tests: free loopback ports, a client Zenoh session."""

from __future__ import annotations

import json

import zenoh

from tests.conftest import pick_free_port

free_port = pick_free_port  # the one loopback port picker, under the name these tests use


def client_config(endpoint: str) -> zenoh.Config:
    """A client session to one loopback endpoint; no scouting of any kind."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("listen/endpoints", "[]")
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    return cfg
