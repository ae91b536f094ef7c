"""Reading trial bags, whole or damaged: the one reader every command uses.

A closed bag (``metadata.yaml`` and an intact MCAP or sqlite3 file) is read with rosbags' public
``Reader``. A bag that was not closed (the writer was killed, the disk filled up) or was cut short
afterwards is read record by record with the ``mcap`` library's ``StreamReader`` up to its last
complete chunk; :class:`BagContents` then says what was recovered and what was lost (bytes, and per
topic when ``metadata.yaml`` knows the counts). Files that are no bag at all (empty, another format,
an MCAP start with no complete chunk) raise :class:`BagError` with the reason.

:func:`read_messages_mcap` is the independent reader: the ``mcap`` library alone, decoding with the
definitions stored in the file, which proves the bag describes itself.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import yaml
import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, DataEnd, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import Reader, ReaderError

from tentacle_core.bags.errors import BagError
from tentacle_core.bags.schema import qos_kind, typestore, typestore_from_definitions

MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"

#: what a damaged MCAP file can raise while it is scanned (a cut record, a bad CRC, a broken chunk)
_SCAN_ERRORS = (McapError, ValueError, struct.error, EOFError, RuntimeError, zstandard.ZstdError)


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
        topics: topic -> :class:`TopicInfo` (all topics in the bag, also those filtered out; for a
            damaged bag the counts are those recovered).
        complete: the bag was closed properly and read whole.
        bytes_recovered: bytes of the storage file up to the last complete record used.
        file_bytes: size of the storage file.
        warning: a sentence for people saying what was recovered and what was lost (empty when
            the bag is complete).
        custom_data: ``metadata.yaml`` custom data (empty when there is none).
        lost_counts: topic -> messages lost, when ``metadata.yaml`` says how many there were.
    """

    path: Path
    messages: list[BagMessage]
    topics: dict[str, TopicInfo]
    complete: bool
    bytes_recovered: int
    file_bytes: int
    warning: str = ""
    custom_data: dict[str, str] = field(default_factory=dict)
    lost_counts: dict[str, int] = field(default_factory=dict)

    def __iter__(self) -> Iterator[BagMessage]:
        return iter(self.messages)

    def __len__(self) -> int:
        return len(self.messages)

    @property
    def lost_bytes(self) -> int:
        """Bytes of the storage file after the last complete record (0 for a complete bag)."""
        return max(0, self.file_bytes - self.bytes_recovered)

    def on(self, topic: str) -> list[BagMessage]:
        """The messages of one topic."""
        return [m for m in self.messages if m.topic == topic]


# -- finding the file -----------------------------------------------------------------------------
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


def _check_is_bag(file: Path) -> None:
    """Refuse an empty file or one of another format, with the reason.

    Raises:
        BagError: the file is empty, unreadable or neither MCAP nor sqlite3.
    """
    try:
        size = file.stat().st_size
        with file.open("rb") as stream:
            head = stream.read(16)
    except OSError as exc:
        raise BagError(f"{file}: cannot be read ({exc})") from exc
    if size == 0:
        raise BagError(f"{file}: the file is empty (0 bytes): not a bag; was the recording started?")
    if not (head.startswith(MCAP_MAGIC) or head.startswith(SQLITE_MAGIC)):
        raise BagError(f"{file}: not a bag ({size} bytes that are neither MCAP nor sqlite3)")


def _metadata_file(path: Path) -> dict[str, Any]:
    """``metadata.yaml``'s ``rosbag2_bagfile_information`` (empty when absent or unreadable)."""
    meta = path / "metadata.yaml" if path.is_dir() else path.parent / "metadata.yaml"
    try:
        info = yaml.safe_load(meta.read_text()) if meta.is_file() else None
    except (OSError, yaml.YAMLError):
        return {}
    body = info.get("rosbag2_bagfile_information") if isinstance(info, dict) else None
    return body if isinstance(body, dict) else {}


