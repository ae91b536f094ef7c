"""Repairing a damaged bag: a closed, indexed copy of everything it still holds.

The copy is a new bag folder (``metadata.yaml``, MCAP with its summary rebuilt), readable by rosbags,
the ``mcap`` library and Foxglove. The damaged bag is never modified.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from tentacle_core.bags.errors import BagError
from tentacle_core.bags.reader import read_messages
from tentacle_core.bags.writer import BagWriter


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair` did.

    Attributes:
        source: the damaged bag.
        output: the repaired copy.
        messages: messages copied.
        bytes_recovered: bytes of the damaged file that were read.
        file_bytes: its size.
        was_complete: the source was a closed, intact bag already (the copy is then a plain copy).
        warning: what was lost (empty when nothing was).
        lost_counts: topic -> messages lost, when the damaged bag's metadata says.
    """

    source: Path
    output: Path
    messages: int
    bytes_recovered: int
    file_bytes: int
    was_complete: bool = False
    warning: str = ""
    lost_counts: dict[str, int] = field(default_factory=dict)


def default_output(path: str | Path) -> Path:
    """``<bag>_repaired`` next to the bag folder (or next to the file's folder)."""
    p = Path(path)
    src = p if p.is_dir() else p.parent if p.suffix in (".mcap", ".db3") and p.parent.name else p
    return src.with_name(src.name + "_repaired")


def repair(path: str | Path, output: str | Path | None = None, storage: str = "mcap") -> RepairReport:
    """Write a closed, indexed bag (with ``metadata.yaml``) from a damaged or interrupted one.

    Args:
        path: the damaged bag folder (or its storage file).
        output: the new bag folder; default ``<bag>_repaired`` next to it.
        storage: storage of the repaired bag (``mcap``).

    Raises:
        BagError: not a bag, nothing could be recovered, or ``output`` exists.
    """
    out = Path(output) if output is not None else default_output(path)
    if out.exists():
        raise BagError(f"{out} exists already: name another output folder (-o) or remove it")
    contents = read_messages(path, tolerant=True)
    if not contents.topics:
        raise BagError(f"{path}: nothing recoverable (no complete chunk with a topic)")
    src = Path(path)
    custom = {**contents.custom_data, "repaired_from": str(src.resolve())}
    with BagWriter(out, storage=storage, custom_data=custom) as writer:
        for topic, info in contents.topics.items():
            if info.msgtype:
                writer.add_topic(topic, info.msgtype, info.qos)
        for msg in contents.messages:
            if msg.topic in writer.counts:
                writer.write(msg.topic, msg.log_time_ns, msg.data)
    return RepairReport(
        src,
        out,
        len(contents.messages),
        contents.bytes_recovered,
        contents.file_bytes,
        contents.complete,
        contents.warning,
        dict(contents.lost_counts),
    )
