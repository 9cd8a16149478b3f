"""Recorded flights as rosbag2 bags in MCAP storage (docs/recording.md).

A bag is what `ros2 bag record -s mcap` makes: a directory with `metadata.yaml` and one `.mcap`
file (zstd-compressed chunks, every schema in it), so `ros2 bag play DIR` and Foxglove open it
(Foxglove the `.mcap` file). The container is written and read with `rosbags`, a maintained
pure-Python rosbag2 library; messages go in and out as the CDR bytes DDS carried, turned into
rclpy messages by rclpy's own (de)serialisation, so a replay sees exactly what the nodes saw.

* `BagRecorder`: a node that subscribes to every topic in the graph (as `ros2 bag record -a`
  does, with the publishers' reliability and durability) and writes each message with its
  receive time (wall clock, as rosbag2 stamps it);
* `read_bag`: the messages of a bag, in receive order, and the bag's custom data (what the demo
  flew: the scenario and the avoider's parameters).
"""

from __future__ import annotations

import importlib
import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from reach_ca.core.base.errors import InvalidInput

__all__ = ["BagRecorder", "Recording", "read_bag", "bag_path", "METADATA_KEY"]

# The custom_data key (metadata.yaml) holding what was flown, as JSON.
METADATA_KEY = "reach_ca"


def _typestore():
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - rosbags is an install requirement
        raise InvalidInput(f"recording needs the rosbags package ({exc}); pip install rosbags") from exc
    return get_typestore(Stores.ROS2_JAZZY)


def _message_class(type_name: str):
    """The rclpy message class of 'pkg/msg/Name'."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def bag_path(path) -> Path:
    """What to open for `path`: a bag directory; for an .mcap file, the bag directory holding it
    (its metadata.yaml has the custom data), else the file alone."""
    p = Path(path)
    if p.is_file() and p.suffix == ".mcap":
        return p.parent if (p.parent / "metadata.yaml").is_file() else p
    if not (p / "metadata.yaml").is_file():
        raise InvalidInput(f"{path}: not a rosbag2 bag (expected a directory with metadata.yaml and an .mcap "
                           "file, as `reach-ca demo --record` and `ros2 bag record -s mcap` write, or an .mcap file)")
    return p


# ----------------------------------------------------------------------------- writing

class BagRecorder:
    """Records every topic of the graph into a new bag at `path` (refused if it exists).

    Not a node of its own: `attach(node)` gives it the node whose graph it watches and on which
    it subscribes (so it shares that node's context and executor). `discover()` subscribes to
    topics not yet recorded; call it until the topics of interest are there (`topics`), and on a
    timer to pick up late ones. `exclude`: a regular expression of topic names not to record.
    `custom`: a JSON-able dict stored under metadata.yaml's custom_data (METADATA_KEY)."""

    def __init__(self, path, exclude: str | None = None, custom: dict | None = None):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        self.path = Path(path)
        if self.path.exists():
            raise InvalidInput(f"{self.path} exists already: a recording is never written over; choose a new name")
        try:
            self.exclude = re.compile(exclude) if exclude else None
        except re.error as exc:
            raise InvalidInput(f"--record-exclude {exclude!r}: not a regular expression ({exc})") from exc
        self._typestore = _typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        # zstd chunks inside the MCAP file ("storage" compression): ros2 bag, Foxglove and rosbags
        # read them natively; the odometry and diagnostics shrink several times.
        self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.set_custom_data(METADATA_KEY, json.dumps(custom or {}, sort_keys=True))
        self._writer.open()
        self._node = None
        self._connections: dict[str, object] = {}
        self._subscriptions = []
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, str] = {}      # topic -> why it is not recorded
        self._closed = False

    @property
    def topics(self) -> set[str]:
        return set(self._connections)

    def attach(self, node) -> "BagRecorder":
        self._node = node
        return self

    def discover(self) -> None:
        """Subscribe to every topic in the graph not yet recorded (nor excluded nor skipped)."""
        if self._closed:
            return
        for topic, _types in self._node.get_topic_names_and_types():
            if topic in self._connections or topic in self.skipped:
                continue
            if self.exclude is not None and self.exclude.search(topic):
                self.skipped[topic] = "excluded"
                continue
            infos = self._node.get_publishers_info_by_topic(topic)
            if not infos:
                continue                                   # only subscribers so far: nothing to record
            # What is recorded is what the publishers send (a subscriber may name another type).
            published = sorted({i.topic_type for i in infos})
            if len(published) != 1:
                self.skipped[topic] = f"publishers of more than one type: {', '.join(published)}"
                continue
            self._subscribe(topic, published[0], infos)

    def _subscribe(self, topic: str, type_name: str, infos) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        if type_name not in self._typestore.fielddefs:
            self.skipped[topic] = f"type {type_name} unknown to the rosbags typestore"
            return
        try:
            cls = _message_class(type_name)
        except (ImportError, AttributeError, ValueError) as exc:
            self.skipped[topic] = f"type {type_name} not importable ({exc})"
            return
        # As ros2 bag record: reliable when every publisher is (a best-effort reader matches any
        # writer, a reliable one only reliable writers), transient local when every publisher is.
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        self._connections[topic] = self._writer.add_connection(
            topic, type_name, typestore=self._typestore, offered_qos_profiles=[_bag_qos(reliable, latched)])
        self.counts[topic] = 0
        self._subscriptions.append(self._node.create_subscription(
            cls, topic, lambda raw, t=topic: self._write(t, raw), qos, raw=True))

    def _write(self, topic: str, raw: bytes) -> None:
        if self._closed:
            return
        self._writer.write(self._connections[topic], time.time_ns(), raw)
        self.counts[topic] += 1

    def close(self) -> None:
        """Stop recording and finish the bag (metadata.yaml, the MCAP summary)."""
        if self._closed:
            return
        self._closed = True
        if self._node is not None:
            for sub in self._subscriptions:
                try:
                    self._node.destroy_subscription(sub)
                except Exception:  # noqa: BLE001 - the node may be gone already; the bag is what matters
                    pass
        self._subscriptions = []
        self._writer.close()

    @property
    def mcap_file(self) -> Path:
        return next(self.path.glob("*.mcap"))


