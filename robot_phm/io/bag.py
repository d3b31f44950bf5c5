"""MCAP bags in the ros2 profile: a writer for raw CDR messages and a reader that decodes them.

Schemas are the ros2msg definitions of the rosbags Jazzy typestore, so the files open in
Foxglove, rosbags and mcap_ros2 alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_typestore

_TYPESTORE = None


def typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


class BagError(ValueError):
    """A bag cannot be read (missing, not MCAP, corrupt, or without the expected topics)."""


class McapRecorder:
    """Write raw CDR messages of named types to an MCAP file (ros2 profile)."""

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        # Small chunks: a recorder that is killed loses at most the last 256 kB.
        self.writer = Writer(self._file, compression=CompressionType.ZSTD, chunk_size=256 * 1024)
        self.writer.start(profile="ros2", library="robot_phm")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.count = 0

    def channel(self, topic: str, typename: str) -> int:
        """Register (once) and return the channel of a topic; typename like sensor_msgs/msg/Image."""
        if topic not in self.channels:
            if typename not in self.schemas:
                text, _ = typestore().generate_msgdef(typename)
                self.schemas[typename] = self.writer.register_schema(
                    name=typename, encoding="ros2msg", data=text.encode())
            self.channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self.schemas[typename])
        return self.channels[topic]

    def write_message(self, topic: str, msg, log_time_ns: int) -> None:
        """Write a rosbags message (as read_messages yields, or made by the builders below)."""
        typename = msg.__msgtype__
        self.write(topic, typename, bytes(typestore().serialize_cdr(msg, typename)), log_time_ns)

    def write(self, topic: str, typename: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        self.writer.add_message(channel_id=self.channel(topic, typename), log_time=log_time_ns,
                                data=data, publish_time=publish_time_ns or log_time_ns,
                                sequence=self.count)
        self.count += 1

    def close(self) -> None:
        if self._file is not None:
            self.writer.finish()
            self._file.close()
            self._file = None


def _type(name: str):
    return typestore().types[name]


def _stamp(seconds: float):
    sec = int(seconds // 1)
    return _type("builtin_interfaces/msg/Time")(sec=sec, nanosec=int(round((seconds - sec) * 1e9))
                                                 % 1_000_000_000)


def diagnostic_array(stamp: float, statuses):
    """Return a diagnostic_msgs/DiagnosticArray of (name, level, message, hardware_id, values)
    rows, written as the nodes write theirs (io.messages.diagnostic_status)."""
    from .messages import LEVELS, value_text

    status, pair = _type("diagnostic_msgs/msg/DiagnosticStatus"), _type(
        "diagnostic_msgs/msg/KeyValue")
    header = _type("std_msgs/msg/Header")(stamp=_stamp(stamp), frame_id="")
    return _type("diagnostic_msgs/msg/DiagnosticArray")(header=header, status=[
        status(level=LEVELS[level][0], name=name, message=message, hardware_id=hardware_id,
               values=[pair(key=str(k), value=value_text(v)) for k, v in values.items()])
        for name, level, message, hardware_id, values in statuses])


def string_message(text: str):
    return _type("std_msgs/msg/String")(data=text)


def float64_array(labels, values):
    """Return a std_msgs/Float64MultiArray with its labels in layout.dim[0].label, ';'-joined,
    as the estimator publishes /phm/joint_health."""
    dim = _type("std_msgs/msg/MultiArrayDimension")(label=";".join(labels), size=len(values),
                                                     stride=len(values))
    layout = _type("std_msgs/msg/MultiArrayLayout")(dim=[dim], data_offset=0)
    return _type("std_msgs/msg/Float64MultiArray")(layout=layout,
                                                    data=np.asarray(values, dtype=np.float64))


MAGIC = b"\x89MCAP0\r\n"


@dataclass
class BagReport:
    """How a bag was read: whole, or salvaged from a file its writer never closed."""

    salvaged: bool = False
    messages: int = 0                  # messages read (of the topics asked for)
    reason: str = ""                   # why a salvage read stopped

    def describe(self, path) -> str:
        return (f"{path}: not closed by its writer (killed?); salvaged {self.messages} messages "
                f"from its complete chunks ({self.reason})")


def read_messages(path, topics: set[str] | None = None, report: BagReport | None = None, *,
                  raw: bool = False):
    """Yield (topic, typename, log_time_ns, message) in log-time order, decoded with rosbags
    (raw: with the message's CDR bytes as recorded after it, for a copy that is exact).

    A file without its closing footer (a recorder killed with SIGKILL) is read linearly: every
    complete chunk is recovered, in the order it was written (the recorder's log-time order),
    and `report` says so.
    """
    path = Path(path)
    if path.is_dir():
        found = sorted(path.glob("*.mcap"))
        if not found:
            raise BagError(f"{path}: no .mcap file in this folder")
        path = found[0]
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    report = report if report is not None else BagReport()
    store = typestore()

    def decode(schema, channel, message):
        typename = schema.name if "/msg/" in schema.name else schema.name.replace("/", "/msg/", 1)
        try:
            decoded = store.deserialize_cdr(message.data, typename)
        except (KeyError, ValueError, TypeError) as exc:
            raise BagError(f"{path}: message on {channel.topic} at {message.log_time} ns "
                           f"does not decode as {typename} ({exc})") from None
        report.messages += 1
        if raw:
            return channel.topic, typename, message.log_time, decoded, bytes(message.data)
        return channel.topic, typename, message.log_time, decoded

    try:
        with open(path, "rb") as handle:
            closed = _ends_with_magic(handle)
            reader = make_reader(handle)
            header = reader.get_header()
            if header.profile not in ("ros2", ""):
                raise BagError(f"{path}: MCAP profile {header.profile!r}, expected ros2")
            if not closed:
                handle.seek(0)
                yield from _salvage(handle, topics, report, decode)
                return
            for schema, channel, message in reader.iter_messages(topics=list(topics) if topics
                                                                 else None, log_time_order=True):
                if schema is None or schema.encoding != "ros2msg":
                    continue
                yield decode(schema, channel, message)
    except BagError:
        raise
    except Exception as exc:            # mcap raises its own types for a damaged file
        raise BagError(f"{path}: not a readable MCAP file ({type(exc).__name__}: {exc})") from None


def _ends_with_magic(handle) -> bool:
    handle.seek(0, 2)
    size = handle.tell()
    if size < 2 * len(MAGIC):
        return False
    handle.seek(size - len(MAGIC))
    closed = handle.read(len(MAGIC)) == MAGIC
    handle.seek(0)
    return closed


def _salvage(handle, topics, report: BagReport, decode):
    """Yield what the complete records of an unclosed MCAP file hold, until the damage."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    report.salvaged = True
    schemas, channels = {}, {}
    records = StreamReader(handle, skip_magic=False).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            report.reason = "ended without a footer"
            return
        except Exception as exc:         # the torn last chunk (EndOfFile, a bad length, ...)
            report.reason = f"stopped at byte {handle.tell()}: {type(exc).__name__} {exc}".strip()
            return
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            schema = schemas.get(channel.schema_id) if channel else None
            if (channel is None or schema is None or schema.encoding != "ros2msg"
                    or (topics and channel.topic not in topics)):
                continue
            yield decode(schema, channel, record)