def _expected_counts(metadata: dict[str, Any]) -> dict[str, int]:
    """topic -> message count, as ``metadata.yaml`` records them."""
    counts = {}
    for entry in metadata.get("topics_with_message_count") or []:
        try:
            counts[str(entry["topic_metadata"]["name"])] = int(entry["message_count"])
        except (KeyError, TypeError, ValueError):
            continue
    return counts


# -- the readers ----------------------------------------------------------------------------------
def read_messages(path: str | Path, topics: Iterable[str] | None = None, tolerant: bool = True) -> BagContents:
    """Read a bag; a damaged or unclosed one up to its last complete chunk, saying what was lost.

    Args:
        path: a rosbag2 folder, or its ``.mcap``/``.db3`` file.
        topics: only these topics (all when None).
        tolerant: read a damaged bag as far as it goes (and say so in ``warning``) instead of
            raising.

    Raises:
        BagError: no bag there (missing, empty, another format, nothing recoverable), or the bag
            is damaged and ``tolerant`` is False.
    """
    wanted = set(topics) if topics is not None else None
    p = Path(path)
    file = storage_file(p)
    _check_is_bag(file)
    reason = "the bag was not closed (no metadata.yaml): the writer was interrupted"
    if p.is_dir() and (p / "metadata.yaml").is_file():
        try:
            return _read_closed(p, wanted)
        except (ReaderError, OSError, ValueError, KeyError, struct.error) as exc:
            reason = f"the bag is damaged ({exc})"
    if not tolerant:
        raise BagError(f"{p}: {reason}; read it with tolerant=True or run `tentacle bag repair {p}`")
    if file.suffix == ".db3":
        return _scan_sqlite(file, wanted)
    return _scan_mcap(file, wanted, reason, _metadata_file(p))


def iter_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Messages in log-time order, streamed from a closed bag (a damaged one is read whole first).

    Raises:
        BagError: as :func:`read_messages`.
    """
    p = Path(path)
    wanted = set(topics) if topics is not None else None
    if p.is_dir() and (p / "metadata.yaml").is_file():
        try:
            reader = Reader(p)
            reader.open()
        except (ReaderError, OSError, ValueError, KeyError, struct.error):
            reader = None
        if reader is not None:
            try:
                conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
                stream = reader.messages(connections=conns) if conns else iter(())
                yield from (BagMessage(c.topic, c.msgtype, t, bytes(d)) for c, t, d in stream)
                return
            finally:
                reader.close()
    yield from read_messages(p, topics, tolerant=True).messages


def bag_topics(path: str | Path) -> dict[str, TopicInfo]:
    """The topics of a bag (type, QoS kind, count) without reading its messages (unless damaged).

    Raises:
        BagError: as :func:`read_messages`.
    """
    p = Path(path)
    if p.is_dir() and (p / "metadata.yaml").is_file():
        try:
            with Reader(p) as reader:
                return {c.topic: _topic_info(c) for c in reader.connections}
        except (ReaderError, OSError, ValueError, KeyError, struct.error):
            pass  # damaged: the tolerant scan below says what it recovers
    return read_messages(p, topics=(), tolerant=True).topics


def _topic_info(connection: Any) -> TopicInfo:
    qos = getattr(connection.ext, "offered_qos_profiles", [])  # rosbag1 connections have none
    return TopicInfo(connection.msgtype, qos_kind(qos), connection.msgdef.data, connection.msgcount)


def _read_closed(path: Path, wanted: set[str] | None) -> BagContents:
    """A closed bag through rosbags' public Reader."""
    with Reader(path) as reader:
        topics = {c.topic: _topic_info(c) for c in reader.connections}
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        messages = (
            [BagMessage(c.topic, c.msgtype, t, bytes(d)) for c, t, d in reader.messages(connections=conns)]
            if conns
            else []
        )
    size = storage_file(path).stat().st_size
    messages.sort(key=lambda m: m.log_time_ns)
    custom = {str(k): str(v) for k, v in (_metadata_file(path).get("custom_data") or {}).items()}
    return BagContents(path, messages, topics, True, size, size, "", custom)


