"""ROS 2 on DDS without ROS: message types named as ROS 2 names them, topics, QoS and discovery settings.

- **Types.** Every message type the bag reader knows (:func:`~scl_framework.sources.bag_types.build_typestore`:
  ROS 2 Humble's standard types and the tracker types shipped in ``ros_msgs/``) becomes a
  cyclonedds ``IdlStruct`` generated from its field definitions, named as rosidl names its DDS
  type (``std_msgs::msg::dds_::Header_``), fields in order, final extensibility, plain CDR
  (XCDR1): what ROS 2's Cyclone DDS and Fast DDS middlewares put on the wire. Nothing is
  generated from data: the definitions are the shipped ones.
- **Topics.** A ROS topic ``/x`` is the DDS topic ``rt/x``.
- **QoS** (:func:`qos`): ROS 2's defaults (reliable, volatile, keep last 10); ``latched``
  (transient local, keep last 1: map_server's map and ``/tf_static``); ``tf`` (keep last 100, as
  tf2's broadcaster and listener).
- **Discovery** (:func:`domain_config`): ``ROS_DOMAIN_ID`` (or ``--domain-id``), and as ROS 2
  nodes do, ``ROS_LOCALHOST_ONLY=1`` or ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the loopback
  interface only, as rmw_cyclonedds configures it), ``ROS_STATIC_PEERS`` (unicast peers); a
  ``CYCLONEDDS_URI`` the user set is appended, so its settings win.
"""
from __future__ import annotations

import os
from functools import lru_cache
from typing import Any, Mapping
from xml.sax.saxutils import quoteattr

from scl_framework.core.errors import UserError

MAX_DOMAIN_ID = 232
"""The largest domain id ROS 2 allows (DDS's default port mapping)."""
RANGES = ("SUBNET", "LOCALHOST", "SYSTEM_DEFAULT", "OFF")
_LOOPBACK = '<General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces></General>'


def dds_topic(ros_topic: str) -> str:
    """``/scl/predictions`` -> ``rt/scl/predictions``."""
    return "rt/" + ros_topic.lstrip("/")


def ros_topic(dds_name: str) -> str | None:
    """``rt/scl/predictions`` -> ``/scl/predictions``; None for a topic that is not a ROS topic."""
    return "/" + dds_name[3:] if dds_name.startswith("rt/") else None


def dds_type_name(ros_type: str) -> str:
    """``std_msgs/msg/Header`` -> ``std_msgs::msg::dds_::Header_``."""
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def ros_type_name(dds_name: str) -> str | None:
    """``std_msgs::msg::dds_::Header_`` -> ``std_msgs/msg/Header``; None for another naming."""
    parts = dds_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        return None
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


@lru_cache(maxsize=1)
def _store() -> Any:
    from scl_framework.sources.bag_types import build_typestore

    return build_typestore(False, {})


_TYPES: dict[str, Any] = {}


def message_type(ros_type: str) -> Any:
    """The cyclonedds class of a ROS 2 message type (``nav_msgs/msg/OccupancyGrid``), its fields
    those of the type, keyword-constructed like the rosbags classes."""
    if ros_type not in _TYPES:
        from cyclonedds.idl import make_idl_struct

        definitions = _store().fielddefs
        if ros_type not in definitions:
            raise UserError(f"unknown ROS 2 message type {ros_type}")
        fields = {name: _field_type(node) for name, node in definitions[ros_type][1]}
        _TYPES[ros_type] = make_idl_struct(ros_type.split("/")[-1], dds_type_name(ros_type), fields)
    return _TYPES[ros_type]


def _field_type(node: tuple) -> Any:
    from cyclonedds.idl import types
    from rosbags.typesys.base import Nodetype

    kind, spec = node
    if kind == Nodetype.NAME:
        return message_type(spec)
    if kind == Nodetype.BASE:
        name, bound = spec
        if name == "string":
            return types.bounded_str[bound] if bound else str
        return bool if name == "bool" else getattr(types, {"byte": "uint8", "char": "uint8"}.get(name, name))
    inner, size = spec
    if kind == Nodetype.ARRAY:
        return types.array[_field_type(inner), size]
    return types.sequence[_field_type(inner), size] if size else types.sequence[_field_type(inner)]


def to_dds(message: Any, ros_type: str) -> Any:
    """A rosbags message object (of a bag, or built as :mod:`~scl_framework.sources.bag_write` builds
    them) -> the same message as a cyclonedds object, field by field."""
    cls = message_type(ros_type)
    values = {}
    for name, (kind, spec) in _store().fielddefs[ros_type][1]:
        values[name] = _convert(getattr(message, name), kind, spec)
    return cls(**values)


