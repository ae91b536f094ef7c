"""Writing trial bags: rosbag2 folders holding one MCAP file, written with the ``mcap`` library.

A bag is a folder with ``<name>.mcap`` and, once closed, ``metadata.yaml`` (rosbag2 format version 9),
so ``ros2 bag``, rosbags, the ``mcap`` library and Foxglove all read it. Chunks are compressed with
zstd (raw camera frames shrink about three-fold, the small topics far more; nothing is lost).

Crash tolerance: a chunk is closed every ``chunk_bytes`` and on :meth:`BagWriter.flush`, and pushed
to the file; a message of half a chunk or more (a camera frame) gets a chunk of its own, so readers of
the small topics skip the frames. A writer killed with SIGKILL loses at most what arrived since its
last flush; the reader (``read_messages``) reads such a bag up to its last complete chunk
and ``repair`` writes a closed copy.
"""

from __future__ import annotations

import io
import queue
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml
from mcap.writer import CompressionType, Writer

from tentacle_core.bags.errors import BagError
from tentacle_core.bags.schema import message_definition, qos_profiles, typestore

#: chunk compressions a bag may be written with (MCAP's own names)
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}

DEFAULT_CHUNK_BYTES = 256 * 1024
#: rosbag2's metadata format version that these bags follow
METADATA_VERSION = 9


