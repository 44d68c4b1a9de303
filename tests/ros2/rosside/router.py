"""A Zenoh router configured as rmw_zenohd is, for tests (runs in the side venv, zenoh 1.6.2).

rmw_zenohd: mode router, listens on 7447 (here a given loopback port), multicast scouting
off, gossip on without multihop, and ``peers_failover_brokering: false``: it does not relay
between peers, only to and from clients. Prints one ``ready`` line, then routes until killed.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading

import zenoh


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--listen", required=True)
    args = parser.parse_args()
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps([args.listen]))
    cfg.insert_json5("connect/endpoints", "[]")
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "true")
    cfg.insert_json5("scouting/gossip/multihop", "false")
    cfg.insert_json5("routing/router/peers_failover_brokering", "false")
    cfg.insert_json5("timestamping/enabled", '{"router": true, "peer": true, "client": false}')
    session = zenoh.open(cfg)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(json.dumps({"ready": True, "zid": str(session.info.zid())}), flush=True)
    try:
        stop.wait()
    finally:
        session.close()


if __name__ == "__main__":
    main()
