"""Recovery of a bag whose recorder died: salvage the unfinished MCAP file chunk by chunk and
rebuild metadata.yaml from the files themselves (pure Python: mcap, no rclpy).

``bag_writer`` builds bags to be recoverable (split files, closed ones listed in metadata.yaml, the
open one flushed every second); ``recover`` makes such a bag whole, losing what arrived after the
last flush. ``play --recover-only`` and the wheel install's ``ros2 bag reindex`` call it.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as McapFileWriter
from rosbags.interfaces import Qos

from slip_recording.bag_writer import (
    MCAP_MAGIC,
    FileStats,
    add_rosbag2_record,
    load_yaml,
    parse_qos_text,
    write_metadata,
)


def mcap_is_finished(path: Path) -> bool:
    """True when the file ends with an MCAP footer and magic (it was closed)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 2 * len(MCAP_MAGIC) + 29:
                return False
            f.seek(-len(MCAP_MAGIC), os.SEEK_END)
            if f.read() != MCAP_MAGIC:
                return False
            f.seek(0)
            return make_reader(f).get_summary() is not None
    except (OSError, McapError, ValueError, struct.error):
        return False


def salvage_mcap(path: Path, out: Path) -> int:
    """Copy every complete, CRC-valid chunk of an unfinished MCAP file into a finished one at out.

    Returns the number of messages kept. Stops at the first truncated or corrupt record.
    """
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    profile, library = "ros2", "slip_recording.recovery"
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=False)
        try:
            for record in reader.records:
                records = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
                for r in records:
                    if isinstance(r, Schema):
                        schemas[r.id] = r
                    elif isinstance(r, Channel):
                        channels[r.id] = r
                    elif isinstance(r, Message):
                        messages.append(r)
                    elif type(r).__name__ == "Header":
                        profile = r.profile or profile
        except Exception:  # noqa: BLE001 - any parse error marks the end of the salvageable data
            pass
    with open(out, "wb") as f:
        writer = McapFileWriter(f, compression=CompressionType.ZSTD)
        writer.start(profile=profile, library=library)
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in sorted(schemas.items())}
        channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                                                    dict(c.metadata))
                       for cid, c in sorted(channels.items())}
        kept, per_channel = 0, {cid: 0 for cid in channel_ids}
        for m in messages:
            if m.channel_id in channel_ids:
                writer.add_message(channel_ids[m.channel_id], log_time=m.log_time, data=m.data,
                                   publish_time=m.publish_time, sequence=m.sequence)
                kept += 1
                per_channel[m.channel_id] += 1
        times = [m.log_time for m in messages if m.channel_id in channel_ids]
        topics = [(c.topic, schemas[c.schema_id].name if c.schema_id in schemas else "",
                   parse_qos_text(c.metadata.get("offered_qos_profiles", "")), c.metadata.get("topic_type_hash", ""),
                   per_channel[cid]) for cid, c in sorted(channels.items())]
        add_rosbag2_record(writer, FileStats(path.name, min(times, default=0), max(times, default=0), kept,
                                              {t[0]: t[4] for t in topics}), topics)
        writer.finish()
        f.flush()
        os.fsync(f.fileno())
    return kept


def _file_index(path: Path) -> tuple[int, str]:
    stem = path.stem.rsplit("_", 1)
    return (int(stem[1]), path.name) if len(stem) == 2 and stem[1].isdigit() else (1 << 30, path.name)


def scan_files(path: Path) -> tuple[list[FileStats], list[tuple[str, str, list[Qos], str, int]]]:
    """File statistics and topics (name, type, QoS, hash, count) from finished MCAP files."""
    files: list[FileStats] = []
    topics: dict[str, list] = {}
    for mcap_path in sorted(Path(path).glob("*.mcap"), key=_file_index):
        with open(mcap_path, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None:
            raise ValueError(f"{mcap_path.name} is not a finished MCAP file")
        stats = summary.statistics
        counts: dict[str, int] = {}
        for cid, channel in summary.channels.items():
            n = stats.channel_message_counts.get(cid, 0) if stats else 0
            counts[channel.topic] = counts.get(channel.topic, 0) + n
            if channel.topic not in topics:
                schema = summary.schemas.get(channel.schema_id)
                qos = parse_qos_text(channel.metadata.get("offered_qos_profiles", ""))
                topics[channel.topic] = [channel.topic, schema.name if schema else "", qos,
                                         channel.metadata.get("topic_type_hash", ""), 0]
            topics[channel.topic][4] += n
        count = stats.message_count if stats else 0
        files.append(FileStats(mcap_path.name, stats.message_start_time if count else 0,
                               stats.message_end_time if count else 0, count, counts))
    return files, [tuple(t) for t in topics.values()]


@dataclass
class RecoveryReport:
    recovered: dict[str, int]       # file -> messages salvaged
    message_count: int
    files: list[str]


def bag_state(path: str | Path) -> str:
    """'complete', 'recording' (or died while recording), or 'missing'."""
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        return "missing"
    info = load_yaml(meta.read_text()).get("rosbag2_bagfile_information", {})
    return (info.get("custom_data") or {}).get("slip.state", "complete")


def recover(path: str | Path) -> RecoveryReport:
    """Make a bag left by a dead recorder whole: salvage unfinished files, rebuild metadata.yaml.

    Safe on a complete bag (it only rewrites metadata.yaml from the files). Never run it on a bag
    that is still being recorded.
    """
    path = Path(path)
    if not path.is_dir():
        raise ValueError(f"{path} is not a bag directory")
    custom: dict[str, str] = {}
    meta = path / "metadata.yaml"
    if meta.is_file():
        info = load_yaml(meta.read_text()).get("rosbag2_bagfile_information", {})
        custom = dict(info.get("custom_data") or {})
    recovered: dict[str, int] = {}
    for mcap_path in sorted(path.glob("*.mcap"), key=_file_index):
        if mcap_is_finished(mcap_path):
            continue
        tmp = mcap_path.with_suffix(".mcap.recovering")
        recovered[mcap_path.name] = salvage_mcap(mcap_path, tmp)
        os.replace(tmp, mcap_path)
    files, topics = scan_files(path)
    if recovered or custom.get("slip.state") != "complete":
        custom["slip.state"] = "recovered"
        custom["slip.recovered_files"] = ",".join(f"{k}:{v}" for k, v in recovered.items())
    write_metadata(path, files, topics, custom)
    return RecoveryReport(recovered, sum(f.count for f in files), [f.path for f in files])
