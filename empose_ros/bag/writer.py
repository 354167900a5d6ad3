"""A rosbag2 (ROS 2 Jazzy) MCAP bag writer without ROS (MCAP records from the ``mcap`` package).

    with BagWriter("bags/run1", compression="zstd") as bag:
        bag.add_topic("/trackers", "empose_msgs/msg/TrackerArray", [qos.publisher_qos()])
        bag.write("/trackers", cdr_bytes, log_time_ns)

writes the directory ``bags/run1/`` with ``run1_0.mcap`` and, on :meth:`BagWriter.close`,
``metadata.yaml`` (layout: :mod:`empose_ros.bag.rosbag2`). Messages are CDR bytes as they travel on the
wire (``00 01 00 00`` header); log time = when the message was received or, for generated bags, its
header stamp; publish time = when it was sent (defaults to the log time).

**Crash safety.** Schema and channel records go to the file as topics are declared; messages are
collected in MCAP chunks (``chunk_size`` bytes, default 1 MiB as rosbag2's MCAP plugin, optionally zstd
or lz4 compressed). A chunk is closed when it is full or ``chunk_interval_s`` after its first message
and is then handed to the operating system at once (the file is unbuffered), so a process killed with
SIGKILL loses at most the open chunk: everything before it is read back by ``empose bag recover``
(:mod:`empose_ros.bag.recover`). A power loss can still lose what the OS had not written;
``fsync=True`` syncs every closed chunk.
"""
from __future__ import annotations

import os
import shutil
import struct
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

from empose_core.errors import DataFileError, InputError
from empose_ros import qos as Q
from empose_ros.bag import rosbag2 as R

COMPRESSIONS = ("none", "lz4", "zstd")
DEFAULT_CHUNK_SIZE = 1 << 20
_MAGIC = b"\x89MCAP0\r\n"


def library_id() -> str:
    """The MCAP header's library string, e.g. ``empose-0.1.0``."""
    from empose_core import __version__

    return f"empose-{__version__}"


class _Unbuffered:
    """The output file: every write goes to the OS at once (a ``BufferedWriter`` would keep the tail of a
    closed chunk in memory, lost on SIGKILL)."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "xb", buffering=0)
        self.fsync = False

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        done = 0
        while done < len(view):
            done += self._f.write(view[done:])
        return done

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        if self.fsync:
            os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


class _McapFile:
    """A lean chunked MCAP writer (MCAP spec v0, the layout of ``mcap.writer.Writer``): header; schema, channel
    and metadata records in the data section as they are declared; messages in chunks (each followed by its
    message indexes); then data end, the summary (schemas, channels, statistics, chunk and metadata indexes),
    the summary offsets and the footer with its CRC. Message records are packed directly (the hot path,
    several times less CPU than ``mcap.writer.Writer.add_message``); every other record comes from
    ``mcap.records``."""

    _MSG = struct.Struct("<BQHIQQ")

    def __init__(self, stream: Any, chunk_size: int, compression: str) -> None:
        self.s = stream
        self.chunk_size = chunk_size
        self.compression = compression
        self.chunk = bytearray()
        self.index: dict[int, list[tuple[int, int]]] = {}
        self.chunk_times = [0, 0]
        self.schemas: list[Any] = []
        self.channels: list[Any] = []
        self.chunk_indexes: list[Any] = []
        self.meta_indexes: list[Any] = []
        self.counts: dict[int, int] = {}
        self.times: list[int] | None = None
        self.metadata_count = 0

    @staticmethod
    def _records(*records: Any) -> bytes:
        from mcap.data_stream import RecordBuilder

        b = RecordBuilder()
        for r in records:
            r.write(b)
        return b.end()

    def _put(self, data: bytes) -> int:
        pos = self.s.tell()
        self.s.write(data)
        return pos

    def start(self, profile: str, library: str) -> None:
        from mcap.records import Header

        self._put(_MAGIC + self._records(Header(profile=profile, library=library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        from mcap.records import Schema

        sc = Schema(id=len(self.schemas) + 1, name=name, encoding=encoding, data=data)
        self.schemas.append(sc)
        self._put(self._records(sc))
        return sc.id

    def register_channel(self, topic: str, encoding: str, schema_id: int, metadata: Mapping[str, str]) -> int:
        from mcap.records import Channel

        ch = Channel(id=len(self.channels) + 1, topic=topic, message_encoding=encoding, schema_id=schema_id,
                     metadata=dict(metadata))
        self.channels.append(ch)
        self.counts[ch.id] = 0
        self._put(self._records(ch))
        return ch.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> bool:
        """Append a message; returns True when this closed (and wrote) the chunk."""
        if not self.index:
            self.chunk_times = [log_time, log_time]
        elif log_time < self.chunk_times[0]:
            self.chunk_times[0] = log_time
        elif log_time > self.chunk_times[1]:
            self.chunk_times[1] = log_time
        self.index.setdefault(channel_id, []).append((log_time, len(self.chunk)))
        self.chunk += self._MSG.pack(0x05, 22 + len(data), channel_id, sequence, log_time, publish_time)
        self.chunk += data
        self.counts[channel_id] += 1
        if self.times is None:
            self.times = [log_time, log_time]
        elif log_time < self.times[0]:
            self.times[0] = log_time
        elif log_time > self.times[1]:
            self.times[1] = log_time
        if len(self.chunk) > self.chunk_size:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and write it with its message indexes."""
        import zlib

        from mcap.records import Chunk, ChunkIndex, MessageIndex

        if not self.index:
            return
        raw = bytes(self.chunk)
        if self.compression == "zstd":
            import zstandard

            packed, name = zstandard.compress(raw), "zstd"
        elif self.compression == "lz4":
            import lz4.frame

            packed, name = lz4.frame.compress(raw), "lz4"
        else:
            packed, name = raw, ""
        start, end = self.chunk_times
        chunk = self._records(Chunk(compression=name, data=packed, message_start_time=start, message_end_time=end,
                                    uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw)))
        indexes = {}
        blob = bytearray()
        base = self.s.tell() + len(chunk)
        for cid, recs in self.index.items():
            indexes[cid] = base + len(blob)
            blob += self._records(MessageIndex(channel_id=cid, records=recs))
        pos = self._put(chunk + bytes(blob))
        self.chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=pos, chunk_length=len(chunk),
            message_index_offsets=indexes, message_index_length=len(blob), compression=name,
            compressed_size=len(packed), uncompressed_size=len(raw)))
        self.chunk = bytearray()
        self.index = {}

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        from mcap.records import Metadata, MetadataIndex

        rec = self._records(Metadata(name=name, metadata=dict(data)))
        pos = self._put(rec)
        self.meta_indexes.append(MetadataIndex(offset=pos, length=len(rec), name=name))
        self.metadata_count += 1

    def finish(self) -> None:
        import zlib

        from mcap.opcode import Opcode
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset

        self.flush()
        self._put(self._records(DataEnd(data_section_crc=0)))
        start = self.s.tell()
        stats = Statistics(attachment_count=0, channel_count=len(self.channels),
                           channel_message_counts=dict(self.counts), chunk_count=len(self.chunk_indexes),
                           message_count=sum(self.counts.values()),
                           message_start_time=self.times[0] if self.times else 0,
                           message_end_time=self.times[1] if self.times else 0, metadata_count=self.metadata_count,
                           schema_count=len(self.schemas))
        groups = [(Opcode.SCHEMA, self.schemas), (Opcode.CHANNEL, self.channels), (Opcode.STATISTICS, [stats]),
                  (Opcode.CHUNK_INDEX, self.chunk_indexes), (Opcode.METADATA_INDEX, self.meta_indexes)]
        summary = bytearray()
        offsets = []
        for op, recs in groups:
            if not recs:
                continue
            data = self._records(*recs)
            offsets.append(SummaryOffset(group_opcode=op, group_start=start + len(summary), group_length=len(data)))
            summary += data
        offset_start = start + len(summary)
        summary += self._records(*offsets)
        crc = zlib.crc32(bytes(summary))
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, start, offset_start), crc)
        footer = self._records(Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc))
        self._put(bytes(summary) + footer + _MAGIC)


