"""``empose bag recover``: make a readable bag of an MCAP bag whose recorder died (SIGKILL, power loss, a
full disk), without ROS.

A recorder killed before it closed its bag leaves an MCAP file without summary and footer (and no
``metadata.yaml``); readers that start at the footer (rosbags, ``ros2 bag info``) refuse it. Every chunk
the writer had closed is complete in the file (:mod:`empose_ros.bag.writer` hands each closed chunk to the
OS at once), so the file is read **sequentially** from the start (``mcap.stream_reader``, chunk CRCs
checked) until the first incomplete or damaged record, and everything before it - schemas, channels with
their QoS and type hashes, messages, metadata - is written to a new, complete bag (``metadata.yaml`` and
summary included). What is lost: the chunk that was open when the recorder died.

In place (the default) the damaged file is kept beside the new one as ``<name>.mcap.damaged``. The same is
what ``mcap recover`` of the Go ``mcap`` CLI does; ``ros2 bag reindex`` then rebuilds ``metadata.yaml``.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from empose_core.errors import DataFileError, InputError
from empose_ros.bag import rosbag2 as R
from empose_ros.bag.writer import COMPRESSIONS, BagWriter


@dataclass
class RecoverReport:
    """What :func:`recover_bag` salvaged."""

    source: Path
    output: Path
    messages: int
    topics: dict[str, int]
    complete: bool            # the file had its footer: nothing was lost, it was only rewritten
    stopped_at: str           # why reading stopped ('' when complete)
    backup: Path | None = None
    warnings: list[str] = field(default_factory=list)


def _mcap_file(path: Path) -> Path:
    if path.is_file():
        if path.suffix != ".mcap":
            raise InputError(f"{path}: not an MCAP file (recover handles MCAP bags; sqlite3 bags are written "
                             "transactionally by rosbag2)")
        return path
    if not path.is_dir():
        raise DataFileError(f"{path}: no such bag directory or MCAP file")
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise DataFileError(f"{path}: no .mcap file in the bag directory")
    if len(files) > 1:
        raise InputError(f"{path}: {len(files)} .mcap files ({', '.join(f.name for f in files)}); give one of them")
    return files[0]


def _qos_list(text: str) -> list:
    from empose_ros.bag.rosbag2 import qos_from_profile

    if not text:
        return []
    try:
        items = yaml.safe_load(text) or []
    except yaml.YAMLError:
        return []
    return [qos_from_profile(d) for d in items if isinstance(d, dict)]


def recover_bag(path: str | os.PathLike, out: str | os.PathLike | None = None, compression: str = "zstd",
                backup: bool = True) -> RecoverReport:
    """Salvage an MCAP bag (module docstring).

    Args:
        path: the bag directory (holding one ``.mcap``) or the ``.mcap`` file.
        out: write the recovered bag to this new directory; None = in place (the damaged file is renamed to
            ``<name>.mcap.damaged`` unless ``backup`` is False, and ``metadata.yaml`` is (re)written).
        compression: chunk compression of the rewritten file.

    Raises:
        DataFileError: no MCAP file, or not even its header is readable.
        InputError: ``out`` exists, several ``.mcap`` files, bad options.
    """
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    if compression not in COMPRESSIONS:
        raise InputError(f"--compression {compression!r}: expected one of {list(COMPRESSIONS)}")
    src = Path(path)
    mcap_path = _mcap_file(src)
    bag_dir = src.parent if src.is_file() else src
    in_place = out is None
    target = bag_dir.with_name(bag_dir.name + ".recovering") if in_place else Path(out)
    if target.exists():
        if in_place:
            shutil.rmtree(target)
        else:
            raise InputError(f"--out {target}: already exists")
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    metadata: list[Any] = []
    warnings: list[str] = []
    complete, stopped = False, ""
    custom: dict[str, str] = {}
    old_meta = bag_dir / R.METADATA_FILE
    if old_meta.is_file():
        try:
            info = (yaml.safe_load(old_meta.read_text()) or {}).get("rosbag2_bagfile_information", {})
            custom = {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}
        except (yaml.YAMLError, AttributeError, OSError):
            pass
    writer = BagWriter(target, compression=compression, chunk_interval_s=None, custom_data=custom or None,
                       file_name=mcap_path.name if in_place else None)
    declared: set[int] = set()
    n = 0
    topics: dict[str, int] = {}
    try:
        with open(mcap_path, "rb") as f:
            reader = StreamReader(f, validate_crcs=True)
            try:
                for rec in reader.records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        channels[rec.id] = rec
                    elif isinstance(rec, Message):
                        ch = channels.get(rec.channel_id)
                        if ch is None:
                            warnings.append(f"a message of unknown channel {rec.channel_id} was skipped")
                            continue
                        if rec.channel_id not in declared:
                            sc = schemas.get(ch.schema_id)
                            if sc is None:
                                raise DataFileError(f"{mcap_path}: channel {ch.topic} has no schema record")
                            writer.add_topic(ch.topic, sc.name, _qos_list(ch.metadata.get("offered_qos_profiles", "")),
                                             msgdef=sc.data.decode("utf-8", "replace"),
                                             type_hash=ch.metadata.get("topic_type_hash") or _hash_or_empty(sc.name))
                            declared.add(rec.channel_id)
                        writer.write(ch.topic, rec.data, rec.log_time, rec.publish_time, rec.sequence)
                        n += 1
                        topics[ch.topic] = topics.get(ch.topic, 0) + 1
                    elif isinstance(rec, Metadata) and rec.name != "rosbag2":
                        metadata.append(rec)
                    elif isinstance(rec, Footer):
                        complete = True
            except Exception as exc:  # McapError (EndOfFile, CRC), struct.error, ... from a cut or damaged record
                stopped = _why(exc)
    except BaseException:
        writer.close()
        shutil.rmtree(target, ignore_errors=True)
        raise
    for ch_id, ch in channels.items():  # topics declared in the file without any message
        if ch_id not in declared and ch.schema_id in schemas:
            sc = schemas[ch.schema_id]
            writer.add_topic(ch.topic, sc.name, _qos_list(ch.metadata.get("offered_qos_profiles", "")),
                             msgdef=sc.data.decode("utf-8", "replace"),
                             type_hash=ch.metadata.get("topic_type_hash") or _hash_or_empty(sc.name))
    for m in metadata:
        writer.add_metadata(m.name, dict(m.metadata))
    writer.close()
    if n == 0 and not channels:
        shutil.rmtree(target, ignore_errors=True)
        raise DataFileError(f"{mcap_path}: nothing recoverable (no complete chunk; {stopped or 'empty file'})")
    backup_path = None
    if in_place:
        if backup:
            backup_path = mcap_path.with_name(mcap_path.name + ".damaged")
            os.replace(mcap_path, backup_path)
        else:
            mcap_path.unlink()
        for f in target.iterdir():
            os.replace(f, bag_dir / f.name)
        target.rmdir()
        output = bag_dir
    else:
        output = target
    return RecoverReport(src, output, n, topics, complete, stopped, backup_path, warnings)


def _hash_or_empty(typename: str) -> str:
    try:
        return R.type_hash(typename)
    except Exception:
        return ""


def _why(exc: BaseException) -> str:
    """Why sequential reading stopped, for the report."""
    name = type(exc).__name__
    if name == "EndOfFile" or isinstance(exc, EOFError):
        return "the file ends inside a record (cut off there)"
    if "CRC" in name:
        return f"a chunk fails its CRC check ({exc})"
    text = str(exc).strip()
    return f"{name}: {text}" if text else name
