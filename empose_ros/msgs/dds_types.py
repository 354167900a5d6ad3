"""Cyclone DDS (``cyclonedds`` PyPI binding) dataclasses of ROS 2 message types, generated from the typestore.

Each ROS type ``pkg/msg/Name`` becomes an ``IdlStruct`` dataclass with the rmw DDS type name
``pkg::msg::dds_::Name_``, default (final) extensibility and classic CDR (XCDR1, header ``00 01 00 00``),
which is what rmw_cyclonedds / rmw_fastrtps put on the wire. The classes are generated from the parsed
field definitions of :func:`empose_ros.msgs.typestore.get_typestore` (so the ``.msg`` files of ``msg_defs/``
stay the single source), nested types first, and live in this module's namespace under
``<pkg>__msg__<Name>`` like rosbags' classes.

Field mapping (rosidl): ``char`` -> ``uint8``, ``byte`` -> octet, ``T[N]`` -> array, ``T[]`` / ``T[<=N]`` ->
(bounded) sequence, ``string<=N`` -> bounded string; an empty message gets rosidl's dummy member
``structure_needs_at_least_one_member: uint8``.

This is the only module of ``empose_ros.msgs`` that imports ``cyclonedds``.
"""
from __future__ import annotations

import dataclasses
import sys
from typing import Any

import numpy as np
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as idl
from cyclonedds.idl._main import IdlMeta
from rosbags.typesys.base import Nodetype, normalize_fieldname

from empose_core.errors import InputError
from empose_ros.msgs.typestore import dds_typename, get_typestore

_BASE: dict[str, Any] = {
    "bool": bool, "byte": idl.byte, "char": idl.uint8,
    "int8": idl.int8, "uint8": idl.uint8, "int16": idl.int16, "uint16": idl.uint16,
    "int32": idl.int32, "uint32": idl.uint32, "int64": idl.int64, "uint64": idl.uint64,
    "float32": idl.float32, "float64": idl.float64,
}
_NUMPY: dict[str, Any] = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8,
    "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16,
    "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "float32": np.float32, "float64": np.float64,
}
_EMPTY_MEMBER = "structure_needs_at_least_one_member"
_classes: dict[str, type] = {}


def _class_name(typename: str) -> str:
    return typename.replace("/", "__")


def _annotation(desc: Any) -> Any:
    kind, rest = desc
    if kind == Nodetype.BASE:
        name, bound = rest
        if name == "string":
            return idl.bounded_str[bound] if bound else str
        if name == "wstring":
            raise InputError("wstring fields are not supported (rosbags cannot serialize them either)")
        return _BASE[name]
    if kind == Nodetype.NAME:
        return dds_type(rest)
    sub, n = rest
    if kind == Nodetype.ARRAY:
        return idl.array[_annotation(sub), n]
    return idl.sequence[_annotation(sub), n] if n else idl.sequence[_annotation(sub)]


def _default(desc: Any) -> dataclasses.Field:
    kind, rest = desc
    if kind == Nodetype.BASE:
        name = rest[0]
        value: Any = "" if name == "string" else (False if name == "bool" else
                                                   (0.0 if name.startswith("float") else 0))
        return dataclasses.field(default=value)
    if kind == Nodetype.NAME:
        return dataclasses.field(default_factory=dds_type(rest))
    sub, n = rest
    if kind == Nodetype.ARRAY:
        return dataclasses.field(default_factory=lambda: [_default_value(sub) for _ in range(n)])
    return dataclasses.field(default_factory=list)


def _default_value(desc: Any) -> Any:
    f = _default(desc)
    return f.default_factory() if f.default is dataclasses.MISSING else f.default  # type: ignore[misc]


def _fields(typename: str) -> list[tuple[str, Any]]:
    store = get_typestore()
    if typename not in store.fielddefs:
        raise InputError(f"message type {typename!r} is not in the typestore")
    fields = [(normalize_fieldname(n), d) for n, d in store.fielddefs[typename][1]]
    return fields or [(_EMPTY_MEMBER, (Nodetype.BASE, ("uint8", 0)))]