def _convert(value: Any, kind: Any, spec: Any) -> Any:
    from rosbags.typesys.base import Nodetype

    if kind == Nodetype.NAME:
        return to_dds(value, spec)
    if kind == Nodetype.BASE:
        return value
    (inner_kind, inner_spec), _ = spec
    if inner_kind == Nodetype.BASE:
        return value.tolist() if hasattr(value, "tolist") else list(value)  # numpy: rosbags' numeric fields
    return [_convert(v, inner_kind, inner_spec) for v in value]


def stamp(ns: int) -> Any:
    """``builtin_interfaces/Time`` of ``ns`` nanoseconds."""
    return message_type("builtin_interfaces/msg/Time")(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def stamp_ns(time: Any) -> int:
    return int(time.sec) * 1_000_000_000 + int(time.nanosec)


def qos(kind: str = "default") -> Any:
    """The QoS of a reader or writer (module docstring): ``default``, ``latched`` or ``tf``."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    durable = kind == "latched"
    depth = {"default": 10, "latched": 1, "tf": 100}[kind]
    return Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
               Policy.Durability.TransientLocal if durable else Policy.Durability.Volatile,
               Policy.History.KeepLast(depth), Policy.DataRepresentation(use_cdrv0_representation=True))


def domain_id(given: int | None = None, env: Mapping[str, str] | None = None) -> int:
    """``given`` (``--domain-id``), else ``ROS_DOMAIN_ID``, else 0; checked (one-line error)."""
    env = os.environ if env is None else env
    text = str(given) if given is not None else env.get("ROS_DOMAIN_ID", "").strip() or "0"
    try:
        value = int(text)
    except ValueError:
        raise UserError(f"ROS_DOMAIN_ID: expected a number 0-{MAX_DOMAIN_ID}, got '{text}'") from None
    if not 0 <= value <= MAX_DOMAIN_ID:
        raise UserError(f"domain id must be 0-{MAX_DOMAIN_ID} (ROS 2's range), got {value}")
    return value


def domain_config(env: Mapping[str, str] | None = None) -> str:
    """The Cyclone DDS configuration of ROS 2's discovery settings in ``env`` (module docstring):
    XML fragments joined by commas, the user's ``CYCLONEDDS_URI`` last; "" for Cyclone's defaults."""
    env = os.environ if env is None else env
    scope = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip().upper() or "SUBNET"
    if env.get("ROS_LOCALHOST_ONLY", "").strip() == "1":
        scope = "LOCALHOST"
    if scope not in RANGES:
        raise UserError(f"ROS_AUTOMATIC_DISCOVERY_RANGE: expected one of {', '.join(RANGES)}, got '{scope}'")
    if scope == "OFF":
        raise UserError("ROS_AUTOMATIC_DISCOVERY_RANGE=OFF: this node would hear no other node; "
                        "use LOCALHOST, SUBNET or ROS_STATIC_PEERS")
    parts = []
    if scope == "LOCALHOST":
        parts.append(_LOOPBACK)
    peers = [p.strip() for p in env.get("ROS_STATIC_PEERS", "").split(";") if p.strip()]
    if peers and scope != "SYSTEM_DEFAULT":
        parts.append("<Discovery><Peers>" + "".join(f"<Peer address={quoteattr(p)}/>" for p in peers)
                     + "</Peers></Discovery>")
    fragments = [f'<CycloneDDS><Domain Id="any">{"".join(parts)}</Domain></CycloneDDS>'] if parts else []
    user = env.get("CYCLONEDDS_URI", "").strip()
    return ",".join(fragments + ([user] if user else []))


class Participant:
    """A DDS domain participant joined with ROS 2's discovery settings (:func:`domain_config`), and
    its topics; ``writer(topic, type)`` / ``reader(topic, type)`` with :func:`qos`."""

    def __init__(self, domain: int | None = None, env: Mapping[str, str] | None = None) -> None:
        from cyclonedds.domain import Domain, DomainParticipant

        self.domain_id = domain_id(domain, env)
        config = domain_config(env)
        self._domain = Domain(self.domain_id, config) if config else None  # kept: the domain lives with it
        self.participant = DomainParticipant(self.domain_id)
        self._topics: dict[str, Any] = {}

    def topic(self, ros_topic_name: str, ros_type: str) -> Any:
        from cyclonedds.topic import Topic

        if ros_topic_name not in self._topics:
            self._topics[ros_topic_name] = Topic(self.participant, dds_topic(ros_topic_name), message_type(ros_type))
        return self._topics[ros_topic_name]

    def writer(self, ros_topic_name: str, ros_type: str, kind: str = "default") -> Any:
        from cyclonedds.pub import DataWriter

        return DataWriter(self.participant, self.topic(ros_topic_name, ros_type), qos(kind))

    def reader(self, ros_topic_name: str, ros_type: str, kind: str = "default") -> Any:
        from cyclonedds.sub import DataReader

        return DataReader(self.participant, self.topic(ros_topic_name, ros_type), qos(kind))
