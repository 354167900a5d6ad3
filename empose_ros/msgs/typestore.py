"""The rosbags type store of empose: ROS 2 Jazzy standard types plus ``empose_msgs`` from ``msg_defs/``.

The ``.msg`` files of the interface package ``empose_msgs`` (``msg_defs/msg/*.msg``) are the single
source of the custom types: the same files are built by colcon (``rosidl_generate_interfaces``), parsed
here into a rosbags typestore (whose CDR is byte-identical to ROS 2's), and turned into Cyclone DDS
dataclasses by :mod:`empose_ros.msgs.dds_types`. Nothing here needs a ROS installation.

Where the ``.msg`` files are looked up (first hit wins):

1. the directory in the environment variable ``EMPOSE_MSG_DIR`` (an error if it holds none);
2. the source tree: ``<repo>/msg_defs/msg`` next to the ``empose_ros`` package;
3. an installed copy ``<prefix>/share/empose_ros/msg_defs`` (``setup.py`` ``data_files``; pip or colcon
   ament_python install) for every ancestor ``<prefix>`` of this file, then ``sys.prefix`` and
   ``site.USER_BASE``;
4. the built interface package ``<prefix>/share/empose_msgs/msg`` for each prefix in ``AMENT_PREFIX_PATH``.
"""
from __future__ import annotations

import functools
import os
import site
import sys
from pathlib import Path
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore as _rosbags_typestore
from rosbags.typesys.base import Nodetype

from empose_core.errors import DataFileError, EmposeError, InputError

MSG_PACKAGE = "empose_msgs"
MSG_DIR_ENV = "EMPOSE_MSG_DIR"

TRACKER_ARRAY = "empose_msgs/msg/TrackerArray"
BODY_ESTIMATE = "empose_msgs/msg/BodyEstimate"
#: The custom types; each must have a ``<Name>.msg`` file in the message directory.
CUSTOM_TYPES: tuple[str, ...] = (TRACKER_ARRAY, BODY_ESTIMATE)

#: Every type the empose nodes publish (custom and standard), in ROS 2 ``pkg/msg/Name`` form.
PUBLISHED_TYPES: tuple[str, ...] = (
    TRACKER_ARRAY,
    BODY_ESTIMATE,
    "sensor_msgs/msg/JointState",
    "tf2_msgs/msg/TFMessage",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseArray",
    "visualization_msgs/msg/MarkerArray",
    "diagnostic_msgs/msg/DiagnosticArray",
    "std_msgs/msg/String",
)

_SHARE_SUBDIR = Path("share") / "empose_ros" / "msg_defs"


def _has_msgs(d: Path) -> bool:
    return d.is_dir() and any(d.glob("*.msg"))


def msg_dir(module_file: str | Path | None = None) -> Path:
    """The directory holding ``TrackerArray.msg`` and ``BodyEstimate.msg`` (lookup order: module docstring).

    Args:
        module_file: where this module is taken to live (the start of the source-tree / install-prefix
            search); None = its real location. For tests and relocated installs.

    Raises:
        DataFileError: ``EMPOSE_MSG_DIR`` is set but holds no ``.msg`` file, or no location has them.
    """
    env = os.environ.get(MSG_DIR_ENV)
    if env:
        d = Path(env).expanduser()
        if not _has_msgs(d):
            raise DataFileError(f"{MSG_DIR_ENV}={env}: no .msg files in this directory")
        return d
    here = Path(module_file if module_file is not None else __file__).resolve()
    candidates = [here.parents[2] / "msg_defs" / "msg"]
    candidates += [p / _SHARE_SUBDIR for p in here.parents]
    candidates += [Path(sys.prefix) / _SHARE_SUBDIR]
    user_base = getattr(site, "USER_BASE", None)
    if user_base:
        candidates.append(Path(user_base) / _SHARE_SUBDIR)
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / MSG_PACKAGE / "msg")
    for d in candidates:
        if _has_msgs(d):
            return d
    raise DataFileError(
        "empose_msgs .msg files not found (looked in " + ", ".join(str(c) for c in candidates[:3])
        + f", ...); set {MSG_DIR_ENV} to the directory holding TrackerArray.msg")


def load_msg_definitions(directory: str | Path | None = None) -> dict[str, str]:
    """Read the custom message definitions.

    Args:
        directory: the ``.msg`` directory; None = :func:`msg_dir`.

    Returns:
        ``{"empose_msgs/msg/TrackerArray": text, ...}`` for every name in :data:`CUSTOM_TYPES`.

    Raises:
        DataFileError: a ``.msg`` file is missing or unreadable.
    """
    d = Path(directory) if directory is not None else msg_dir()
    out: dict[str, str] = {}
    for typename in CUSTOM_TYPES:
        path = d / (typename.rsplit("/", 1)[1] + ".msg")
        try:
            out[typename] = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise DataFileError(f"{path}: cannot read message definition ({exc.strerror or exc})") from exc
    return out


