"""The shipped access-control lists against the bus contract: an operator may use every key the
daemon takes. A key added to the contract and not to the ACLs works on an open bus and fails
on every secured one (`tune/alive` had been left out: each experiment was aborted after 1 s)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from robotd.contract import INPUTS

ACLS = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
ROBOT = {"robot-mtls.json5": "bot", "robot-usrpwd.json5": "bot", "fleet-router.json5": "*"}


def _rules(name: str) -> dict[str, list[str]]:
    acl = json.loads(zenoh.Config.from_file(str(ACLS / name)).get_json("access_control"))
    assert acl["default_permission"] == "deny"
    policy = next(p for p in acl["policies"] if p["subjects"] == ["operators"])
    rules = {r["id"]: r for r in acl["rules"] if r["id"] in policy["rules"]}
    return {flow: sorted({k for r in rules.values() if flow in r["flows"]
                          and r["permission"] == "allow" for k in r["key_exprs"]})
            for flow in ("ingress", "egress")}


@pytest.mark.parametrize("name", sorted(ROBOT))
def test_operators_may_use_every_key_the_daemon_takes(name: str) -> None:
    rules = _rules(name)
    wanted = [f"robot/{ROBOT[name]}/{key}" for key in (*INPUTS, "config")]
    for flow in ("ingress", "egress"):  # the put in, the daemon's declaration back out
        missing = [k for k in wanted if k not in rules[flow]]
        assert not missing, f"{name}: operators' {flow} rules lack {missing}"
