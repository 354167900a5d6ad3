"""Sensor names, the reference sensor order, and sensor sets (subsets of the 12 sensors).

The 12 sensors follow the reference network order ``S_ORDER`` (reference-spec 3.1); every
``(..., S, ...)`` tensor of the 12 sensors uses this order, and a :class:`SensorSet` picks rows of it
by index. Readable names are canonical; the reference tracker tags (``back_8``, ``r_wrist_3``, ...),
the reference constants (``BACK``, ``RLA``, ...) and the real sensor ids (``ID120.Set7.Num8``, ...)
are accepted as aliases (case-insensitive).

Each sensor is strapped to one body segment; :data:`SENSOR_SEGMENT_JOINT` names the SMPL joint that
drives that segment (the joint whose rotation moves the segment, i.e. the segment's proximal joint):

======================  ===================  =====================================================
sensor                  segment joint        segment
======================  ===================  =====================================================
back                    spine3               upper back / thorax (between the shoulder blades)
head                    head                 skull
right/left_lower_arm    right/left_elbow     forearm (the tracker sits near the wrist)
right/left_upper_arm    right/left_shoulder  upper arm
right/left_shoulder     right/left_collar    clavicle / top of the shoulder
right/left_upper_leg    right/left_hip       thigh
right/left_lower_leg    right/left_knee      shank
======================  ===================  =====================================================
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence, Union

from empose_core.errors import InputError

#: The 12 sensors in the reference network order (S_ORDER).
SENSOR_NAMES: tuple[str, ...] = (
    "back", "head",
    "right_lower_arm", "right_upper_arm", "right_shoulder", "right_upper_leg", "right_lower_leg",
    "left_lower_arm", "left_upper_arm", "left_shoulder", "left_upper_leg", "left_lower_leg",
)
NUM_SENSORS = len(SENSOR_NAMES)

#: Reference tracker tags, in S_ORDER.
SENSOR_TAGS: tuple[str, ...] = (
    "back_8", "head_1",
    "r_wrist_3", "r_arm_5", "r_shoulder_7", "r_leg_9", "r_low_leg_11",
    "l_wrist_2", "l_arm_4", "l_shoulder_6", "l_leg_10", "l_low_leg_12",
)
#: Reference name constants, in S_ORDER.
SENSOR_CONSTANTS: tuple[str, ...] = (
    "BACK", "HEAD", "RLA", "RUA", "RSH", "RUL", "RLL", "LLA", "LUA", "LSH", "LUL", "LLL")
#: Real EM sensor ids of the EM-POSE capture hardware, in S_ORDER.
SENSOR_HARDWARE_IDS: tuple[str, ...] = (
    "ID120.Set7.Num8", "ID113.Set7.Num1",
    "ID115.Set7.Num3", "ID117.Set7.Num5", "ID119.Set7.Num7", "ID121.Set7.Num9", "ID123.Set7.Num11",
    "ID114.Set7.Num2", "ID116.Set7.Num4", "ID118.Set7.Num6", "ID122.Set7.Num10", "ID124.Set7.Num12",
)

#: SMPL joint driving the segment each sensor is strapped to (see the module docstring).
SENSOR_SEGMENT_JOINT: dict[str, str] = {
    "back": "spine3",
    "head": "head",
    "right_lower_arm": "right_elbow",
    "right_upper_arm": "right_shoulder",
    "right_shoulder": "right_collar",
    "right_upper_leg": "right_hip",
    "right_lower_leg": "right_knee",
    "left_lower_arm": "left_elbow",
    "left_upper_arm": "left_shoulder",
    "left_shoulder": "left_collar",
    "left_upper_leg": "left_hip",
    "left_lower_leg": "left_knee",
}

#: The sensor that serves as the root proxy in ``deploy`` normalisation (present in both sets).
ROOT_PROXY_SENSOR = "back"


def _build_aliases() -> dict[str, str]:
    table: dict[str, str] = {}
    for i, name in enumerate(SENSOR_NAMES):
        for alias in (name, SENSOR_TAGS[i], SENSOR_CONSTANTS[i], SENSOR_HARDWARE_IDS[i]):
            table[alias.lower()] = name
    return table


_ALIASES = _build_aliases()


def canonical_sensor_name(name: str, what: str = "sensor name") -> str:
    """The readable name for ``name`` (a readable name or an alias, case-insensitive).

    Raises:
        InputError: unknown name; the message names it and lists the valid names.
    """
    if not isinstance(name, str):
        raise InputError(f"{what} must be a string, got {type(name).__name__} {name!r}")
    key = name.strip().lower()
    if key not in _ALIASES:
        raise InputError(
            f"unknown {what} {name!r}; valid names: {', '.join(SENSOR_NAMES)} "
            f"(or the tags {', '.join(SENSOR_TAGS)})")
    return _ALIASES[key]


def sensor_index(name: str) -> int:
    """Index (0..11, S_ORDER) of a sensor given by name or alias; unknown names raise InputError."""
    return SENSOR_NAMES.index(canonical_sensor_name(name))


@dataclass(frozen=True)
class SensorSet:
    """An ordered subset of the 12 sensors.

    Attributes:
        name: a label ('12', '6' or a custom label).
        names: readable sensor names, in the order of the S axis of tensors for this set.
        indices: for every entry of ``names`` its index into the 12 (S_ORDER).
    """

    name: str
    names: tuple[str, ...]
    indices: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.indices):
            raise InputError(f"sensor set {self.name!r}: {len(self.names)} names but "
                             f"{len(self.indices)} indices")
        if not self.names:
            raise InputError(f"sensor set {self.name!r} is empty")
        for n, i in zip(self.names, self.indices):
            if n not in SENSOR_NAMES or SENSOR_NAMES.index(n) != i:
                raise InputError(f"sensor set {self.name!r}: name {n!r} does not match index {i}")
        if len(set(self.names)) != len(self.names):
            raise InputError(f"sensor set {self.name!r} lists a sensor twice: {list(self.names)}")

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self):
        return iter(self.names)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name.strip().lower() in _ALIASES \
            and _ALIASES[name.strip().lower()] in self.names

    @property
    def tags(self) -> tuple[str, ...]:
        """Reference tracker tags of the sensors, in set order."""
        return tuple(SENSOR_TAGS[i] for i in self.indices)

    @property
    def segment_joints(self) -> tuple[str, ...]:
        """SMPL joint names of the segments the sensors are strapped to, in set order."""
        return tuple(SENSOR_SEGMENT_JOINT[n] for n in self.names)

    def index(self, name: str) -> int:
        """Position of sensor ``name`` (name or alias) within this set; InputError if absent."""
        canon = canonical_sensor_name(name)
        if canon not in self.names:
            raise InputError(f"sensor {name!r} is not in sensor set {self.name!r} "
                             f"(it has {list(self.names)})")
        return self.names.index(canon)


SENSOR_SET_12 = SensorSet("12", SENSOR_NAMES, tuple(range(NUM_SENSORS)))
#: The reference 6-sensor configuration S_CONFIG_6 = [0, 1, 2, 6, 7, 11].
SENSOR_SET_6 = SensorSet("6", tuple(SENSOR_NAMES[i] for i in (0, 1, 2, 6, 7, 11)), (0, 1, 2, 6, 7, 11))

_NAMED_SETS = {"12": SENSOR_SET_12, "all": SENSOR_SET_12, "6": SENSOR_SET_6}

SensorSetSpec = Union[SensorSet, str, int, Sequence[str]]


def get_sensor_set(spec: SensorSetSpec, what: str = "sensor set") -> SensorSet:
    """Resolve a sensor-set specification.

    Args:
        spec: a :class:`SensorSet` (returned as is); ``'12'``/``'all'``/``12``; ``'6'``/``6``; a list
            of sensor names or aliases (kept in the given order); or a comma-separated string of them.
        what: how the argument is called in error messages.
    Raises:
        InputError: unknown set, unknown sensor name (listing the valid names), duplicates, empty list.
    """
    if isinstance(spec, SensorSet):
        return spec
    if isinstance(spec, bool):
        raise InputError(f"{what} must be '12', '6' or a list of sensor names, got {spec!r}")
    if isinstance(spec, int):
        spec = str(spec)
    if isinstance(spec, str):
        key = spec.strip().lower()
        if key in _NAMED_SETS:
            return _NAMED_SETS[key]
        if "," not in key and key not in _ALIASES:
            raise InputError(f"unknown {what} {spec!r}; use '12', '6' or a list of sensor names "
                             f"({', '.join(SENSOR_NAMES)})")
        spec = [s for s in spec.split(",") if s.strip()]
    if not isinstance(spec, Iterable):
        raise InputError(f"{what} must be '12', '6' or a list of sensor names, got {spec!r}")
    names = tuple(canonical_sensor_name(s, what=f"sensor name in {what}") for s in spec)
    if not names:
        raise InputError(f"{what} is an empty list of sensors")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"{what} lists sensor(s) {dup} more than once")
    for preset in (SENSOR_SET_12, SENSOR_SET_6):
        if names == preset.names:
            return preset
    return SensorSet("custom:" + ",".join(names), names, tuple(SENSOR_NAMES.index(n) for n in names))
