"""Read the messages of a rosbag2 bag (MCAP storage) as raw CDR or decoded (pure Python: rosbags,
mcap; no rclpy).

Message types are decoded with the definitions stored in the bag when it has them (rosbags
AnyReader), else with the slip_msgs definitions of this workspace; a bag whose recorder died before
writing ``metadata.yaml`` is read straight from its ``.mcap`` files. ``FlatDecoder`` reads a few
leaf fields of a CDR message without deserialising the rest, for the analysis of ~10^5 messages.
"""
from __future__ import annotations

import struct
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Sequence

from slip_common.typestore import fleet_typestore

PROGRESS_EVERY = 2.0   # wall s between progress lines

Progress = Optional[Callable[[str], None]]


def iter_raw(bag: str | Path, topics: Callable[[str], bool],
             progress: Progress = None) -> Iterator[tuple[str, str, bytes, Any]]:
    """Yield (topic, msgtype, CDR bytes, typestore that decodes them) for the topics accepted
    by ``topics``, in log-time order (per file, for a bag without metadata.yaml)."""
    bag = Path(bag)
    if not bag.is_dir():
        raise FileNotFoundError(f"no bag at {bag}")
    ours = fleet_typestore()
    if (bag / "metadata.yaml").is_file():
        from rosbags.highlevel import AnyReader, AnyReaderError

        try:
            reader = AnyReader([bag], default_typestore=ours)
            reader.open()
        except AnyReaderError:
            reader = None      # e.g. a type hash the bag and rosbags disagree on: decode ourselves
        if reader is not None:
            try:
                conns = [c for c in reader.connections if topics(c.topic)]
                total = sum(int(c.msgcount or 0) for c in conns)
                store = reader.typestore
                stores = {c.msgtype: store if c.msgtype in store.fielddefs else ours for c in conns}
                yield from _counted(((c.topic, c.msgtype, raw, stores[c.msgtype])
                                     for c, _, raw in reader.messages(connections=conns)),
                                    total, bag, progress)
            finally:
                reader.close()
            return
        from rosbags.rosbag2 import Reader

        with Reader(bag) as raw_reader:
            conns = [c for c in raw_reader.connections if topics(c.topic)]
            total = sum(int(c.msgcount or 0) for c in conns)
            yield from _counted(((c.topic, c.msgtype, raw, ours)
                                 for c, _, raw in raw_reader.messages(connections=conns)),
                                total, bag, progress)
        return
    files = sorted(bag.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"{bag} holds neither metadata.yaml nor .mcap files")
    yield from _counted(_iter_mcap(files, topics, ours), 0, bag, progress)


def iter_messages(bag: str | Path, topics: Callable[[str], bool],
                  progress: Progress = None) -> Iterator[tuple[str, str, Any]]:
    """Yield (topic, msgtype, deserialised message) for the topics accepted by ``topics``."""
    for topic, msgtype, raw, store in iter_raw(bag, topics, progress):
        yield topic, msgtype, store.deserialize_cdr(raw, msgtype)