class BagWriter:
    """A rosbag2 (MCAP) writer that takes serialized CDR bytes and survives being interrupted.

    Args:
        path: the bag folder to create (must not exist).
        storage: ``"mcap"`` (the only storage written; old ``.db3`` bags are still read).
        chunk_bytes: MCAP chunk size; a SIGKILL loses at most one chunk (and what arrived since
            the last :meth:`flush`).
        custom_data: string pairs stored in ``metadata.yaml`` (trial id, versions …).
        compression: chunk compression, one of :data:`COMPRESSIONS` (default zstd).
        write_queue: 0 writes (and compresses) in the caller's thread; N > 0 hands up to N
            messages to a writer thread, so that a recorder's receiving thread never waits on zstd
            (a full queue makes :meth:`write` wait: nothing is dropped).

    Raises:
        BagError: the folder exists, or the storage or compression is unknown.
    """

    def __init__(
        self,
        path: str | Path,
        storage: str = "mcap",
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        custom_data: Mapping[str, str] | None = None,
        compression: str = "zstd",
        write_queue: int = 0,
    ) -> None:
        if storage != "mcap":
            raise BagError(f"unknown storage '{storage}': bags are written as 'mcap' (old .db3 bags still read)")
        if compression not in COMPRESSIONS:
            raise BagError(f"unknown compression '{compression}': expected one of {', '.join(COMPRESSIONS)}")
        if not 1024 <= int(chunk_bytes) <= 1 << 30:
            raise BagError(f"chunk_bytes {chunk_bytes} is out of range: use 1 KiB to 1 GiB (default 256 KiB)")
        if not 0 <= int(write_queue) <= 100_000:
            raise BagError(f"write_queue {write_queue} is out of range: 0 (no writer thread) to 100000 messages")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already: choose a new bag folder (bags are never overwritten)")
        self.storage = storage
        self.compression = compression
        self.file = self.path / f"{self.path.name}.mcap"
        self._chunk_bytes = int(chunk_bytes)
        self._custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._stream: io.BufferedWriter | None = None
        self._mcap: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str, str]] = {}  # topic -> channel id, msgtype, QoS kind
        self._pending = 0  # messages since the last flush
        self._first_ns: int | None = None
        self._last_ns = 0
        self.counts: dict[str, int] = {}
        self.bytes_written = 0  # serialized message bytes handed to the writer
        self.closed = False
        self._lock = threading.Lock()  # the mcap writer is used by one thread at a time
        self._queue_size = int(write_queue)
        self._queue: queue.Queue[tuple[int, int, bytes, int] | str] | None = None
        self._worker: threading.Thread | None = None
        self._worker_error: BaseException | None = None

    # -- life cycle ---------------------------------------------------------------------------------
    def open(self) -> BagWriter:
        """Create the folder and the MCAP file.

        Raises:
            BagError: the folder cannot be created.
        """
        try:
            self.path.mkdir(parents=True)
            self._stream = self.file.open("wb")
        except OSError as exc:
            raise BagError(f"{self.path}: cannot create the bag ({exc})") from exc
        self._mcap = Writer(self._stream, chunk_size=self._chunk_bytes, compression=COMPRESSIONS[self.compression])
        self._mcap.start(profile="ros2", library="tentacle_core bags")
        self._stream.flush()
        if self._queue_size:
            self._queue = queue.Queue(maxsize=self._queue_size)
            self._worker = threading.Thread(target=self._drain, name=f"bag writer {self.path.name}", daemon=True)
            self._worker.start()
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _writer(self) -> Writer:
        if self._mcap is None or self.closed:
            raise BagError(f"{self.path}: the bag is not open (call open(), or it was closed)")
        return self._mcap

    # -- topics and messages ------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, qos: str = "reliable") -> None:
        """Register a topic; its definition comes from :func:`typestore` (a self-describing bag).

        Raises:
            BagError: unknown message type or QoS kind, or the bag is not open.
        """
        if topic in self._channels:
            return
        writer = self._writer()
        profiles = qos_profiles(qos)
        text, _hash = message_definition(msgtype)
        qos_yaml = yaml.safe_dump(profiles, sort_keys=True).strip()
        with self._lock:
            if msgtype not in self._schemas:
                self._schemas[msgtype] = writer.register_schema(msgtype, "ros2msg", text.encode())
            channel = writer.register_channel(
                topic, "cdr", self._schemas[msgtype], metadata={"offered_qos_profiles": qos_yaml}
            )
        self._channels[topic] = (channel, msgtype, qos)
        self.counts[topic] = 0

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message (CDR bytes) received at ``log_time_ns``.

        Raises:
            BagError: the topic is not registered, or the bag is not open.
        """
        entry = self._channels.get(topic)
        if entry is None:
            raise BagError(f"{topic}: not registered, call add_topic first")
        self._writer()
        self._raise_worker_error()
        stamp = int(log_time_ns)
        payload = bytes(data)
        item = (entry[0], stamp, payload, self.counts[topic])
        self.counts[topic] += 1
        self.bytes_written += len(payload)
        self._first_ns = stamp if self._first_ns is None else min(self._first_ns, stamp)
        self._last_ns = max(self._last_ns, stamp)
        if self._queue is not None:
            self._queue.put(item)
        else:
            self._append(*item)

    def _append(self, channel: int, stamp: int, payload: bytes, sequence: int) -> None:
        """Add one message to the MCAP file (in the writer thread when there is one)."""
        assert self._mcap is not None
        big = len(payload) >= self._chunk_bytes // 2
        with self._lock:
            if big and self._pending:
                self._flush_now()  # a camera frame gets a chunk of its own: readers of the rest skip it
            self._mcap.add_message(channel, stamp, payload, stamp, sequence=sequence)
            self._pending += 1
            if big:
                self._flush_now()

    def _flush_now(self) -> None:
        """Close the chunk and push it to the file (the lock is held)."""
        if self._mcap is not None and self._pending:
            self._mcap.flush()  # type: ignore[no-untyped-call]  # mcap ships no annotation here
            self._pending = 0

    def _drain(self) -> None:
        """The writer thread: messages and flushes in the order they were handed over."""
        assert self._queue is not None
        while True:
            item = self._queue.get()
            if item == "stop":
                return
            try:
                if item == "flush":
                    with self._lock:
                        self._flush_now()
                elif isinstance(item, tuple):
                    self._append(*item)
            except (OSError, ValueError) as exc:  # a full disk: the caller hears of it at its next write
                self._worker_error = exc

    def _raise_worker_error(self) -> None:
        if self._worker_error is not None:
            raise BagError(f"{self.path}: writing failed ({self._worker_error}); is the disk full?")

    def write_message(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialize a rosbags message object (from :func:`typestore`) and append it.

        Raises:
            BagError: the topic is not registered.
        """
        entry = self._channels.get(topic)
        if entry is None:
            raise BagError(f"{topic}: not registered, call add_topic first")
        self.write(topic, log_time_ns, typestore().serialize_cdr(msg, entry[1]))

    def flush(self) -> None:
        """Make everything written so far survive a crash (closes the chunk, pushes it to the file;
        with a writer thread: once the thread has written what came before)."""
        if self._mcap is None or self.closed:
            return
        if self._queue is not None:
            self._queue.put("flush")
            return
        with self._lock:
            self._flush_now()

    def close(self) -> None:
        """Write the summary and ``metadata.yaml``; safe to call twice."""
        if self.closed or self._mcap is None or self._stream is None:
            self.closed = True
            return
        if self._queue is not None and self._worker is not None:
            self._queue.put("stop")  # after everything handed over before it
            self._worker.join()
        metadata = self._metadata()
        # rosbag2 keeps a copy of metadata.yaml inside the MCAP file: a bag that lost its
        # metadata.yaml can be re-indexed from it
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(metadata, sort_keys=True)})
        self._mcap.finish()  # type: ignore[no-untyped-call]
        self._stream.close()
        (self.path / "metadata.yaml").write_text(
            yaml.safe_dump({"rosbag2_bagfile_information": metadata}, sort_keys=True)
        )
        self.closed = True

    def _metadata(self) -> dict[str, Any]:
        """rosbag2's ``metadata.yaml`` content (format version 9) for what was written."""
        start = self._first_ns or 0
        duration = max(0, self._last_ns - start)
        total = sum(self.counts.values())
        topics = []
        for topic, (_cid, msgtype, kind) in self._channels.items():
            _text, type_hash = message_definition(msgtype)
            topics.append(
                {
                    "message_count": self.counts[topic],
                    "topic_metadata": {
                        "name": topic,
                        "type": msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": qos_profiles(kind),
                        "type_description_hash": type_hash,
                    },
                }
            )
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "relative_file_paths": [self.file.name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": topics,
            "compression_format": "",  # the chunks are compressed inside the MCAP file, not the file
            "compression_mode": "",
            "files": [
                {
                    "path": self.file.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": total,
                }
            ],
            "custom_data": dict(self._custom_data),
            "ros_distro": "kilted",
        }


def write_bag(
    path: str | Path,
    messages: Iterable[tuple[str, str, int, Any]],
    storage: str = "mcap",
    qos: Mapping[str, str] | None = None,
    custom_data: Mapping[str, str] | None = None,
    chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    compression: str = "zstd",
) -> Path:
    """Write ``(topic, msgtype, log_time_ns, rosbags message)`` tuples to a new bag; return its path.

    Raises:
        BagError: as :class:`BagWriter`.
    """
    qos = qos or {}
    with BagWriter(path, storage, chunk_bytes, custom_data, compression) as writer:
        for topic, msgtype, stamp_ns, msg in messages:
            writer.add_topic(topic, msgtype, qos.get(topic, "reliable"))
            writer.write_message(topic, stamp_ns, msg)
    return Path(path)
