"""Bag files of a trial: the typestore, a crash-tolerant writer, two readers and a repair tool.

No rclpy here. Bags are rosbag2 folders (``metadata.yaml`` + one ``.mcap`` or ``.db3`` file) written
with rosbags. Every connection carries the full message definition (``ros2msg`` with its
dependencies), so other tools decode our custom ``tentacle_msgs`` types from the bag alone.

Crash tolerance: the MCAP writer closes a chunk every ``chunk_bytes`` and on :meth:`BagWriter.flush`
and flushes the file (a message of half a chunk or more, a camera frame, gets a chunk of its own, so
readers of the small topics skip the frames), so a writer killed with SIGKILL loses at most its pending chunk. Such a bag has
no ``metadata.yaml`` and no MCAP summary; :func:`read_messages` with ``tolerant=True`` scans it record
by record up to the last complete one and :func:`repair` writes a readable bag from it.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import TypesysError
from rosbags.typesys.store import Typestore

from tentacle_core.config import ConfigLocationError, message_definitions_dir

MCAP_MAGIC = b"\x89MCAP0\r\n"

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


class BagError(RuntimeError):
    """A bag cannot be written, read or repaired; the message says which file and what to do."""


# -- typestore ----------------------------------------------------------------------------------
@lru_cache(maxsize=1)
def typestore() -> Typestore:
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


def typestore_from_definitions(definitions: dict[str, str]) -> Typestore:
    """A typestore built only from message definitions found in a bag (``msgtype -> msgdef``)."""
    store = get_typestore(Stores.EMPTY)
    types: dict[str, Any] = {}
    for msgtype, msgdef in definitions.items():
        types.update(get_types_from_msg(msgdef, msgtype))
    store.register(types)
    return store


def qos_profiles(kind: str) -> list[Qos]:
    """The offered QoS stored in the bag for a topic of ``kind`` (see :data:`QOS_KINDS`).

    Raises:
        BagError: unknown kind.
    """
    if kind not in QOS_KINDS:
        raise BagError(f"unknown QoS kind '{kind}': expected one of {', '.join(QOS_KINDS)}")
    zero = QosTime(0, 0)
    return [
        Qos(
            history=QosHistory.KEEP_LAST,
            depth=5 if kind == "sensor" else (1 if kind == "latched" else 100),
            reliability=QosReliability.BEST_EFFORT if kind == "sensor" else QosReliability.RELIABLE,
            durability=QosDurability.TRANSIENT_LOCAL if kind == "latched" else QosDurability.VOLATILE,
            deadline=zero,
            lifespan=zero,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=zero,
            avoid_ros_namespace_conventions=False,
        )
    ]


def qos_kind(profiles: list[Qos]) -> str:
    """The QoS kind of a recorded connection (reliable when the bag says nothing)."""
    if not profiles:
        return "reliable"
    first = profiles[0]
    if first.durability == QosDurability.TRANSIENT_LOCAL:
        return "latched"
    if first.reliability == QosReliability.BEST_EFFORT:
        return "sensor"
    return "reliable"


# -- writing ------------------------------------------------------------------------------------
class _FlushingMcapWriter(McapWriter):
    """rosbags' MCAP storage that closes a chunk every ``chunk_bytes`` and flushes the file."""

    chunk_bytes = 256 * 1024

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        big = len(data) >= self.chunk_bytes // 2
        if big and self.chunk.msgs:
            self.close_chunk()  # a camera frame gets a chunk of its own: readers of the rest skip it
        super().write(connection, timestamp, data)
        if big or self.chunk.bio.tell() >= self.chunk_bytes:
            self.close_chunk()

    def close_chunk(self) -> None:
        super().close_chunk()
        self.bio.flush()

    def flush(self) -> None:
        """Close the pending chunk (if it holds a message) and push it to the file."""
        if self.chunk.msgs:
            self.close_chunk()


class _Sqlite3Writer(Sqlite3Writer):
    def flush(self) -> None:
        """Commit what was written so far."""
        self.conn.commit()


class _Rosbag2Writer(Writer):
    STORAGE_PLUGINS = {StoragePlugin.SQLITE3: _Sqlite3Writer, StoragePlugin.MCAP: _FlushingMcapWriter}


