"""What a trial bag is made of: the message types (a typestore), the topics and their QoS kinds.

Only rosbags' public API (``rosbags.typesys``): a typestore serializes and deserializes CDR, and
writes the full ``ros2msg`` definition of a type (with its dependencies), which every channel of our
bags carries so that other tools decode ``tentacle_msgs`` from the bag alone.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import lru_cache
from typing import Any

from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

from tentacle_core.bags.errors import BagError
from tentacle_core.config import ConfigLocationError, message_definitions_dir

#: QoS kinds a topic may be recorded and replayed with: reliable (volatile, depth 100), latched
#: (reliable, transient local), sensor (best effort, depth 5, like qos_profile_sensor_data)
QOS_KINDS = ("reliable", "latched", "sensor")

#: the topics every trial publishes: topic -> (message type, QoS kind of its publishers)
TRIAL_TOPICS: dict[str, tuple[str, str]] = {
    "/trial/events": ("tentacle_msgs/msg/TrialEvent", "reliable"),
    "/trial/design": ("tentacle_msgs/msg/TentacleDesign", "latched"),
    "/coil_driver/field": ("sensor_msgs/msg/MagneticField", "reliable"),
    "/coil_driver/state": ("tentacle_msgs/msg/CoilState", "reliable"),
    "/camera/image_raw": ("sensor_msgs/msg/Image", "sensor"),
    "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", "sensor"),
    "/vision/deflections": ("tentacle_msgs/msg/SegmentDeflections", "reliable"),
    "/sim_camera/ground_truth": ("tentacle_msgs/msg/SegmentDeflections", "reliable"),
    "/sim_camera/shape": ("tentacle_msgs/msg/TentacleShape", "reliable"),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", "reliable"),
}

#: the rmw enum values of the QoS fields (rosbag2 metadata before version 9 stores these numbers)
_RELIABILITY_NAMES = {0: "system_default", 1: "reliable", 2: "best_effort"}
_DURABILITY_NAMES = {0: "system_default", 1: "transient_local", 2: "volatile"}


@lru_cache(maxsize=1)
def typestore() -> Any:
    """The ROS 2 Kilted typestore with every ``tentacle_msgs/msg/*.msg`` registered.

    Raises:
        BagError: the message folder is missing.
    """
    store = get_typestore(Stores.ROS2_KILTED)
    try:
        files = sorted(message_definitions_dir().glob("*.msg"))
    except ConfigLocationError as exc:
        raise BagError(str(exc)) from exc
    types: dict[str, Any] = {}
    for file in files:
        types.update(get_types_from_msg(file.read_text(), f"tentacle_msgs/msg/{file.stem}"))
    store.register(types)
    return store


def typestore_from_definitions(definitions: Mapping[str, str]) -> Any:
    """A typestore built only from message definitions found in a bag (``msgtype -> msgdef``).

    Raises:
        BagError: a definition does not parse.
    """
    store = get_typestore(Stores.EMPTY)
    types: dict[str, Any] = {}
    try:
        for msgtype, msgdef in definitions.items():
            types.update(get_types_from_msg(msgdef, msgtype))
        store.register(types)
    except TypesysError as exc:
        raise BagError(f"a message definition in the bag does not parse ({exc})") from exc
    return store


def message_definition(msgtype: str) -> tuple[str, str]:
    """The ``ros2msg`` text of ``msgtype`` with its dependencies, and its RIHS01 type hash.

    Raises:
        BagError: the type is not in :func:`typestore`.
    """
    store = typestore()
    try:
        text, _md5 = store.generate_msgdef(msgtype, ros_version=2)
        return str(text), str(store.hash_rihs01(msgtype))
    except (KeyError, TypesysError) as exc:
        raise BagError(f"message type '{msgtype}' is not in the typestore") from exc


def qos_profiles(kind: str) -> list[dict[str, Any]]:
    """The offered QoS stored in the bag for a topic of ``kind``, as rosbag2 (version 9) writes it.

    Raises:
        BagError: unknown kind.
    """
    if kind not in QOS_KINDS:
        raise BagError(f"unknown QoS kind '{kind}': expected one of {', '.join(QOS_KINDS)}")
    zero = {"sec": 0, "nsec": 0}
    return [
        {
            "history": "keep_last",
            "depth": 5 if kind == "sensor" else (1 if kind == "latched" else 100),
            "reliability": "best_effort" if kind == "sensor" else "reliable",
            "durability": "transient_local" if kind == "latched" else "volatile",
            "deadline": dict(zero),
            "lifespan": dict(zero),
            "liveliness": "automatic",
            "liveliness_lease_duration": dict(zero),
            "avoid_ros_namespace_conventions": False,
        }
    ]


def _qos_field(profile: Any, name: str, names: Mapping[int, str]) -> str:
    """One QoS field as a lower-case name, from a YAML dict (names or numbers) or a rosbags Qos."""
    value = profile.get(name) if isinstance(profile, Mapping) else getattr(profile, name, None)
    if isinstance(value, int):  # rosbag2 metadata before version 9: the rmw number
        return names.get(value, "unknown")
    return str(getattr(value, "name", value) or "").lower()  # a name, or rosbags' Qos enum


def qos_kind(profiles: Sequence[Any] | None) -> str:
    """The QoS kind of a recorded connection (reliable when the bag says nothing)."""
    if not profiles:
        return "reliable"
    first = profiles[0]
    if _qos_field(first, "durability", _DURABILITY_NAMES) == "transient_local":
        return "latched"
    if _qos_field(first, "reliability", _RELIABILITY_NAMES) == "best_effort":
        return "sensor"
    return "reliable"
