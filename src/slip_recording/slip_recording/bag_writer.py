"""rosbag2 bags with MCAP storage, written from raw CDR bytes (pure Python: rosbags + mcap, no rclpy).

A bag is the directory rosbag2 uses: `metadata.yaml` (format version 9) plus MCAP files
`<bag>_0.mcap`, `<bag>_1.mcap`, ... Every MCAP file carries the `ros2` profile, one `ros2msg`
schema per type (the full message definition, as `ros2 bag record` stores it) and one `cdr`
channel per topic whose metadata holds the offered QoS profiles (YAML, version-9 layout) and the
RIHS01 type hash. `ros2 bag info`/`play` of a system install, rosbags' `AnyReader` and MCAP tools
all read it.

Stamps (all sim time, ns). write_received(topic, receive_ns, data) applies the bag's stamp policy:
- "header" (the recorder's default): a message whose type starts with std_msgs/Header is stamped
  with its header stamp, read straight from the CDR bytes (no deserialisation), when that stamp is
  set and not ahead of the receive clock by more than HEADER_AHEAD_NS; every other message (the
  clock, acks, events, ring messages, latched maps stamped 0) with the receive-time sim clock, the
  last /clock value seen when it was taken. A recorder that lags the lockstep (it is not a step
  acker) therefore still files sensor data, commands and estimates at the sim time they belong to;
- "receive": every message with the receive-time sim clock, as `ros2 bag record --use-sim-time`.
The MCAP log time (what the bag's start, duration and playback use) carries that stamp; the MCAP
publish time always carries the receive-time sim clock, so both are in the bag.

Crash recovery. A killed recorder must not lose the run, so the bag is built to be recoverable:
- the bag is split into files every `split_duration` of bag time; each file is closed (summary,
  indexes, footer) when the next one starts, and metadata.yaml is rewritten atomically to list
  the closed files only, so a bag whose recorder died is readable as it stands, minus the open file;
- the open file is flushed (current chunk closed and written, CRC-protected) every checkpoint(),
  which the recorder calls once a second;
- ``slip_recording.recovery.recover(path)`` scans an unfinished file chunk by chunk, keeps every
  complete chunk, rewrites it as a finished MCAP file and rebuilds metadata.yaml from the files
  themselves: the loss is what arrived after the last checkpoint.
"""
from __future__ import annotations

import os
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import yaml
from mcap.writer import CompressionType
from mcap.writer import Writer as McapFileWriter
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.typesys.store import Typestore

from slip_common.typestore import fleet_typestore

BAG_VERSION = 9
ROS_DISTRO = "jazzy"
STAMP_POLICIES = {
    "header": "log_time = header stamp for std_msgs/Header-first types when set (zero counts as set in "
              "the first second of sim time), else the receive-time sim clock (/clock at receipt); "
              "publish_time = receive-time sim clock",
    "receive": "log_time = publish_time = receive-time sim clock (/clock at receipt)",
}
HEADER_AHEAD_NS = 1_000_000_000     # a header stamp further ahead of the receive clock is not sim time
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
MCAP_MAGIC = b"\x89MCAP0\r\n"
_HEADER = "std_msgs/msg/Header"


# ---- types --------------------------------------------------------------------------------------

def header_first(typestore: Typestore, msgtype: str) -> bool:
    """True when the type's first field is a std_msgs/Header (its stamp sits at a fixed CDR offset)."""
    fields = typestore.fielddefs[msgtype][1]
    return bool(fields) and fields[0][1][0].name == "NAME" and fields[0][1][1] == _HEADER


def cdr_header_stamp(data: bytes | memoryview) -> int | None:
    """Header stamp (ns) of a CDR message whose first field is std_msgs/Header, or None."""
    if len(data) < 12:
        return None
    sec, nsec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    ns = sec * 1_000_000_000 + nsec
    return ns if ns >= 0 else None


# ---- QoS ----------------------------------------------------------------------------------------