class BagWriter:
    """A rosbag2 writer that takes serialized CDR bytes and survives being interrupted.

    Args:
        path: the bag folder to create (must not exist).
        storage: ``"mcap"`` (default) or ``"sqlite3"``.
        chunk_bytes: MCAP chunk size; a SIGKILL loses at most one chunk (and what arrived since
            the last :meth:`flush`).
        custom_data: string pairs stored in ``metadata.yaml`` (trial id, versions …).

    Raises:
        BagError: the folder exists or the storage is unknown.
    """

    def __init__(
        self,
        path: str | Path,
        storage: str = "mcap",
        chunk_bytes: int = 256 * 1024,
        custom_data: dict[str, str] | None = None,
    ) -> None:
        plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise BagError(f"unknown storage '{storage}': expected 'mcap' or 'sqlite3'")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already: choose a new bag folder (bags are never overwritten)")
        self.storage = storage
        self._writer = _Rosbag2Writer(self.path, version=9, storage_plugin=plugins[storage])
        self._chunk_bytes = int(chunk_bytes)
        self._custom_data = dict(custom_data or {})
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.closed = False

    def open(self) -> BagWriter:
        """Create the folder and the storage file."""
        for key, value in self._custom_data.items():
            self._writer.set_custom_data(key, str(value))
        self._writer.open()
        if isinstance(self._writer.storage, _FlushingMcapWriter):
            self._writer.storage.chunk_bytes = self._chunk_bytes
        return self

    def add_topic(self, topic: str, msgtype: str, qos: str = "reliable") -> None:
        """Register a topic; its definition comes from :func:`typestore` (self-describing bag)."""
        if topic in self._connections:
            return
        try:
            conn = self._writer.add_connection(
                topic, msgtype, typestore=typestore(), offered_qos_profiles=qos_profiles(qos)
            )
        except (KeyError, TypesysError) as exc:
            raise BagError(f"{topic}: message type '{msgtype}' is not in the typestore") from exc
        self._connections[topic] = conn
        self.counts[topic] = 0

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message (CDR bytes) received at ``log_time_ns``."""
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f"{topic}: not registered, call add_topic first")
        self._writer.write(conn, int(log_time_ns), data)
        self.counts[topic] += 1

    def write_message(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialize a rosbags message object (from :func:`typestore`) and append it."""
        conn = self._connections[topic]
        self.write(topic, log_time_ns, typestore().serialize_cdr(msg, conn.msgtype))

    def flush(self) -> None:
        """Make everything written so far survive a crash (closes the MCAP chunk / commits)."""
        if not self.closed and self._writer.storage is not None:
            self._writer.storage.flush()  # type: ignore[attr-defined]

    def close(self) -> None:
        """Write the summary and ``metadata.yaml``; safe to call twice."""
        if not self.closed and self._writer.storage is not None:
            self._writer.close()
        self.closed = True

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_bag(
    path: str | Path,
    messages: Iterable[tuple[str, str, int, Any]],
    storage: str = "mcap",
    qos: dict[str, str] | None = None,
    custom_data: dict[str, str] | None = None,
    chunk_bytes: int = 256 * 1024,
) -> Path:
    """Write ``(topic, msgtype, log_time_ns, rosbags message)`` tuples to a new bag; return its path."""
    qos = qos or {}
    with BagWriter(path, storage=storage, chunk_bytes=chunk_bytes, custom_data=custom_data) as writer:
        for topic, msgtype, stamp_ns, msg in messages:
            writer.add_topic(topic, msgtype, qos.get(topic, "reliable"))
            writer.write_message(topic, stamp_ns, msg)
    return Path(path)


