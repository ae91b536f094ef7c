"""The QoS profiles of the lab's topics, each defined once (and the bag's QoS kinds mapped onto them)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from tentacle_core.bags import QOS_KINDS, BagError

#: camera frames and other sensor streams: best effort, keep last 5 (a late frame is worth nothing)
SENSOR = qos_profile_sensor_data
#: latched state (the design, the lifecycle-independent configuration): late joiners get the last one
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: events and measurements that a recorder must not lose
RELIABLE = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
#: ordinary state streams (deflections, shapes, coil state)
STATE = QoSProfile(depth=10)
#: a recorder's subscription to a sensor stream: best effort like its publishers (so it matches them),
#: with a deep queue so that a recorder stalled for a moment by the disk or a busy CPU drops nothing
SENSOR_RECORDING = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
#: a recorder's subscription to a reliable stream: DDS fills the reader's queue while the recorder's
#: executor waits on its writer (every frame at tens of MB/s), so it holds a minute of a 50 Hz stream
RELIABLE_RECORDING = QoSProfile(depth=3000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)


def qos_of_kind(kind: str, recording: bool = False) -> QoSProfile:
    """The rclpy QoS of a :data:`tentacle_core.bags.QOS_KINDS` kind (``recording``: a recorder's
    subscription, which queues deeper).

    Raises:
        BagError: not one of the kinds.
    """
    profiles = {
        "sensor": SENSOR_RECORDING if recording else SENSOR,
        "latched": LATCHED,
        "reliable": RELIABLE_RECORDING if recording else RELIABLE,
    }
    if kind not in profiles:
        raise BagError(f"unknown QoS kind '{kind}': expected one of {', '.join(QOS_KINDS)}")
    return profiles[kind]