_ZERO = QosTime(0, 0)


def make_qos(reliability: str, durability: str = "volatile", depth: int = 10,
             history: str = "keep_last") -> Qos:
    """An offered QoS profile by policy names (lower case, as rosbag2's metadata spells them)."""
    return Qos(QosHistory[history.upper()], int(depth), QosReliability[reliability.upper()],
               QosDurability[durability.upper()], _ZERO, _ZERO, QosLiveliness.SYSTEM_DEFAULT, _ZERO, False)


_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def parse_qos_text(text: str) -> list[Qos]:
    """Offered QoS profiles from their YAML text (libyaml when available: rosbags' parser is slow)."""
    items = yaml.load(text, Loader=_Loader) if text else []
    return parse_qos(items or [])


def load_yaml(text: str):
    return yaml.load(text, Loader=_Loader)


def qos_yaml(profiles: Sequence[Qos]) -> str:
    """Offered QoS profiles as the YAML string MCAP channel metadata carries (version-9 layout)."""
    return yaml.safe_dump(dump_qos_v9(list(profiles)), default_flow_style=False, sort_keys=False).strip()


# ---- writing ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TopicSpec:
    name: str
    msgtype: str
    qos: tuple[Qos, ...]           # offered profiles of the topic's publishers


@dataclass
class _Topic:
    spec: TopicSpec
    msgdef: str
    rihs01: str
    header_first: bool
    count: int = 0                  # in closed files
    count_open: int = 0             # in the open file


@dataclass
class FileStats:
    path: str
    start: int
    end: int
    count: int
    topic_counts: dict[str, int] = field(default_factory=dict)