# -- reading ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BagMessage:
    """One recorded message: serialized CDR bytes and where they came from."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes

    def decode(self) -> Any:
        """The message as a rosbags dataclass (fields as in the .msg)."""
        return typestore().deserialize_cdr(self.data, self.msgtype)


@dataclass(frozen=True)
class TopicInfo:
    """A recorded topic: its type, QoS kind, definition and message count."""

    msgtype: str
    qos: str
    msgdef: str
    count: int


@dataclass
class BagContents:
    """What :func:`read_messages` found.

    Attributes:
        path: the bag folder (or file) read.
        messages: in log-time order (ties keep file order).
        topics: topic -> :class:`TopicInfo` (all topics in the bag, also those filtered out).
        complete: the bag was closed properly (summary and metadata present).
        bytes_recovered: bytes of the storage file up to the last complete record used.
        file_bytes: size of the storage file.
        warning: a sentence for people when the bag was truncated (empty otherwise).
        custom_data: ``metadata.yaml`` custom data (empty for a truncated bag).
    """

    path: Path
    messages: list[BagMessage]
    topics: dict[str, TopicInfo]
    complete: bool
    bytes_recovered: int
    file_bytes: int
    warning: str = ""
    custom_data: dict[str, str] = field(default_factory=dict)

    def __iter__(self) -> Iterator[BagMessage]:
        return iter(self.messages)

    def __len__(self) -> int:
        return len(self.messages)

    def on(self, topic: str) -> list[BagMessage]:
        """The messages of one topic."""
        return [m for m in self.messages if m.topic == topic]


def storage_file(path: str | Path) -> Path:
    """The ``.mcap`` or ``.db3`` file of a bag folder (or ``path`` itself when it is that file).

    Raises:
        BagError: nothing readable there.
    """
    p = Path(path)
    if p.is_file():
        return p
    if not p.is_dir():
        raise BagError(f"{p}: no such bag (expected a rosbag2 folder or an .mcap/.db3 file)")
    files = sorted([*p.glob("*.mcap"), *p.glob("*.db3")])
    if not files:
        raise BagError(f"{p}: the folder holds no .mcap or .db3 file; is it a bag?")
    return files[0]


def read_messages(path: str | Path, topics: Iterable[str] | None = None, tolerant: bool = True) -> BagContents:
    """Read a bag with rosbags; fall back to a record-by-record scan when it was not closed.

    Args:
        path: a rosbag2 folder, or its ``.mcap``/``.db3`` file.
        topics: only these topics (all when None).
        tolerant: read a truncated bag up to its last complete record (and say so in
            ``warning``) instead of raising.

    Raises:
        BagError: the bag is unreadable, or truncated and ``tolerant`` is False.
    """
    wanted = set(topics) if topics is not None else None
    p = Path(path)
    if p.is_dir() and (p / "metadata.yaml").is_file():
        try:
            return _read_rosbags(p, wanted)
        except (ReaderError, OSError, ValueError, KeyError) as exc:  # a damaged or unclosed bag
            if not tolerant:
                raise BagError(f"{p}: unreadable ({exc}); try tolerant=True or `repair`") from exc
    file = storage_file(p)
    if not tolerant:
        raise BagError(f"{p}: the bag was not closed (no metadata.yaml); read it with tolerant=True or repair it")
    if file.suffix == ".db3":
        return _scan_sqlite(file, wanted)
    return _scan_mcap(file, wanted)


def iter_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Messages in log-time order, streamed from a closed bag (a truncated one is read whole first)."""
    p = Path(path)
    if p.is_dir() and (p / "metadata.yaml").is_file():
        wanted = set(topics) if topics is not None else None
        with Reader(p) as reader:
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            if conns:
                for c, t, d in reader.messages(connections=conns):
                    yield BagMessage(c.topic, c.msgtype, t, bytes(d))
        return
    yield from read_messages(p, topics, tolerant=True).messages


def bag_topics(path: str | Path) -> dict[str, TopicInfo]:
    """The topics of a bag (type, QoS kind, count) without reading its messages."""
    p = Path(path)
    if p.is_dir() and (p / "metadata.yaml").is_file():
        with Reader(p) as reader:
            return {
                c.topic: TopicInfo(c.msgtype, qos_kind(_offered_qos(c)), c.msgdef.data, c.msgcount)
                for c in reader.connections
            }
    return read_messages(p, topics=(), tolerant=True).topics


def _offered_qos(connection: Any) -> Any:
    """The offered QoS profiles of a rosbag2 connection (rosbag1 connections have none)."""
    return getattr(connection.ext, "offered_qos_profiles", [])