def dds_type(typename: str) -> type:
    """The ``IdlStruct`` dataclass for ``typename`` (``pkg/msg/Name``), generated once and cached.

    Raises:
        InputError: the type is not in the typestore.
    """
    cls = _classes.get(typename)
    if cls is not None:
        return cls
    fields = _fields(typename)
    annotations = {name: _annotation(desc) for name, desc in fields}  # nested types are built first
    name = _class_name(typename)
    namespace = IdlMeta.__prepare__(name, (IdlStruct,), typename=dds_typename(typename))
    namespace["__annotations__"].update(annotations)
    for fname, desc in fields:
        namespace[fname] = _default(desc)
    namespace["__module__"] = __name__
    namespace["__qualname__"] = name
    namespace["__doc__"] = f"DDS dataclass of {typename} ({dds_typename(typename)})."
    cls = dataclasses.dataclass(IdlMeta(name, (IdlStruct,), namespace))
    setattr(sys.modules[__name__], name, cls)
    _classes[typename] = cls
    return cls


def _to_dds_value(value: Any, desc: Any) -> Any:
    kind, rest = desc
    if kind == Nodetype.BASE:
        return value
    if kind == Nodetype.NAME:
        return to_dds(value, rest)
    sub, _ = rest
    if sub[0] == Nodetype.BASE:
        if sub[1][0] == "string":
            return list(value)
        return np.asarray(value, dtype=_NUMPY[sub[1][0]]).tolist()
    return [to_dds(v, sub[1]) for v in value]


def _from_dds_value(value: Any, desc: Any) -> Any:
    kind, rest = desc
    if kind == Nodetype.BASE:
        return value
    if kind == Nodetype.NAME:
        return from_dds(value, rest)
    sub, _ = rest
    if sub[0] == Nodetype.BASE:
        if sub[1][0] == "string":
            return list(value)
        dtype = _NUMPY[sub[1][0]]
        if isinstance(value, (bytes, bytearray)):  # cyclonedds returns uint8/octet sequences as bytes
            return np.frombuffer(bytes(value), dtype=np.uint8).astype(dtype)
        return np.asarray(value, dtype=dtype)
    return [from_dds(v, sub[1]) for v in value]


def to_dds(msg: Any, typename: str | None = None) -> Any:
    """Convert a rosbags message object into the equivalent DDS dataclass instance (recursively).

    Args:
        msg: a rosbags message (e.g. from :mod:`empose_ros.msgs.convert`).
        typename: ``pkg/msg/Name``; None = ``msg.__msgtype__``.
    """
    typename = typename or msg.__msgtype__
    cls = dds_type(typename)
    fields = _fields(typename)
    if fields[0][0] == _EMPTY_MEMBER:
        return cls()
    return cls(**{name: _to_dds_value(getattr(msg, name), desc) for name, desc in fields})


def from_dds(obj: Any, typename: str) -> Any:
    """Convert a DDS dataclass instance back into the rosbags message of ``typename`` (numpy arrays for
    primitive sequences, as rosbags' deserializer returns them)."""
    store = get_typestore()
    fields = _fields(typename)
    cls = store.types[typename]
    if fields[0][0] == _EMPTY_MEMBER:
        return cls()
    return cls(**{name: _from_dds_value(getattr(obj, name), desc) for name, desc in fields})


def dds_serialize(msg: Any, typename: str | None = None) -> bytes:
    """CDR bytes of a rosbags message produced by cyclonedds (header ``00 01 00 00``, little-endian)."""
    return to_dds(msg, typename).serialize()


def dds_deserialize(data: bytes, typename: str) -> Any:
    """Decode CDR bytes with cyclonedds and return the rosbags message of ``typename``."""
    return from_dds(dds_type(typename).deserialize(bytes(data)), typename)
