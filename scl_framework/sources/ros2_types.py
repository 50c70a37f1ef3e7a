"""ROS 2 on DDS without ROS: message types named as ROS 2 names them, topics, QoS and discovery settings.

- **Types.** Messages are the bag reader's (:func:`~scl_framework.sources.bag_types.build_typestore`:
  ROS 2 Humble's standard types and the tracker types shipped in ``ros_msgs/``): rosbags objects,
  written and read as plain CDR (XCDR1) by rosbags' generated code, what ROS 2's Cyclone DDS and
  Fast DDS middlewares put on the wire; the ``TrackedPersons`` of a tracker are read with the bag
  reader's numpy decoder. A topic's DDS type is a cyclonedds ``IdlStruct`` generated from the same
  field definitions, named as rosidl names its DDS type (``std_msgs::msg::dds_::Header_``, fields in
  order, final extensibility), so that ROS 2 nodes match it. The samples pass the binding's own C
  calls as bytes (:class:`Writer`, :class:`Reader`): its Python (de)serializer took ~25 ms for one
  frame's predictions. Nothing is generated from data: the definitions are the shipped ones.
- **Topics.** A ROS topic ``/x`` is the DDS topic ``rt/x``.
- **QoS** (:func:`qos`): ROS 2's defaults (reliable, volatile, keep last 10); ``latched``
  (transient local, keep last 1: map_server's map and ``/tf_static``); ``tf`` (keep last 100, as
  tf2's broadcaster and listener); ``deep`` (ROS 2's defaults, keep last 100: a reader that must not
  lose a burst, such as the tracker's 5 s at 20 Hz while the learner is briefly slower).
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


def store() -> Any:
    """The type store of every message here (the bag reader's ROS 2 one)."""
    return _store()


def new(ros_type: str, **values: Any) -> Any:
    """A rosbags message of ``ros_type`` with ``values``, every other field at its zero (nested
    messages too, shared: a message built here is written, never changed)."""
    fields = {}
    for name, node in _store().fielddefs[ros_type][1]:
        fields[name] = values.pop(name) if name in values else _zero(node)
    if values:
        raise TypeError(f"{ros_type} has no field {', '.join(values)}")
    return _store().types[ros_type](**fields)


_ZEROS: dict[str, Any] = {}
_NUMPY = {"byte": "uint8", "char": "uint8"}


def _zero(node: tuple) -> Any:
    import numpy as np
    from rosbags.typesys.base import Nodetype

    kind, spec = node
    if kind == Nodetype.NAME:
        if spec not in _ZEROS:
            _ZEROS[spec] = new(spec)
        return _ZEROS[spec]
    if kind == Nodetype.BASE:
        return {"string": "", "bool": False, "float32": 0.0, "float64": 0.0}.get(spec[0], 0)
    (inner_kind, inner_spec), size = spec
    count = size if kind == Nodetype.ARRAY else 0
    if inner_kind == Nodetype.BASE and inner_spec[0] != "string":
        return np.zeros(count, _NUMPY.get(inner_spec[0], inner_spec[0]))
    return [_zero((inner_kind, inner_spec)) for _ in range(count)]


def stamp(ns: int) -> Any:
    """``builtin_interfaces/Time`` of ``ns`` nanoseconds."""
    return _store().types["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def stamp_ns(time: Any) -> int:
    return int(time.sec) * 1_000_000_000 + int(time.nanosec)


class Writer:
    """A DDS writer of one topic: ``write(message)`` (a rosbags object) or ``write(bytes)`` (CDR)."""

    def __init__(self, writer: Any, ros_type: str) -> None:
        self.writer, self.ros_type = writer, ros_type

    def write(self, message: Any) -> None:
        from cyclonedds._clayer import ddspy_write
        from cyclonedds.core import DDSException

        data = bytes(message) if isinstance(message, (bytes, bytearray, memoryview)) else bytes(
            _store().serialize_cdr(message, self.ros_type))
        result = ddspy_write(self.writer._ref, data.ljust((len(data) + 3) & ~3, b"\0"))
        if result < 0:
            raise DDSException(result, f"writing {self.ros_type}")

    def matched(self) -> int:
        """How many readers it is matched with."""
        return len(self.writer.get_matched_subscriptions())

    def wait_for_acks(self, seconds: float) -> None:
        from cyclonedds.util import duration

        self.writer.wait_for_acks(duration(seconds=seconds))


class Reader:
    """A DDS reader of one topic: ``take()`` -> ``[(CDR bytes, source timestamp ns)]`` of its valid
    samples, decoded by the caller (:meth:`decode`: as a rosbags message)."""

    def __init__(self, reader: Any, ros_type: str) -> None:
        self.reader, self.ros_type = reader, ros_type

    def take(self, most: int = 256) -> list[tuple[bytes, int]]:
        from cyclonedds._clayer import ddspy_take
        from cyclonedds.core import DDSException, InstanceState, SampleState, ViewState

        taken = ddspy_take(self.reader._ref, SampleState.Any | ViewState.Any | InstanceState.Any, most)
        if isinstance(taken, int):
            raise DDSException(taken, f"taking {self.ros_type}")
        return [(data, int(info.source_timestamp)) for data, info in taken if info.valid_data]

    def decode(self, data: bytes) -> Any:
        return _store().deserialize_cdr(data, self.ros_type)


def qos(kind: str = "default") -> Any:
    """The QoS of a reader or writer (module docstring): ``default``, ``latched``, ``tf`` or ``deep``."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    durable = kind == "latched"
    depth = {"default": 10, "latched": 1, "tf": 100, "deep": 100}[kind]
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
    its topics; ``writer(topic, type)`` / ``reader(topic, type)`` with :func:`qos`
    (:class:`Writer`, :class:`Reader`)."""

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

    def writer(self, ros_topic_name: str, ros_type: str, kind: str = "default") -> Writer:
        from cyclonedds.pub import DataWriter

        return Writer(DataWriter(self.participant, self.topic(ros_topic_name, ros_type), qos(kind)), ros_type)

    def reader(self, ros_topic_name: str, ros_type: str, kind: str = "default") -> Reader:
        from cyclonedds.sub import DataReader

        return Reader(DataReader(self.participant, self.topic(ros_topic_name, ros_type), qos(kind)), ros_type)