class BagWriter:
    """Writes one rosbag2 MCAP bag (module docstring).

    Args:
        path: the bag directory to create (its name also names the ``.mcap`` file).
        compression: MCAP chunk compression, one of :data:`COMPRESSIONS`.
        chunk_size: close a chunk when it holds more than this many bytes.
        chunk_interval_s: also close it this many seconds (wall clock) after its first message
            (None = only by size); bounds what a SIGKILL can lose.
        custom_data: ``custom_data`` of ``metadata.yaml`` (string -> string).
        overwrite: replace an existing bag directory (else it must not exist).
        fsync: ``os.fsync`` after every closed chunk.
        file_name: the storage file's name (default ``<directory name>_0.mcap``, as rosbag2).

    Raises:
        InputError: bad options, or ``path`` exists (without ``overwrite``) or is a file.
        DataFileError: the directory cannot be created.
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = "zstd", chunk_size: int = DEFAULT_CHUNK_SIZE,
                 chunk_interval_s: float | None = 1.0, custom_data: Mapping[str, str] | None = None,
                 overwrite: bool = False, fsync: bool = False, file_name: str | None = None) -> None:
        if compression not in COMPRESSIONS:
            raise InputError(f"compression {compression!r}: expected one of {list(COMPRESSIONS)}")
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1024:
            raise InputError(f"chunk size {chunk_size!r}: expected an integer number of bytes >= 1024")
        if chunk_interval_s is not None and not chunk_interval_s > 0:
            raise InputError(f"chunk interval {chunk_interval_s!r}: expected a positive number of seconds")
        self.path = Path(path)
        if self.path.exists():
            if not self.path.is_dir():
                raise InputError(f"{self.path}: exists and is not a bag directory")
            if not overwrite:
                raise InputError(f"{self.path}: already exists (choose another name, or --force to replace it)")
            shutil.rmtree(self.path)
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            raise DataFileError(f"{self.path}: cannot create the bag directory ({exc.strerror or exc})") from None
        self.file_name = file_name or f"{self.path.name}_0.mcap"
        self.file_path = self.path / self.file_name
        self.compression = compression
        self.chunk_size = chunk_size
        self.chunk_interval_s = chunk_interval_s
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._stream = _Unbuffered(self.file_path)
        self._stream.fsync = fsync
        self._mcap = _McapFile(self._stream, chunk_size, compression)
        self._mcap.start(profile="ros2", library=library_id())
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.topics: dict[str, R.TopicCount] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.message_count = 0
        self.bytes_written = 0
        self._chunk_opened: float | None = None
        self.closed = False

    # -- topics -----------------------------------------------------------------------------------------
    def add_topic(self, name: str, typename: str, qos: Iterable[Q.QosSpec] = (), msgdef: str | None = None,
                  type_hash: str | None = None) -> None:
        """Declare a topic (once, before its first message).

        Args:
            name: resolved topic name (``/trackers``).
            typename: ``pkg/msg/Name``; must be in the empose typestore unless ``msgdef`` and ``type_hash``
                are given.
            qos: the offered QoS profiles of the topic's publishers (one per publisher; rosbag2 replays
                with them when they agree).
            msgdef: the concatenated ``ros2msg`` definition (default
                :func:`~empose_ros.bag.rosbag2.message_definition`).
            type_hash: ``RIHS01_...`` (default :func:`~empose_ros.bag.rosbag2.type_hash`; ``''`` = unknown).

        Raises:
            InputError: a second declaration of ``name``, a name not starting with '/', an unknown type.
        """
        self._check_open()
        if not name.startswith("/"):
            raise InputError(f"topic {name!r}: expected a resolved name starting with '/'")
        if name in self._channels:
            raise InputError(f"topic {name}: declared twice")
        profiles = tuple(qos)
        digest = R.type_hash(typename) if type_hash is None else type_hash
        if typename not in self._schemas:
            text = msgdef if msgdef is not None else R.message_definition(typename)
            self._schemas[typename] = self._mcap.register_schema(typename, R.SCHEMA_ENCODING, text.encode())
        self._channels[name] = self._mcap.register_channel(
            name, R.SERIALIZATION, self._schemas[typename],
            {"offered_qos_profiles": R.qos_yaml(profiles), "topic_type_hash": digest})
        self.topics[name] = R.TopicCount(name, typename, profiles, digest, 0)

    def has_topic(self, name: str) -> bool:
        return name in self._channels

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """An MCAP metadata record (``rosbag2`` is written by :meth:`close`)."""
        self._check_open()
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    # -- messages ---------------------------------------------------------------------------------------
    def write(self, topic: str, data: bytes | memoryview, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        """Append one CDR message to a declared topic.

        Raises:
            InputError: an undeclared topic, or a negative time.
        """
        if self.closed:
            self._check_open()
        cid = self._channels.get(topic)
        if cid is None:
            raise InputError(f"topic {topic}: not declared (add_topic first)")
        log_time_ns = int(log_time_ns)
        pub = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or pub < 0:
            raise InputError(f"topic {topic}: negative message time")
        data = bytes(data)
        closed = self._mcap.add_message(cid, log_time_ns, data, pub, int(sequence))
        self.topics[topic].count += 1
        self.message_count += 1
        self.bytes_written += len(data)
        if self.start_ns is None:
            self.start_ns = self.end_ns = log_time_ns
        elif log_time_ns < self.start_ns:
            self.start_ns = log_time_ns
        elif log_time_ns > self.end_ns:
            self.end_ns = log_time_ns
        if closed:
            self._chunk_opened = None
            self._stream.flush()
        elif self.chunk_interval_s is not None:
            if self._chunk_opened is None:
                self._chunk_opened = time.monotonic()
            elif time.monotonic() - self._chunk_opened > self.chunk_interval_s:
                self.flush()

    def flush(self) -> None:
        """Close the open chunk now and hand it to the OS."""
        self._check_open()
        self._mcap.flush()
        self._stream.flush()
        self._chunk_opened = None

    # -- closing ----------------------------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        """The ``metadata.yaml`` content for what was written so far."""
        return R.metadata_dict(relative_path=self.file_name, start_ns=self.start_ns or 0, end_ns=self.end_ns or 0,
                               topics=self.topics.values(), custom_data=self.custom_data or None)

    def close(self) -> Path:
        """Write the ``rosbag2`` metadata record, the MCAP summary and footer, then ``metadata.yaml``.
        Idempotent. Returns the bag directory."""
        if self.closed:
            return self.path
        text = R.dump_yaml(self.metadata())
        try:
            self._mcap.flush()
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": text, "ROS_DISTRO": R.ROS_DISTRO})
            self._mcap.finish()
            self._stream.flush()
        finally:
            self._stream.close()
            self.closed = True
        write_metadata_yaml(self.path, text)
        return self.path

    def _check_open(self) -> None:
        if self.closed:
            raise InputError(f"{self.path}: the bag is closed")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def write_metadata_yaml(bag_dir: str | os.PathLike, text: str) -> Path:
    """Write ``metadata.yaml`` atomically (a temporary file renamed over it)."""
    path = Path(bag_dir) / R.METADATA_FILE
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path