def _iter_mcap(files: list[Path], topics: Callable[[str], bool], store) -> Iterator[tuple[str, str, Any]]:
    """Fallback without metadata.yaml: the MCAP files directly (log-time order within a file)."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    for path in files:
        with open(path, "rb") as f:
            # Streaming reader: works on a file cut short by a crash (no summary, no index).
            it = NonSeekingReader(f).iter_messages(log_time_order=False)
            while True:
                try:
                    schema, channel, message = next(it)
                except StopIteration:
                    break
                except (McapError, EOFError, ValueError):
                    break          # truncated tail: keep what was complete
                if schema is None or not topics(channel.topic):
                    continue
                yield channel.topic, schema.name, message.data, store


# CDR primitive types: struct code and size (= alignment)
_PRIMITIVES = {"bool": ("?", 1), "byte": ("B", 1), "char": ("B", 1), "uint8": ("B", 1), "int8": ("b", 1),
               "uint16": ("H", 2), "int16": ("h", 2), "uint32": ("I", 4), "int32": ("i", 4),
               "uint64": ("Q", 8), "int64": ("q", 8), "float32": ("f", 4), "float64": ("d", 8)}


class FlatDecoder:
    """Fast decoder of chosen leaf fields of a CDR (little-endian) message.

    Full deserialisation builds every nested object and covariance array (~0.1-0.5 ms per
    Odometry); the analysis needs a few numbers of ~10^5 messages. The decoder walks the type's
    field definitions once and turns them into a list of reads and skips, valid for types made of
    primitives, strings, nested messages and fixed arrays of primitives up to the last wanted
    field. ``decode(raw)`` returns the wanted fields in the order asked, or None when the bytes
    are not little-endian CDR (the caller then deserialises fully). Build with ``compile``,
    which returns None for a type it cannot walk.
    """

    def __init__(self, ops: list[tuple]) -> None:
        self.ops = ops
        self.size = sum(1 for op in ops if op[0] == "val" and op[3] is not None)

    @classmethod
    def compile(cls, store, msgtype: str, wanted: Sequence[str]) -> Optional["FlatDecoder"]:
        want = {w: i for i, w in enumerate(wanted)}
        ops: list[tuple] = []
        found: set[str] = set()

        def walk(typename: str, prefix: str) -> bool:
            if typename not in store.fielddefs:
                return False
            for fname, (node, desc) in store.fielddefs[typename][1]:
                if len(found) == len(want):
                    return True
                path = f"{prefix}{fname}"
                kind = getattr(node, "name", str(node))
                if kind == "BASE":
                    base = desc[0]
                    if base == "string":
                        ops.append(("str",))
                        if path in want:
                            return False            # strings are only skipped
                    elif base in _PRIMITIVES:
                        code, size = _PRIMITIVES[base]
                        ops.append(("val", struct.Struct("<" + code), size, want.get(path)))
                        if path in want:
                            found.add(path)
                    else:
                        return False
                elif kind == "NAME":
                    if not walk(desc, path + "."):
                        return False
                elif kind == "ARRAY":
                    (sub_node, sub_desc), count = desc
                    if getattr(sub_node, "name", "") != "BASE" or sub_desc[0] not in _PRIMITIVES:
                        return False
                    ops.append(("skip", _PRIMITIVES[sub_desc[0]][1], int(count)))
                else:
                    return False                    # sequences: variable layout, not needed
            return True

        try:
            ok = walk(msgtype, "") and len(found) == len(want)
        except (KeyError, TypeError, ValueError):
            ok = False
        return cls(ops) if ok else None

    def decode(self, raw: bytes) -> Optional[list]:
        if len(raw) < 4 or raw[1] != 1:             # encapsulation: CDR_LE is 0x00 0x01
            return None
        out: list = [None] * self.size
        pos = 0                                     # offset in the payload, after the 4-byte header
        base = 4
        for op in self.ops:
            if op[0] == "val":
                _, st, size, idx = op
                pos = (pos + size - 1) & ~(size - 1)
                if idx is not None:
                    out[idx] = st.unpack_from(raw, base + pos)[0]
                pos += size
            elif op[0] == "str":
                pos = (pos + 3) & ~3
                (n,) = _U32.unpack_from(raw, base + pos)
                pos += 4 + n
            else:
                _, size, count = op
                pos = (pos + size - 1) & ~(size - 1)
                pos += size * count
        if base + pos > len(raw):
            return None
        return out


_U32 = struct.Struct("<I")


def _counted(it: Iterator, total: int, bag: Path, progress: Progress) -> Iterator:
    last = time.monotonic()
    n = 0
    for item in it:
        n += 1
        if progress is not None and time.monotonic() - last > PROGRESS_EVERY:
            last = time.monotonic()
            of = f"/{total} ({100.0 * n / total:.0f} %)" if total else ""
            progress(f"  reading {bag}: {n}{of} messages")
        yield item
    if progress is not None:
        progress(f"  read {bag}: {n} messages")
