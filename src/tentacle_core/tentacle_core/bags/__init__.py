"""Trial bags: rosbag2 folders with one zstd-compressed MCAP file, on public APIs only.

Laid out as rosbags is: :mod:`~tentacle_core.bags.writer` (the ``mcap`` library's writer),
:mod:`~tentacle_core.bags.reader` (rosbags' public ``Reader`` for closed bags, the ``mcap`` stream
reader for damaged ones, and the independent :func:`read_messages_mcap`),
:mod:`~tentacle_core.bags.repair`, :mod:`~tentacle_core.bags.frames` (which camera frames a bag
keeps), :mod:`~tentacle_core.bags.images` (a grey colour frame stored as mono8, without loss), :mod:`~tentacle_core.bags.schema` (typestore, topics, QoS kinds) and
:mod:`~tentacle_core.bags.errors`. No rclpy here.
"""

from tentacle_core.bags.errors import BagError
from tentacle_core.bags.frames import FrameKeeper, header_stamp_ns
from tentacle_core.bags.images import is_grey, mono8_if_grey
from tentacle_core.bags.reader import (
    MCAP_MAGIC,
    BagContents,
    BagMessage,
    TopicInfo,
    bag_topics,
    iter_messages,
    read_messages,
    read_messages_mcap,
    storage_file,
)
from tentacle_core.bags.repair import RepairReport, repair
from tentacle_core.bags.schema import (
    QOS_KINDS,
    TRIAL_TOPICS,
    message_definition,
    qos_kind,
    qos_profiles,
    typestore,
    typestore_from_definitions,
)
from tentacle_core.bags.writer import COMPRESSIONS, BagWriter, write_bag

__all__ = [
    "COMPRESSIONS",
    "MCAP_MAGIC",
    "QOS_KINDS",
    "TRIAL_TOPICS",
    "BagContents",
    "BagError",
    "BagMessage",
    "BagWriter",
    "FrameKeeper",
    "RepairReport",
    "TopicInfo",
    "bag_topics",
    "header_stamp_ns",
    "is_grey",
    "iter_messages",
    "message_definition",
    "mono8_if_grey",
    "qos_kind",
    "qos_profiles",
    "read_messages",
    "read_messages_mcap",
    "repair",
    "storage_file",
    "typestore",
    "typestore_from_definitions",
    "write_bag",
]