@dataclass
class _Scan:
    """What a record-by-record scan of an MCAP file collected."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    messages: list[BagMessage] = field(default_factory=list)
    good_bytes: int = 8
    stopped: str = ""
    last_ns: int | None = None
    first_ns: int | None = None
    data_end: bool = False  # the data section was read to its end (only the summary is damaged)


def _scan_records(stream: BinaryIO, wanted: set[str] | None) -> _Scan:
    """Every complete record of an MCAP stream (the ``mcap`` library's StreamReader), in file order."""
    scan = _Scan()
    try:
        for record in StreamReader(stream, validate_crcs=True).records:
            if isinstance(record, Schema):
                scan.schemas[record.id] = record
            elif isinstance(record, Channel):
                scan.channels[record.id] = record
            elif isinstance(record, Message):
                channel = scan.channels.get(record.channel_id)
                if channel is None:
                    continue
                scan.counts[channel.topic] = scan.counts.get(channel.topic, 0) + 1
                schema = scan.schemas.get(channel.schema_id)
                if wanted is None or channel.topic in wanted:
                    msgtype = schema.name if schema is not None else ""
                    scan.messages.append(BagMessage(channel.topic, msgtype, record.log_time, record.data))
                scan.first_ns = record.log_time if scan.first_ns is None else min(scan.first_ns, record.log_time)
                scan.last_ns = record.log_time if scan.last_ns is None else max(scan.last_ns, record.log_time)
            scan.good_bytes = stream.tell()  # a chunk's records come out once it was read whole
            if isinstance(record, DataEnd):  # the summary follows: nothing new in it
                scan.data_end = True
                break
    except _SCAN_ERRORS as exc:
        scan.stopped = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return scan


def _scan_mcap(file: Path, wanted: set[str] | None, reason: str, metadata: dict[str, Any]) -> BagContents:
    """Read a damaged or unclosed MCAP file up to its last complete chunk, saying what was lost.

    Raises:
        BagError: nothing recoverable (no complete chunk with a channel).
    """
    size = file.stat().st_size
    with file.open("rb") as stream:
        scan = _scan_records(stream, wanted)
    if not scan.channels:
        raise BagError(
            f"{file}: nothing recoverable: the first {scan.good_bytes} of {size} bytes hold no complete "
            "chunk with a topic (the recording stopped before its first flush); not a usable bag"
        )
    definitions = {s.name: s.data.decode(errors="replace") for s in scan.schemas.values()}
    topics = {}
    for channel in scan.channels.values():
        schema = scan.schemas.get(channel.schema_id)
        msgtype = schema.name if schema is not None else ""
        qos = _parse_qos(channel.metadata.get("offered_qos_profiles", ""))
        topics[channel.topic] = TopicInfo(
            msgtype, qos_kind(qos), definitions.get(msgtype, ""), scan.counts.get(channel.topic, 0)
        )
    scan.messages.sort(key=lambda m: m.log_time_ns)
    expected = _expected_counts(metadata)
    lost = {t: n - scan.counts.get(t, 0) for t, n in expected.items() if n > scan.counts.get(t, 0)}
    custom = {str(k): str(v) for k, v in (metadata.get("custom_data") or {}).items()}
    warning = _loss_sentence(file, reason, scan, size, lost)
    return BagContents(file.parent, scan.messages, topics, False, scan.good_bytes, size, warning, custom, lost)


def _loss_sentence(file: Path, reason: str, scan: _Scan, size: int, lost: dict[str, int]) -> str:
    """What was recovered and what was lost, in one sentence for people."""
    n_all = sum(scan.counts.values())
    span = (
        f" covering {(scan.last_ns - scan.first_ns) * 1e-9:.1f} s"
        if scan.first_ns is not None and scan.last_ns is not None
        else ""
    )
    text = f"{file}: {reason}; recovered {n_all} message(s){span} from {scan.good_bytes} of {size} bytes"
    lost_bytes = size - scan.good_bytes
    if scan.data_end:
        text += "; every message recovered, only the index after them is damaged (`tentacle bag repair` rebuilds it)"
    elif lost and lost_bytes > 0:
        detail = ", ".join(f"{t} {n}" for t, n in sorted(lost.items()))
        text += f"; lost the last {lost_bytes} bytes: {sum(lost.values())} message(s) ({detail})"
    elif lost_bytes > 0:
        text += f"; lost the last {lost_bytes} bytes (what arrived after the last flush)"
    else:
        text += "; nothing lost but the index (the summary is rebuilt by `tentacle bag repair`)"
    return text


def _parse_qos(text: str) -> list[Any]:
    """Offered QoS profiles stored as YAML (rosbag2's format); empty when absent or unreadable."""
    try:
        profiles = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return profiles if isinstance(profiles, list) else []


def _scan_sqlite(file: Path, wanted: set[str] | None) -> BagContents:
    """Read the committed part of an unclosed sqlite3 bag (written by older versions or ros2 bag).

    Raises:
        BagError: the database is unreadable.
    """
    try:
        con = sqlite3.connect(f"file:{file}?mode=ro", uri=True)
        topics_rows = con.execute("SELECT id, name, type, offered_qos_profiles FROM topics").fetchall()
        defs = dict(con.execute("SELECT topic_type, encoded_message_definition FROM message_definitions"))
        rows = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id").fetchall()
        con.close()
    except sqlite3.Error as exc:
        raise BagError(f"{file}: unreadable sqlite3 bag ({exc})") from exc
    by_id = {i: (n, t) for i, n, t, _ in topics_rows}
    counts: dict[str, int] = {}
    messages = []
    for tid, stamp, blob in rows:
        topic, msgtype = by_id[tid]
        counts[topic] = counts.get(topic, 0) + 1
        if wanted is None or topic in wanted:
            messages.append(BagMessage(topic, msgtype, int(stamp), bytes(blob)))
    topics = {
        n: TopicInfo(t, qos_kind(_parse_qos(q or "")), defs.get(t, ""), counts.get(n, 0)) for _, n, t, q in topics_rows
    }
    size = file.stat().st_size
    warning = f"{file}: the bag was not closed; recovered {sum(counts.values())} committed message(s)"
    return BagContents(file.parent, messages, topics, False, size, size, warning)


def read_messages_mcap(path: str | Path, topics: Iterable[str] | None = None) -> list[tuple[str, int, Any]]:
    """The independent reader: the ``mcap`` library, decoding with the bag's own definitions only.

    Returns ``(topic, log_time_ns, decoded message)`` in log-time order. Proves the bag is
    self-describing: the typestore is built from the schemas in the file, not from our sources.

    Raises:
        BagError: the file has no summary (not closed) or a channel has no schema.
    """
    wanted = set(topics) if topics is not None else None
    out: list[tuple[str, int, Any]] = []
    with storage_file(path).open("rb") as stream:
        reader = make_reader(stream)
        try:
            summary = reader.get_summary()
        except _SCAN_ERRORS as exc:
            raise BagError(f"{path}: the MCAP file is damaged ({exc}); run `tentacle bag repair`") from exc
        if summary is None:
            raise BagError(f"{path}: the MCAP file has no summary (not closed); run `tentacle bag repair`")
        store = typestore_from_definitions({s.name: s.data.decode() for s in summary.schemas.values()})
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if wanted is None or channel.topic in wanted:
                if schema is None:
                    raise BagError(f"{path}: channel {channel.topic} has no schema: not one of our bags")
                out.append((channel.topic, message.log_time, store.deserialize_cdr(message.data, schema.name)))
    return out