def _bag_qos(reliable: bool, latched: bool):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)  # rosbag2's "default" for the durations
    return Qos(QosHistory.KEEP_LAST, 1 if latched else 10,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


# ----------------------------------------------------------------------------- reading

@dataclass
class Recording:
    """A bag's messages. messages: [(receive time ns, topic, rclpy message)] in receive order;
    types: topic -> type name; custom: what the recorder stored under METADATA_KEY (a dict)."""

    path: Path
    messages: list
    types: dict
    custom: dict = field(default_factory=dict)

    def on(self, topic: str) -> list:
        """[(receive time ns, message)] of one topic."""
        return [(t, m) for t, name, m in self.messages if name == topic]

    @property
    def counts(self) -> dict:
        out: dict = {}
        for _, name, _ in self.messages:
            out[name] = out.get(name, 0) + 1
        return out


def read_bag(path, topics=None) -> Recording:
    """Read a bag written by BagRecorder (or `ros2 bag record -s mcap`); `topics`: only these.
    Every message is deserialised by rclpy into its own message class."""
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader

    directory = bag_path(path)
    try:
        reader = Reader(directory)
        reader.open()
    except Exception as exc:
        raise InvalidInput(f"{path}: cannot read the bag ({type(exc).__name__}: {exc})") from exc
    try:
        wanted = [c for c in reader.connections if topics is None or c.topic in topics]
        classes = {c.topic: _message_class(c.msgtype) for c in wanted}
        messages = [(int(t), c.topic, deserialize_message(bytes(raw), classes[c.topic]))
                    for c, t, raw in reader.messages(connections=wanted)]
        metadata = getattr(reader.storage, "metadata", None)     # a bare .mcap file has none
        custom_text = (getattr(metadata, "custom", None) or {}).get(METADATA_KEY, "{}")
    finally:
        reader.close()
    try:
        custom = json.loads(custom_text)
    except ValueError as exc:
        raise InvalidInput(f"{path}: custom_data {METADATA_KEY!r} is not JSON ({exc})") from exc
    messages.sort(key=lambda m: m[0])
    return Recording(directory, messages, {c.topic: c.msgtype for c in wanted}, custom)
