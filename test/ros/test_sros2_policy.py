"""The shipped SROS2 policy (config/sros2/reach_ca.policy.xml) says who may talk to whom, and it
matches what the nodes really do.

The DDS security plugins are not in the wheels used here, so enforcement itself cannot be tested
on this install (docs/ros.md says so). What is tested: the policy's claims (only the avoider may
publish control_set, only the mpc cmd, only the sim odom and intruders, ...), and that every
topic and service the three running nodes have in the ROS graph is allowed for their enclave,
and every topic allowed is one they use: a node that gained a topic, or a policy that kept a
stale one, fails here instead of failing (or leaking) on a secured vehicle.
"""

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

POLICY = Path(__file__).resolve().parents[2] / "config" / "sros2" / "reach_ca.policy.xml"
NODES = ("avoider", "sim", "mpc")


def _resolve(name: str, ns: str, node: str) -> str:
    if name.startswith("~"):
        return f"{ns.rstrip('/')}/{node}{name[1:]}"
    if name.startswith("/"):
        return name
    return f"{ns.rstrip('/')}/{name}"


def _rules() -> dict:
    """enclave path -> {'node': name, 'publish': set, 'subscribe': set, 'reply': set, 'request': set}."""
    root = ET.parse(POLICY).getroot()
    assert root.tag == "policy" and root.get("version") == "0.2.0"
    out = {}
    for enclave in root.find("enclaves"):
        (profile,) = enclave.find("profiles")
        ns, node = profile.get("ns"), profile.get("node")
        rules = {"node": node, "publish": set(), "subscribe": set(), "reply": set(), "request": set()}
        for group in profile:
            for kind in ("publish", "subscribe", "reply", "request"):
                if group.get(kind) == "ALLOW":
                    rules[kind] |= {_resolve(e.text.strip(), ns, node) for e in group}
                assert group.get(kind) in (None, "ALLOW"), "the policy only allows; DDS denies the rest"
        out[enclave.get("path")] = rules
    return out


def test_the_policy_gives_each_command_topic_one_publisher():
    rules = _rules()
    assert {f"/reach_ca/{n}" for n in NODES} <= set(rules)

    def publishers(topic: str) -> list:
        return sorted(p for p, r in rules.items() if topic in r["publish"])

    assert publishers("/control_set") == ["/reach_ca/avoider"]
    assert publishers("/control_set/shape") == ["/reach_ca/avoider"]
    assert publishers("/control_set/feedback") == ["/reach_ca/avoider"]
    assert publishers("/cmd") == ["/reach_ca/mpc"]
    assert publishers("/intruders") == ["/reach_ca/sim"]
    assert publishers("/odom") == ["/reach_ca/sim"]
    assert publishers("/clock") == ["/reach_ca/sim"]
    # the monitor reads but publishes nothing a node acts on
    assert rules["/reach_ca/monitor"]["publish"] <= {"/rosout", "/parameter_events"}


@pytest.mark.dds
def test_every_endpoint_of_the_running_nodes_is_allowed_and_nothing_else(inprocess_loop, scenario_path):
    loop = inprocess_loop(scenario_path("head_on"))
    loop.step()
    rules = _rules()
    looker = loop.sim
    problems = []
    for name in NODES:
        r = rules[f"/reach_ca/{name}"]
        graph = {
            "publish": {t for t, _ in looker.get_publisher_names_and_types_by_node(name, "/")},
            "subscribe": {t for t, _ in looker.get_subscriber_names_and_types_by_node(name, "/")},
            "reply": {s for s, _ in looker.get_service_names_and_types_by_node(name, "/")},
        }
        # The sim publishes /clock only with publish_clock (off in process); the rest must be used.
        optional = {"/clock"} if name == "sim" else set()
        for kind, used in graph.items():
            for extra in sorted(used - r[kind]):
                problems.append(f"{name} {kind}es {extra}, which the policy does not allow")
            for stale in sorted(r[kind] - used - optional):
                problems.append(f"the policy allows {name} to {kind} {stale}, which it does not")
    assert not problems, "\n".join(problems)