def _read_rosbags(path: Path, wanted: set[str] | None) -> BagContents:
    with Reader(path) as reader:
        topics = {}
        for conn in reader.connections:
            topics[conn.topic] = TopicInfo(conn.msgtype, qos_kind(_offered_qos(conn)), conn.msgdef.data, conn.msgcount)
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        messages = (
            [BagMessage(c.topic, c.msgtype, t, bytes(d)) for c, t, d in reader.messages(connections=conns)]
            if conns
            else []
        )
        custom = dict(getattr(reader.storage.metadata, "custom", None) or {})
    size = storage_file(path).stat().st_size
    messages.sort(key=lambda m: m.log_time_ns)
    return BagContents(path, messages, topics, True, size, size, "", custom)


def _scan_mcap(file: Path, wanted: set[str] | None) -> BagContents:
    """Scan an MCAP file record by record; stop at the first incomplete record."""
    data = file.read_bytes()
    if data[:8] != MCAP_MAGIC:
        raise BagError(f"{file}: not an MCAP file (bad magic)")
    schemas: dict[int, tuple[str, str]] = {}
    channels: dict[int, tuple[str, str, str]] = {}  # id -> topic, msgtype, qos kind
    counts: dict[str, int] = {}
    messages: list[BagMessage] = []
    pos = good = 8

    def inner(buf: memoryview) -> None:
        off = 0
        while off + 9 <= len(buf):
            op, length = buf[off], struct.unpack_from("<Q", buf, off + 1)[0]
            rec = buf[off + 9 : off + 9 + length]
            if len(rec) < length:
                raise ValueError("truncated record")
            _record(op, rec)
            off += 9 + length

    def _record(op: int, rec: memoryview) -> None:
        if op == 0x03:  # schema
            sid = struct.unpack_from("<H", rec)[0]
            name, o = _string(rec, 2)
            _enc, o = _string(rec, o)
            text, _ = _string(rec, o)
            schemas[sid] = (name, text)
        elif op == 0x04:  # channel
            cid, sid = struct.unpack_from("<HH", rec)
            topic, o = _string(rec, 4)
            _enc, o = _string(rec, o)
            meta = _string_map(rec, o)
            kind = "reliable"
            if "offered_qos_profiles" in meta:
                from rosbags.rosbag2.metadata import parse_qos

                kind = qos_kind(parse_qos(meta["offered_qos_profiles"]))
            channels[cid] = (topic, schemas.get(sid, ("", ""))[0], kind)
        elif op == 0x05:  # message
            cid = struct.unpack_from("<H", rec)[0]
            log_time = struct.unpack_from("<Q", rec, 6)[0]
            topic, msgtype, _ = channels.get(cid, ("", "", ""))
            counts[topic] = counts.get(topic, 0) + 1
            if topic and (wanted is None or topic in wanted):
                messages.append(BagMessage(topic, msgtype, log_time, bytes(rec[22:])))

    view = memoryview(data)
    try:
        while pos + 9 <= len(data):
            op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
            end = pos + 9 + length
            if end > len(data):
                break
            rec = view[pos + 9 : end]
            if op == 0x06:  # chunk: start, end, uncompressed size, crc, compression, records
                comp, o = _string(rec, 28)
                size = struct.unpack_from("<Q", rec, o)[0]
                body = rec[o + 8 : o + 8 + size]
                if comp == "zstd":
                    from backports import zstd

                    body = memoryview(zstd.decompress(bytes(body)))
                elif comp == "lz4":
                    from lz4.frame import decompress

                    body = memoryview(decompress(bytes(body)))
                n_before = len(messages)
                try:
                    inner(body)
                except (ValueError, struct.error):
                    del messages[n_before:]
                    break
            else:
                _record(op, rec)
            pos = good = end
            if op == 0x0F:  # data end: the summary follows, nothing new in it
                break
    except (ValueError, struct.error, UnicodeDecodeError):
        pass
    messages.sort(key=lambda m: m.log_time_ns)
    topics = {}
    for topic, msgtype, kind in channels.values():
        defs = {n: t for n, t in schemas.values()}
        topics[topic] = TopicInfo(msgtype, kind, defs.get(msgtype, ""), counts.get(topic, 0))
    n_all = sum(counts.values())
    warning = (
        f"{file}: the bag was not closed (writer interrupted); recovered {n_all} message(s) from "
        f"{good} of {len(data)} bytes up to the last complete chunk"
    )
    return BagContents(file.parent, messages, topics, False, good, len(data), warning)