@functools.lru_cache(maxsize=8)
def _typestore_for(directory: str) -> Any:
    store = _rosbags_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for typename, text in load_msg_definitions(directory).items():
        try:
            types.update(get_types_from_msg(text, typename))
        except Exception as exc:  # rosbags raises its own parse errors; name the file
            raise DataFileError(f"{Path(directory) / (typename.rsplit('/', 1)[1] + '.msg')}: "
                                f"not a valid ROS 2 message definition: {exc}") from exc
    try:
        store.register(types)
    except Exception as exc:
        raise DataFileError(f"{directory}: message definitions do not register in the Jazzy typestore: "
                            f"{exc}") from exc
    for typename in types:  # rosbags takes an unknown word (a typo like "float33") for a type of the package
        try:
            dependency_closure(typename, store)
        except InputError as exc:
            raise DataFileError(f"{Path(directory) / (typename.rsplit('/', 1)[1] + '.msg')}: {exc} "
                                "(unknown field type?)") from None
    return store


def get_typestore(directory: str | Path | None = None) -> Any:
    """The rosbags ``Typestore`` with all ROS 2 Jazzy standard types plus ``empose_msgs``.

    Cached per directory; treat it as read-only (register further types in your own store).

    Args:
        directory: the ``.msg`` directory; None = :func:`msg_dir`.
    """
    if directory is None:
        return _default_typestore(os.environ.get(MSG_DIR_ENV))
    return _typestore_for(str(Path(directory).resolve()))


@functools.lru_cache(maxsize=4)
def _default_typestore(env_dir: str | None) -> Any:
    # The directory search touches the filesystem; messages are built per frame, so resolve it once
    # (per value of EMPOSE_MSG_DIR).
    return _typestore_for(str(msg_dir().resolve()))


def _named_subtypes(desc: Any) -> list[str]:
    """Type names a rosbags field description refers to (0 or 1)."""
    kind, rest = desc
    if kind == Nodetype.NAME:
        return [rest]
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return _named_subtypes(rest[0])
    return []


def dependency_closure(typename: str, store: Any | None = None) -> list[str]:
    """``typename`` and every type it nests, depth first (``typename`` first).

    Raises:
        InputError: the type is unknown to the store.
    """
    store = store if store is not None else get_typestore()
    seen: list[str] = []

    def walk(t: str) -> None:
        if t in seen:
            return
        if t not in store.fielddefs:
            raise InputError(f"message type {t!r} is not in the typestore")
        seen.append(t)
        for _, desc in store.fielddefs[t][1]:
            for sub in _named_subtypes(desc):
                walk(sub)

    walk(typename)
    return seen


def _uses_char(desc: Any) -> bool:
    kind, rest = desc
    if kind == Nodetype.BASE:
        return rest[0] == "char"
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return _uses_char(rest[0])
    return False


def _char_as_uint8(desc: Any) -> Any:
    kind, rest = desc
    if kind == Nodetype.BASE and rest[0] == "char":
        return (kind, ("uint8", rest[1]))
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return (kind, (_char_as_uint8(rest[0]), rest[1]))
    return desc


def type_hash(typename: str, store: Any | None = None) -> str:
    """The REP-2011 type hash ``RIHS01_<64 hex>`` of a message type (for DDS USER_DATA and bag metadata).

    Computed by rosbags' ``Typestore.hash_rihs01`` (REP-2011 hashes only field names, types, nesting and
    bounds; comments and constants do not change it). rosbags hashes msg ``char`` as
    FIELD_TYPE_CHAR, but rosidl first maps ``char`` to IDL ``uint8``; for types with ``char`` fields
    (e.g. ``rmw_dds_common/msg/ParticipantEntitiesInfo``) the closure is re-registered with ``char`` as
    ``uint8`` in an empty store, which gives ROS's value.

    Args:
        typename: ``pkg/msg/Name``.
        store: a rosbags typestore; None = :func:`get_typestore`.

    Raises:
        InputError: the type is unknown.
        EmposeError: the installed rosbags cannot hash (needs ``hash_rihs01``).
    """
    store = store if store is not None else get_typestore()
    if not hasattr(store, "hash_rihs01"):
        raise EmposeError("type_hash: the installed rosbags has no Typestore.hash_rihs01; "
                          "install rosbags>=0.11")
    closure = dependency_closure(typename, store)
    if not any(_uses_char(desc) for t in closure for _, desc in store.fielddefs[t][1]):
        return store.hash_rihs01(typename)
    fixed = _rosbags_typestore(Stores.EMPTY)
    fixed.register({t: (store.fielddefs[t][0], [(n, _char_as_uint8(d)) for n, d in store.fielddefs[t][1]])
                    for t in closure})
    return fixed.hash_rihs01(typename)


def dds_typename(typename: str) -> str:
    """DDS type name of a ROS 2 type: ``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_`` (rmw name mangling).

    Raises:
        InputError: ``typename`` is not of the form ``pkg/msg/Name``.
    """
    parts = typename.split("/")
    if len(parts) != 3 or not all(parts):
        raise InputError(f"message type {typename!r}: expected 'pkg/msg/Name'")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"