class BagWriter:
    """Write one bag: topics first (add_topic), then write(topic, log_time_ns, cdr_bytes).

    Call checkpoint() periodically (the open file reaches the disk) and close() at the end.
    """

    def __init__(self, path: str | Path, topics: Iterable[TopicSpec] = (), *,
                 typestore: Typestore | None = None, split_duration_ns: int = 120_000_000_000,
                 compression: str = "zstd", chunk_size: int = 1 << 20, stamps: str = "header",
                 custom_data: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"{self.path} exists already; a bag is never overwritten in place")
        if compression not in COMPRESSION:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSION)}, got {compression!r}")
        if split_duration_ns < 0:
            raise ValueError("split_duration_ns must be >= 0 (0 = one file)")
        if stamps not in STAMP_POLICIES:
            raise ValueError(f"stamps must be one of {', '.join(STAMP_POLICIES)}, got {stamps!r}")
        self.stamps = stamps
        self.typestore = typestore or fleet_typestore()
        self.split_duration_ns = int(split_duration_ns)
        self.compression = COMPRESSION[compression]
        self.chunk_size = int(chunk_size)
        self.custom_data = {"slip.stamps": STAMP_POLICIES[stamps], **(custom_data or {})}
        self.topics: dict[str, _Topic] = {}
        self.closed_files: list[FileStats] = []
        self.closed = False
        self._file = None
        self._writer: McapFileWriter | None = None
        self._channel: dict[str, int] = {}
        self._schema: dict[str, int] = {}
        self._file_start = self._file_end = 0
        self._file_count = 0
        self._split_from = 0            # receive clock at which the open file started
        self.path.mkdir(parents=True)
        for spec in topics:
            self.add_topic(spec)
        self._write_metadata(state="recording")

    # -- topics --
    def add_topic(self, spec: TopicSpec) -> None:
        if spec.name in self.topics:
            raise ValueError(f"topic {spec.name} added twice")
        if spec.msgtype not in self.typestore.fielddefs:
            raise ValueError(f"unknown message type {spec.msgtype} for {spec.name}")
        msgdef, _ = self.typestore.generate_msgdef(spec.msgtype, ros_version=2)
        self.topics[spec.name] = _Topic(spec, msgdef, self.typestore.hash_rihs01(spec.msgtype),
                                        header_first(self.typestore, spec.msgtype))
        if self._writer is not None:
            self._register(self.topics[spec.name])

    def _register(self, topic: _Topic) -> None:
        assert self._writer is not None
        msgtype = topic.spec.msgtype
        if msgtype not in self._schema:
            self._schema[msgtype] = self._writer.register_schema(msgtype, "ros2msg", topic.msgdef.encode())
        self._channel[topic.spec.name] = self._writer.register_channel(
            topic.spec.name, "cdr", self._schema[msgtype],
            {"offered_qos_profiles": qos_yaml(topic.spec.qos), "topic_type_hash": topic.rihs01})

    # -- files --
    def _file_name(self, index: int) -> str:
        return f"{self.path.name}_{index}.mcap"

    def _open_file(self) -> None:
        name = self._file_name(len(self.closed_files))
        self._file = open(self.path / name, "xb")
        self._writer = McapFileWriter(self._file, chunk_size=self.chunk_size, compression=self.compression)
        self._writer.start(profile="ros2", library="slip_recording.bag_writer (mcap python)")
        self._channel, self._schema = {}, {}
        self._file_start, self._file_end, self._file_count = 2**63 - 1, 0, 0
        for topic in self.topics.values():
            self._register(topic)

    def _close_file(self) -> None:
        if self._writer is None:
            return
        counts = {name: topic.count_open for name, topic in self.topics.items()}
        stats = FileStats(self._file_name(len(self.closed_files)), self._file_start if self._file_count else 0,
                          self._file_end if self._file_count else 0, self._file_count, counts)
        add_rosbag2_record(self._writer, stats, [(t.spec.name, t.spec.msgtype, t.spec.qos, t.rihs01, t.count_open)
                                                  for t in self.topics.values()])
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        for topic in self.topics.values():
            topic.count += topic.count_open
            topic.count_open = 0
        self.closed_files.append(stats)
        self._writer, self._file = None, None

    # -- messages --
    def write_received(self, topic: str, receive_ns: int, data: bytes | memoryview) -> None:
        """Append a message taken when the sim clock read receive_ns, stamped by the bag's policy."""
        entry = self.topics.get(topic)
        if entry is None:
            raise ValueError(f"topic {topic} was not added to the bag")
        stamp = receive_ns
        if self.stamps == "header" and entry.header_first:
            header = cdr_header_stamp(data)
            # a zero stamp is "unset", except in the first second, where it is the first step's
            # (its message can be taken after the next /clock tick)
            is_set = header is not None and (header > 0 or receive_ns <= HEADER_AHEAD_NS)
            if is_set and header <= receive_ns + HEADER_AHEAD_NS:
                stamp = header
        self.write(topic, stamp, data, publish_time_ns=receive_ns, split_clock_ns=receive_ns)

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview,
              publish_time_ns: int | None = None, split_clock_ns: int | None = None) -> None:
        """Append one serialized (CDR) message with MCAP log time log_time_ns (ns, >= 0).

        Files are split on split_clock_ns (default: the log time), which should not go backwards.
        """
        if self.closed:
            raise ValueError("bag is closed")
        entry = self.topics.get(topic)
        if entry is None:
            raise ValueError(f"topic {topic} was not added to the bag")
        if log_time_ns < 0:
            raise ValueError(f"negative stamp {log_time_ns} on {topic}")
        split_clock = log_time_ns if split_clock_ns is None else split_clock_ns
        if self._writer is None:
            self._open_file()
            self._split_from = split_clock
        elif (self.split_duration_ns and self._file_count
              and split_clock - self._split_from >= self.split_duration_ns):
            self._close_file()
            self._write_metadata(state="recording")
            self._open_file()
            self._split_from = split_clock
        if publish_time_ns is None or publish_time_ns < 0:
            publish_time_ns = log_time_ns
        self._writer.add_message(self._channel[topic], log_time=int(log_time_ns),
                                 data=bytes(data), publish_time=int(publish_time_ns))
        entry.count_open += 1
        self._file_count += 1
        self._file_start = min(self._file_start, log_time_ns)
        self._file_end = max(self._file_end, log_time_ns)

    def checkpoint(self) -> None:
        """Close the current chunk and hand the open file's bytes to the OS (survives SIGKILL)."""
        if self._writer is not None and not self.closed:
            self._writer.flush()

    def counts(self) -> dict[str, int]:
        return {name: t.count + t.count_open for name, t in self.topics.items()}

    def close(self) -> None:
        """Finish the open file and write the final metadata.yaml (idempotent)."""
        if self.closed:
            return
        if self._writer is None and not self.closed_files:
            self._open_file()       # an empty bag still gets one valid file
        self._close_file()
        self.closed = True
        self._write_metadata(state="complete")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- metadata --
    def _write_metadata(self, state: str) -> None:
        topics = [(t.spec.name, t.spec.msgtype, t.spec.qos, t.rihs01, t.count) for t in self.topics.values()]
        write_metadata(self.path, self.closed_files, topics, {**self.custom_data, "slip.state": state})


_Dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def write_metadata(path: Path, files: Sequence[FileStats],
                   topics: Sequence[tuple[str, str, Sequence[Qos], str, int]],
                   custom_data: dict[str, str]) -> None:
    """Write metadata.yaml (rosbag2 format version 9) atomically."""
    info = bag_info(files, topics, custom_data)
    tmp = path / "metadata.yaml.tmp"
    tmp.write_text(yaml.dump({"rosbag2_bagfile_information": info}, Dumper=_Dumper, default_flow_style=False,
                             sort_keys=False))
    os.replace(tmp, path / "metadata.yaml")


def add_rosbag2_record(writer: McapFileWriter, stats: FileStats,
                        topics: Sequence[tuple[str, str, Sequence[Qos], str, int]]) -> None:
    """The `rosbag2` metadata record rosbag2's MCAP plugin writes into each file (format version,
    distro), so `ros2 bag reindex` and the plugin's QoS parsing know the layout."""
    info = bag_info([stats], topics, {})
    writer.add_metadata("rosbag2", {"serialized_metadata": yaml.dump(info, Dumper=_Dumper, sort_keys=False),
                                    "ROS_DISTRO": ROS_DISTRO})


def bag_info(files: Sequence[FileStats], topics: Sequence[tuple[str, str, Sequence[Qos], str, int]],
             custom_data: dict[str, str]) -> dict:
    """The rosbag2_bagfile_information mapping (format version 9)."""
    with_messages = [f for f in files if f.count]
    start = min((f.start for f in with_messages), default=0)
    end = max((f.end for f in with_messages), default=0)
    info = {
        "version": BAG_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": max(0, end - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.count for f in files),
        "topics_with_message_count": [
            {"topic_metadata": {"name": name, "type": msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": dump_qos_v9(list(qos)),
                                "type_description_hash": rihs01},
             "message_count": count}
            for name, msgtype, qos, rihs01, count in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [{"path": f.path, "starting_time": {"nanoseconds_since_epoch": f.start},
                   "duration": {"nanoseconds": max(0, f.end - f.start)}, "message_count": f.count}
                  for f in files],
        "custom_data": dict(custom_data),
        "ros_distro": ROS_DISTRO,
    }
    return info


def remove_bag(path: str | Path) -> None:
    """Delete a bag directory, refusing anything that holds more than a bag's files."""
    path = Path(path)
    if not path.exists():
        return
    allowed = {".mcap", ".yaml", ".tmp", ".recovering", ".db3"}
    others = [p.name for p in path.iterdir() if p.is_dir() or not any(p.name.endswith(s) for s in allowed)]
    if not path.is_dir() or others:
        raise ValueError(f"{path} is not a bag directory (holds {others[:3]}); not removing it")
    shutil.rmtree(path)