def _string(buf: memoryview, off: int) -> tuple[str, int]:
    n = struct.unpack_from("<I", buf, off)[0]
    if off + 4 + n > len(buf):
        raise ValueError("truncated string")
    return bytes(buf[off + 4 : off + 4 + n]).decode(), off + 4 + n


def _string_map(buf: memoryview, off: int) -> dict[str, str]:
    n = struct.unpack_from("<I", buf, off)[0]
    end, off, out = off + 4 + n, off + 4, {}
    while off < end:
        key, off = _string(buf, off)
        out[key], off = _string(buf, off)
    return out


def _scan_sqlite(file: Path, wanted: set[str] | None) -> BagContents:
    """Read the committed part of an unclosed sqlite3 bag."""
    try:
        con = sqlite3.connect(f"file:{file}?mode=ro", uri=True)
        topics_rows = con.execute("SELECT id, name, type, offered_qos_profiles FROM topics").fetchall()
        defs = dict(con.execute("SELECT topic_type, encoded_message_definition FROM message_definitions"))
        rows = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id").fetchall()
        con.close()
    except sqlite3.Error as exc:
        raise BagError(f"{file}: unreadable sqlite3 bag ({exc})") from exc
    from rosbags.rosbag2.metadata import parse_qos

    by_id = {i: (n, t) for i, n, t, _ in topics_rows}
    counts: dict[str, int] = {}
    messages = []
    for tid, stamp, blob in rows:
        topic, msgtype = by_id[tid]
        counts[topic] = counts.get(topic, 0) + 1
        if wanted is None or topic in wanted:
            messages.append(BagMessage(topic, msgtype, int(stamp), bytes(blob)))
    topics = {
        n: TopicInfo(t, qos_kind(parse_qos(q)) if q else "reliable", defs.get(t, ""), counts.get(n, 0))
        for _, n, t, q in topics_rows
    }
    size = file.stat().st_size
    warning = f"{file}: the bag was not closed; recovered {sum(counts.values())} committed message(s)"
    return BagContents(file.parent, messages, topics, False, size, size, warning)


def read_messages_mcap(path: str | Path, topics: Iterable[str] | None = None) -> list[tuple[str, int, Any]]:
    """The independent reader: the ``mcap`` library, decoding with the bag's own definitions only.

    Returns ``(topic, log_time_ns, decoded message)`` in log-time order. Proves the bag is
    self-describing: the typestore is built from the schemas in the file, not from our sources.
    """
    from mcap.reader import make_reader

    wanted = set(topics) if topics is not None else None
    out: list[tuple[str, int, Any]] = []
    with storage_file(path).open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        if summary is None:
            raise BagError(f"{path}: the MCAP file has no summary (not closed); use read_messages(tolerant=True)")
        store = typestore_from_definitions({s.name: s.data.decode() for s in summary.schemas.values()})
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if wanted is None or channel.topic in wanted:
                if schema is None:
                    raise BagError(f"{path}: channel {channel.topic} has no schema: not one of our bags")
                out.append((channel.topic, message.log_time, store.deserialize_cdr(message.data, schema.name)))
    return out


# -- repair -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair` did."""

    source: Path
    output: Path
    messages: int
    bytes_recovered: int
    file_bytes: int


def repair(path: str | Path, output: str | Path | None = None, storage: str = "mcap") -> RepairReport:
    """Write a closed, indexed bag (with ``metadata.yaml``) from an interrupted one.

    Args:
        path: the interrupted bag folder (or its storage file).
        output: the new bag folder; default ``<bag>_repaired`` next to it.
        storage: storage of the repaired bag.

    Raises:
        BagError: nothing could be recovered, or ``output`` exists.
    """
    contents = read_messages(path, tolerant=True)
    if not contents.topics:
        raise BagError(f"{path}: nothing recoverable (no complete chunk with a channel)")
    src = Path(path) if Path(path).is_dir() else Path(path).parent
    out = Path(output) if output is not None else src.with_name(src.name + "_repaired")
    with BagWriter(out, storage=storage, custom_data={"repaired_from": str(src)}) as writer:
        for topic, info in contents.topics.items():
            if info.msgtype:
                writer.add_topic(topic, info.msgtype, info.qos)
        for msg in contents.messages:
            writer.write(msg.topic, msg.log_time_ns, msg.data)
    return RepairReport(src, out, len(contents.messages), contents.bytes_recovered, contents.file_bytes)
