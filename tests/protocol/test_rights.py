"""Rights per world (protocol.rights): who may publish what with sim's world and with the world outside."""

from __future__ import annotations

import json

import pytest

import protocol.scenario as scen
from agents.node import AgentNode
from deploy.credentials import make_acl
from fusion.node import FusionNode
from protocol.keys import key_matches
from protocol.messages import DeclaredEvent, Envelope, SensorReport, Sighting
from protocol.rights import RightsError, game_processes, identity_name, process_name, rights, source_problem
from protocol.strategies import STRATEGIES


def _report(sid: int) -> SensorReport:
    return SensorReport(sensor_id=sid, t_s=1.0, scan=1, sightings=(
        Sighting(frame="aoi", pos=(1.0, 2.0), cov_m2=(1.0, 0.0, 0.0, 1.0), label="", confidence=1.0),))


def _claim(sid: int, kind: str = "capture") -> DeclaredEvent:
    return DeclaredEvent(t_s=1.0, kind=kind, track_id=3, sensor_id=sid, x_m=0.0, y_m=0.0, distance_m=0.0,
                         confirmed=False)


def test_who_publishes_what_in_each_world() -> None:
    assert "sensor/*/observation" in rights("sim").publish and "world/*" in rights("sim").publish
    ext = rights("sim", "external").publish
    assert "sensor/*/observation" not in ext and "world/truth" not in ext and "world/event" in ext
    assert rights("detector3", "external").publish == ("sensor/3/observation",)
    assert rights("detector3").publish == () and rights("detector3").subscribe == ()
    assert "sensor/3/capture" in rights("sensor/3", "external").publish
    assert "sensor/3/capture" not in rights("sensor/3").publish
    assert "fusion/escape" in rights("fusion", "external").publish and "fusion/escape" not in rights("fusion").publish
    assert "sensor/*/capture" in rights("fusion", "external").subscribe
    with pytest.raises(ValueError):
        rights("fusion", "mars")


def test_detector_identities() -> None:
    assert identity_name("detector12") == "detector-12" and process_name("detector-12") == "detector12"
    assert game_processes([0, 1], [1]) == ["sim", "fusion", "viz", "sensor/0", "sensor/1", "bridge1"]
    assert game_processes([0, 1], [1], "external")[-2:] == ["detector0", "detector1"]
    with pytest.raises(RightsError):
        rights("detector")


@pytest.mark.parametrize(("rel", "env", "ok"), [
    ("sensor/3/observation", Envelope(_report(3), "detector3", 1), True),
    ("sensor/3/observation", Envelope(_report(3), "detector4", 1), False),    # another sensor's detector
    ("sensor/3/observation", Envelope(_report(3), "sensor/3", 1), False),     # the agent does not see for itself
    ("sensor/3/observation", Envelope(_report(4), "detector3", 1), False),    # about another sensor
    ("sensor/3/capture", Envelope(_claim(3), "sensor/3", 1), True),
    ("sensor/3/capture", Envelope(_claim(4), "sensor/3", 1), False),
    ("sensor/3/capture", Envelope(_claim(3), "detector3", 1), False),         # a camera does not capture
    ("fusion/escape", Envelope(_claim(-1, "escape"), "fusion", 1), True),
    ("fusion/escape", Envelope(_claim(-1, "escape"), "sensor/3", 1), False),
])
def test_the_receivers_check_sources(rel: str, env: Envelope, ok: bool) -> None:
    assert (source_problem(rel, env) is None) == ok


def test_the_acl_is_made_for_one_world() -> None:
    procs_ext = game_processes([0, 3], [3], "external")
    ext = json.dumps(make_acl("g", procs_ext, ["router"], "external"))
    sim = json.dumps(make_acl("g", game_processes([0, 3], [3]), ["router"]))
    assert "detector-3" in ext and "mtt/g/sensor/3/observation" in ext and "mtt/g/fusion/escape" in ext
    assert "detector-3" not in sim and "mtt/g/fusion/escape" not in sim and "sensor/3/capture" not in sim


@pytest.mark.parametrize("world", ["sim", "external"])
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_every_node_may_subscribe_to_what_it_listens_to(strategy: str, world: str) -> None:
    """A subscription the ACL does not grant is silently empty in a secure game (memory-greedy's peer plans were)."""
    sc = scen.load("small")
    nodes = [(f"sensor/{s.id}", AgentNode(sc, s.id, seed=1, strategy=strategy, world=world)) for s in sc.sensors]
    nodes.append(("fusion", FusionNode(sc, strategy, world=world)))
    for process, node in nodes:
        granted = rights(process, world).subscribe
        for sub in node.subscriptions():
            # a granted expression covers a subscription when it equals it, or matches it (one key)
            assert any(g == sub or ("*" not in sub and key_matches(g, sub)) for g in granted), (process, sub)
