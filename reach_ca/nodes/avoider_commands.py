"""The avoider's input path for the commands flown: it subscribes to `cmd`, the topic the mpc
publishes and the vehicle (the sim, a flight stack's bridge) flies, so its wind estimator
(core.online.wind) predicts the velocity from the inputs that were really flown.

Each message (interface.contract.COMMAND_TYPES of the level, decoded by
interface.convert.msg_to_command) is taken as flown from its header stamp on, until the next one.
The callback only queues (stamp, u) under the node's lock; the planner thread hands the queue to
the core before it takes the ego estimate (`feed`), so the core is touched by one thread only. A
bad message is rejected like odometry (counted under `rejected cmd <reason>`, logged, never
raised); a command stamped before one already taken is rejected as `stamp_backwards`.
"""

from __future__ import annotations

from reach_ca.core.base.errors import InvalidInput
from reach_ca.interface.contract import CMD_FLOWN_QOS, COMMAND_TYPES
from reach_ca.interface.convert import msg_to_command
from reach_ca.interface.stamps import stamp_to_seconds
from reach_ca.interface.validation import Rejected

__all__ = ["CommandsFlown"]


class CommandsFlown:
    """The `cmd` subscription of one AvoiderNode (`node`) and its queue; see the module docstring."""

    def __init__(self, node):
        self.node = node
        self.pending: list = []
        self.sub = node.create_subscription(COMMAND_TYPES[node.level], "cmd", self._on_cmd, CMD_FLOWN_QOS)
        node._cmd_sub = self.sub        # the node destroys it with its other subscriptions

    def _on_cmd(self, msg) -> None:
        node = self.node
        try:
            u, _ = msg_to_command(node.level, msg, node.hover_thrust)
            stamp = stamp_to_seconds(msg.header.stamp)
            if stamp <= 0.0:
                raise Rejected("stamp_zero", f"cmd stamp {stamp} s; expected the time the command is flown from")
        except Exception as exc:  # noqa: BLE001 - nothing may escape a callback
            node._reject("cmd", exc)
            return
        with node._lock:
            self.pending.append((stamp, u))
            node.stats["commands_accepted"] += 1

    def feed(self, core) -> None:
        """Hand the queued commands to the core (planner thread), oldest first."""
        node = self.node
        with node._lock:
            cmds, self.pending = self.pending, []
        for stamp, u in sorted(cmds, key=lambda c: c[0]):
            try:
                core.record_command(stamp, u)
            except InvalidInput as exc:
                node._reject("cmd", Rejected("stamp_backwards", str(exc)))
