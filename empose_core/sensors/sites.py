"""Per-body-model sensor sites: which mesh vertex each virtual sensor sits on.

A *site* is a vertex ``v`` of the body mesh; its *auxiliary vertex* ``h(v)`` fixes the tangent axis of
the sensor frame (see :mod:`empose_core.sensors.frames`).

Site vertices
    * SMPL / SMPL-H topology (6890 vertices): the reference EM-POSE ids
      ``[3027, 3748, 5430, 5178, 5006, 4447, 4559, 1961, 1391, 1535, 959, 1072]`` (S_ORDER), so the
      released subject offsets apply unchanged.
    * Any other mesh (e.g. the shipped Anny-derived default): the **per-segment rule** below, which
      only uses the rest mesh ``v_template``, the rest joints ``J_regressor @ v_template`` and the
      skinning weights, so the same sensor names exist on every model.

Per-segment rule (parameters per sensor in :data:`SITE_RULES`)
    1. Candidates: vertices whose dominant skinning joint (argmax of the weight row, lowest joint
       index on ties) is the sensor's segment joint.
    2. Ray: from the axis point ``c = J[from] + f (J[to] - J[from])`` in the unit direction ``d``
       (SMPL rest frame: y up, facing +z, +x = subject's left), e.g. ``-z`` = behind.
    3. Site: the candidate ``x`` with ``(x - c) . d > 0`` nearest to the ray (distance
       ``|x - c - ((x - c) . d) d|``, rounded to 1 micrometre), ties broken by the lowest vertex index.
       It approximates where the ray leaves the segment's skin.

Auxiliary vertex (reference-spec 3.2)
    ``h(v)`` = the first corner ``!= v`` (scanning the stored corner order a, b, c) of the
    **highest-index face** containing ``v``. It is computed from the model's own face array.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from empose_core.errors import InputError, ModelFileError
from empose_core.sensors.sets import (SENSOR_NAMES, SENSOR_SEGMENT_JOINT, SensorSetSpec,
                                      canonical_sensor_name, get_sensor_set)

if TYPE_CHECKING:  # only for annotations; sites work on any object with the BodyModelData fields
    from empose_core.bodymodel import BodyModelData

#: Reference EM-POSE site vertices on the SMPL(-H) 6890-vertex topology, by sensor name.
SMPLH_SITE_VERTEX_IDS: dict[str, int] = dict(zip(
    SENSOR_NAMES, (3027, 3748, 5430, 5178, 5006, 4447, 4559, 1961, 1391, 1535, 959, 1072)))
SMPL_NUM_VERTICES = 6890


@dataclass(frozen=True)
class SiteRule:
    """Parameters of the per-segment site rule for one sensor (see the module docstring).

    Attributes:
        joint: the site's required dominant skinning joint (the sensor's segment joint).
        axis_from, axis_to: joints spanning the segment axis.
        fraction: position ``f`` of the ray origin along the axis (0 = ``axis_from``, 1 = ``axis_to``;
            values > 1 continue past ``axis_to``).
        direction: ray direction in the SMPL rest frame (normalised when used).
    """

    joint: str
    axis_from: str
    axis_to: str
    fraction: float
    direction: tuple[float, float, float]


def _mirror(rule: SiteRule) -> SiteRule:
    def sw(j: str) -> str:
        return j.replace("right_", "left_") if j.startswith("right_") else j

    dx, dy, dz = rule.direction
    return SiteRule(sw(rule.joint), sw(rule.axis_from), sw(rule.axis_to), rule.fraction, (-dx, dy, dz))


_RIGHT_RULES = {
    # forearm near the wrist, back of the forearm (+y with palms down in the T-pose)
    "right_lower_arm": SiteRule("right_elbow", "right_elbow", "right_wrist", 0.75, (0.0, 1.0, 0.0)),
    # middle of the upper arm, lateral side (+y in the T-pose)
    "right_upper_arm": SiteRule("right_shoulder", "right_shoulder", "right_elbow", 0.5, (0.0, 1.0, 0.0)),
    # top of the shoulder over the clavicle
    "right_shoulder": SiteRule("right_collar", "right_collar", "right_shoulder", 0.6, (0.0, 1.0, 0.0)),
    # middle of the thigh, lateral side (the subject's right is -x)
    "right_upper_leg": SiteRule("right_hip", "right_hip", "right_knee", 0.5, (-1.0, 0.0, 0.0)),
    # shin, front (+z), upper half of the shank
    "right_lower_leg": SiteRule("right_knee", "right_knee", "right_ankle", 0.4, (0.0, 0.0, 1.0)),
}

#: Per-sensor parameters of the per-segment site rule (left side = right side mirrored in x).
SITE_RULES: dict[str, SiteRule] = {
    # upper back between the shoulder blades, behind (-z)
    "back": SiteRule("spine3", "spine3", "neck", 0.3, (0.0, 0.0, -1.0)),
    # back of the head above the head joint, behind (-z)
    "head": SiteRule("head", "neck", "head", 1.6, (0.0, 0.0, -1.0)),
    **_RIGHT_RULES,
    **{k.replace("right_", "left_"): _mirror(r) for k, r in _RIGHT_RULES.items()},
}
assert all(SITE_RULES[n].joint == SENSOR_SEGMENT_JOINT[n] for n in SENSOR_NAMES)

#: Site vertices of the shipped default body model, produced by the rule (checked by a test). Used
#: when the model's sha256 equals DEFAULT_MODEL_SHA256; any other mesh runs the rule.
#: (Generated with ``rule_site_vertices(load_default_body_model_data())`` on model
#: 'empose-default-anny', 13,718 vertices.)
DEFAULT_MODEL_SHA256: str | None = "1dae0d923fbc231abb13714ce8be209a02483369202994282995c653865f42d2"
DEFAULT_MODEL_SITE_VERTEX_IDS: dict[str, int] = {
    "back": 3827, "head": 5373,
    "right_lower_arm": 3492, "right_upper_arm": 1704, "right_shoulder": 1482,
    "right_upper_leg": 6732, "right_lower_leg": 4703,
    "left_lower_arm": 10144, "left_upper_arm": 8360, "left_shoulder": 8152,
    "left_upper_leg": 13312, "left_lower_leg": 11305,
}


@dataclass(frozen=True)
class SiteTable:
    """Sensor sites on one body model, for the sensors of one set (in set order).

    Attributes:
        names: sensor names (S,).
        vertex_ids: site vertex per sensor (S,).
        aux_ids: auxiliary vertex h(v) per sensor (S,).
        ring_faces: per sensor, the faces containing the site, as vertex-id triples in stored corner
            order, ascending face index.
        ring_vertices: per sensor, the 1-ring neighbours of the site (sorted, site excluded).
        source: 'reference' (EM-POSE SMPL ids), 'rule', 'default' (hard-coded rule output for the
            shipped model) or 'override' (ids given by the caller).
        num_vertices: vertex count of the model the table was built for.
    """

    names: tuple[str, ...]
    vertex_ids: tuple[int, ...]
    aux_ids: tuple[int, ...]
    ring_faces: tuple[tuple[tuple[int, int, int], ...], ...]
    ring_vertices: tuple[tuple[int, ...], ...]
    source: str
    num_vertices: int

    def __len__(self) -> int:
        return len(self.names)

    def subset_vertex_ids(self) -> tuple[int, ...]:
        """Sorted unique vertex ids needed to build the frames (sites, aux vertices, 1-rings)."""
        ids = set(self.vertex_ids) | set(self.aux_ids)
        for faces in self.ring_faces:
            for f in faces:
                ids.update(f)
        return tuple(sorted(ids))

    def padded_faces(self) -> tuple[np.ndarray, np.ndarray]:
        """Ring faces as a padded array ``(S, K, 3)`` int64 of vertex ids and a mask ``(S, K)`` bool.

        Padding rows repeat the sensor's first face with mask False; K = max faces per site.
        """
        k = max(len(f) for f in self.ring_faces)
        out = np.zeros((len(self), k, 3), dtype=np.int64)
        mask = np.zeros((len(self), k), dtype=bool)
        for s, faces in enumerate(self.ring_faces):
            arr = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
            out[s, :len(arr)] = arr
            out[s, len(arr):] = arr[0]
            mask[s, :len(arr)] = True
        return out, mask

    def select(self, sensor_set: SensorSetSpec) -> "SiteTable":
        """The table restricted (and reordered) to ``sensor_set``; InputError for absent sensors."""
        ss = get_sensor_set(sensor_set)
        missing = [n for n in ss.names if n not in self.names]
        if missing:
            raise InputError(f"sensors {missing} are not in this site table (it has {list(self.names)})")
        idx = [self.names.index(n) for n in ss.names]
        return SiteTable(tuple(self.names[i] for i in idx), tuple(self.vertex_ids[i] for i in idx),
                         tuple(self.aux_ids[i] for i in idx), tuple(self.ring_faces[i] for i in idx),
                         tuple(self.ring_vertices[i] for i in idx), self.source, self.num_vertices)


def _faces_array(faces: np.ndarray, what: str = "faces") -> np.ndarray:
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ModelFileError(f"{what} must have shape (F, 3), got {f.shape}")
    return f.astype(np.int64, copy=False)


def auxiliary_vertices(faces: np.ndarray, vertex_ids: Sequence[int]) -> np.ndarray:
    """h(v) for each v: the first corner != v (order a, b, c) of the highest-index face containing v.

    Args:
        faces: ``(F, 3)`` vertex indices in stored corner order.
        vertex_ids: site vertices.
    Returns:
        ``(len(vertex_ids),)`` int64.
    Raises:
        ModelFileError: a vertex belongs to no face.
    """
    f = _faces_array(faces)
    out = np.empty(len(vertex_ids), dtype=np.int64)
    for i, v in enumerate(vertex_ids):
        rows = np.nonzero((f == v).any(axis=1))[0]
        if rows.size == 0:
            raise ModelFileError(f"vertex {v} belongs to no face of the mesh")
        face = f[rows[-1]]
        out[i] = next(int(c) for c in face if c != v)
    return out


def ring(faces: np.ndarray, v: int) -> tuple[tuple[tuple[int, int, int], ...], tuple[int, ...]]:
    """Faces containing ``v`` (stored corner order, ascending face index) and its 1-ring neighbours."""
    f = _faces_array(faces)
    rows = np.nonzero((f == v).any(axis=1))[0]
    if rows.size == 0:
        raise ModelFileError(f"vertex {v} belongs to no face of the mesh")
    tri = tuple(tuple(int(c) for c in f[r]) for r in rows)
    nb = tuple(sorted({c for t in tri for c in t} - {int(v)}))
    return tri, nb


def dominant_joints(weights: np.ndarray) -> np.ndarray:
    """``(V, J)`` skinning weights -> ``(V,)`` index of the largest weight (lowest index on ties)."""
    return np.asarray(weights).argmax(axis=1)


def _joint_index(data: "BodyModelData", joint: str) -> int:
    names = tuple(data.joint_names)
    if joint not in names:
        raise ModelFileError(f"body model {getattr(data, 'name', '?')!r} has no joint {joint!r} "
                             f"needed for the sensor sites (joints: {list(names)[:24]}...)")
    return names.index(joint)


def rest_joints(data: "BodyModelData") -> np.ndarray:
    """Rest joints of the mean shape, ``J_regressor @ v_template``: ``(J, 3)`` metres, float64."""
    return np.asarray(data.J_regressor, dtype=np.float64) @ np.asarray(data.v_template, dtype=np.float64)


def rule_site_vertex(data: "BodyModelData", sensor: str, rule: SiteRule | None = None) -> int:
    """Site vertex of ``sensor`` on ``data`` by the per-segment rule (module docstring).

    Raises:
        ModelFileError: the model lacks a needed joint or has no candidate vertex.
    """
    name = canonical_sensor_name(sensor)
    rule = rule or SITE_RULES[name]
    verts = np.asarray(data.v_template, dtype=np.float64)
    joints = rest_joints(data)
    dom = dominant_joints(data.weights)
    j = _joint_index(data, rule.joint)
    ja, jb = _joint_index(data, rule.axis_from), _joint_index(data, rule.axis_to)
    c = joints[ja] + rule.fraction * (joints[jb] - joints[ja])
    d = np.asarray(rule.direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    cand = np.nonzero(dom == j)[0]
    rel = verts[cand] - c
    along = rel @ d
    keep = along > 0
    if not keep.any():
        raise ModelFileError(
            f"body model {getattr(data, 'name', '?')!r}: no vertex dominated by joint {rule.joint!r} "
            f"lies in direction {rule.direction} of the segment axis; cannot place sensor {name!r}")
    cand, rel, along = cand[keep], rel[keep], along[keep]
    dist = np.linalg.norm(rel - along[:, None] * d, axis=1)
    dist = np.round(dist, 6)  # micrometre resolution: platform-independent ties -> lowest index
    return int(cand[np.argmin(dist)])  # argmin returns the first (= lowest-index) minimum


def rule_site_vertices(data: "BodyModelData", sensor_set: SensorSetSpec = "12") -> dict[str, int]:
    """Rule site vertex for every sensor of ``sensor_set``: ``{name: vertex_id}``."""
    ss = get_sensor_set(sensor_set)
    return {n: rule_site_vertex(data, n) for n in ss.names}


def _is_smpl_topology(data: "BodyModelData") -> bool:
    return np.asarray(data.v_template).shape[0] == SMPL_NUM_VERTICES and \
        getattr(data, "model_type", None) in ("smpl", "smplh")


def _ids_from(arg: Mapping[str, int] | Sequence[int], names: tuple[str, ...], what: str) -> list[int]:
    if isinstance(arg, Mapping):
        canon = {canonical_sensor_name(k, what=f"sensor name in {what}"): int(v) for k, v in arg.items()}
        missing = [n for n in names if n not in canon]
        if missing:
            raise InputError(f"{what} gives no vertex for sensors {missing}")
        return [canon[n] for n in names]
    ids = [int(v) for v in arg]
    if len(ids) != len(names):
        raise InputError(f"{what} has {len(ids)} entries for {len(names)} sensors {list(names)}")
    return ids


def site_table(data: "BodyModelData", sensor_set: SensorSetSpec = "12", method: str = "auto",
               vertex_ids: Mapping[str, int] | Sequence[int] | None = None,
               aux_ids: Mapping[str, int] | Sequence[int] | None = None) -> SiteTable:
    """Sensor sites of ``sensor_set`` on the body model ``data``.

    Args:
        data: the body model (needs ``v_template``, ``faces``, ``weights``, ``J_regressor``,
            ``joint_names``, ``model_type``; ``sha256`` to recognise the shipped default).
        sensor_set: which sensors (see :func:`get_sensor_set`); the table follows its order.
        method: 'auto' (reference ids on a 6890-vertex SMPL/SMPL-H model, the hard-coded table on the
            shipped default, the rule otherwise), 'reference', 'rule'.
        vertex_ids: override the site vertices (``{name: id}`` or a list in set order).
        aux_ids: override the auxiliary vertices (default: the h(v) rule on the model's faces).
    Raises:
        InputError: bad method, override of the wrong length, ids out of range, aux == site.
        ModelFileError: the rule cannot place a sensor on this model.
    """
    ss = get_sensor_set(sensor_set)
    nv = int(np.asarray(data.v_template).shape[0])
    faces = _faces_array(data.faces, what=f"faces of body model {getattr(data, 'name', '?')!r}")
    if method not in ("auto", "reference", "rule"):
        raise InputError(f"site method must be 'auto', 'reference' or 'rule', got {method!r}")
    if vertex_ids is not None:
        ids, source = _ids_from(vertex_ids, ss.names, "vertex_ids"), "override"
    else:
        if method == "auto":
            if _is_smpl_topology(data):
                method = "reference"
            elif DEFAULT_MODEL_SHA256 is not None and getattr(data, "sha256", None) == DEFAULT_MODEL_SHA256:
                method = "default"
            else:
                method = "rule"
        if method == "reference":
            if nv != SMPL_NUM_VERTICES:
                raise InputError(f"site method 'reference' needs the 6890-vertex SMPL topology; body "
                                 f"model {getattr(data, 'name', '?')!r} has {nv} vertices")
            ids = [SMPLH_SITE_VERTEX_IDS[n] for n in ss.names]
        elif method == "default":
            ids = [DEFAULT_MODEL_SITE_VERTEX_IDS[n] for n in ss.names]
        else:
            ids = [rule_site_vertex(data, n) for n in ss.names]
        source = method
    bad = [v for v in ids if not 0 <= v < nv]
    if bad:
        raise InputError(f"site vertex ids {bad} out of range for a model with {nv} vertices")
    if aux_ids is not None:
        aux = _ids_from(aux_ids, ss.names, "aux_ids")
        bad = [v for v in aux if not 0 <= v < nv]
        if bad:
            raise InputError(f"aux vertex ids {bad} out of range for a model with {nv} vertices")
        same = [n for n, a, v in zip(ss.names, aux, ids) if a == v]
        if same:
            raise InputError(f"aux_ids: the auxiliary vertex equals the site vertex for {same}")
    else:
        aux = [int(a) for a in auxiliary_vertices(faces, ids)]
    rings = [ring(faces, v) for v in ids]
    return SiteTable(ss.names, tuple(ids), tuple(aux), tuple(r[0] for r in rings),
                     tuple(r[1] for r in rings), source, nv)
