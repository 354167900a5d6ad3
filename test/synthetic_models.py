"""Synthetic, correctly-shaped SMPL-family model files for tests (deterministic, no licensed data).

The body is a stick figure built around an SMPL-like rest skeleton (T-pose, SMPL frame: metres,
y up, facing +z, +x = the subject's left; pelvis at (0, -0.22, 0.02), feet at y ~ -1.15):

* one closed tube (rings of vertices + an apex at each end, outward-facing triangles) per joint,
  running from the joint to its main child (leaves and the head: a short extension);
* skinning weights: 1 to the tube's own joint, blended linearly with the parent joint over the
  first quarter of the tube (0.5 / 0.5 at the joint);
* ``J_regressor``: the mean of the tube's first ring, which is centred on the joint, so
  ``J_regressor @ v_template`` is the rest skeleton exactly;
* ``shapedirs``: beta 0 = height (y stretch about the pelvis, 3 % per unit), beta 1 = girth
  (1 cm radial), beta 2 = arm span, then smooth sinusoidal fields of a few mm;
* ``posedirs``: small random correctives (2 mm per unit of R - I), or zeros.

Vertex counts are exact: a few leftover vertices (fewer than a ring) sit on the pelvis tube and
belong to no face. Usage::

    from synthetic_models import write_smplh_npz, write_smpl_pkl
    path = write_smplh_npz(tmp_path / "model.npz")                  # 6890 vertices, 52 joints, 16 betas
    tiny = write_smplh_npz(tmp_path / "tiny.npz", num_vertices=300)  # for gradcheck / numpy oracles
"""
from __future__ import annotations

import io
import pickle
import struct
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse

from empose_core.bodymodel.skeleton import NUM_JOINTS, joint_names_for, parents_for

_BODY = {
    "pelvis": (0.0, -0.22, 0.02), "left_hip": (0.06, -0.31, 0.01), "spine1": (0.0, -0.11, -0.01),
    "left_knee": (0.10, -0.69, 0.01), "spine2": (0.0, 0.03, 0.0), "left_ankle": (0.09, -1.09, -0.03),
    "spine3": (0.0, 0.09, 0.02), "left_foot": (0.12, -1.15, 0.09), "neck": (0.0, 0.30, -0.01),
    "left_collar": (0.08, 0.21, 0.0), "head": (0.0, 0.37, 0.04), "left_shoulder": (0.17, 0.23, -0.01),
    "left_elbow": (0.43, 0.21, -0.03), "left_wrist": (0.68, 0.22, -0.01), "left_hand": (0.76, 0.21, 0.0),
    "jaw": (0.0, 0.34, 0.06), "left_eye": (0.03, 0.42, 0.10),
    # fingers: base joints; joints 2 and 3 continue along +x
    "left_index1": (0.77, 0.215, 0.025), "left_middle1": (0.78, 0.215, 0.0),
    "left_pinky1": (0.75, 0.205, -0.045), "left_ring1": (0.77, 0.21, -0.022),
    "left_thumb1": (0.71, 0.20, 0.03), "left_thumb2": (0.73, 0.19, 0.05), "left_thumb3": (0.75, 0.18, 0.07),
}
_RADIUS = {
    "pelvis": 0.11, "spine1": 0.12, "spine2": 0.125, "spine3": 0.13, "neck": 0.05, "head": 0.09,
    "collar": 0.05, "shoulder": 0.045, "elbow": 0.038, "wrist": 0.025, "hand": 0.025, "hip": 0.075,
    "knee": 0.05, "ankle": 0.04, "foot": 0.035, "jaw": 0.03, "eye": 0.012, "thumb": 0.009,
}
_FINGER_RADIUS = 0.008


def rest_joints(model_type: str = "smplh") -> np.ndarray:
    """The synthetic rest skeleton ``(J, 3)`` metres (SMPL frame, T-pose) of 'smpl', 'smplh' or 'smplx'."""
    out = []
    for name in joint_names_for(model_type):
        side, base = (name.split("_", 1) + [""])[:2] if name.startswith(("left_", "right_")) else ("", name)
        key = f"left_{base}" if side else base
        if key not in _BODY:  # finger joints 2/3 continue their base joint along x
            p = np.array(_BODY[key[:-1] + "1"]) + np.array([0.03 * (int(key[-1]) - 1), 0.0, 0.0])
        else:
            p = np.array(_BODY[key])
        if side == "right":
            p = p * np.array([-1.0, 1.0, 1.0])
        out.append(p)
    return np.asarray(out, dtype=np.float64)


def _radius(name: str) -> float:
    for key, r in _RADIUS.items():
        if key in name:
            return r
    return _FINGER_RADIUS


def _segments(model_type: str) -> tuple[np.ndarray, np.ndarray]:
    """Start (the joint) and end point of each joint's tube, ``(J, 3)`` each."""
    names, parents, joints = joint_names_for(model_type), parents_for(model_type), rest_joints(model_type)
    children: dict[int, list[int]] = {j: [] for j in range(len(names))}
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    ends = np.empty_like(joints)
    for j, name in enumerate(names):
        kids = children[j]
        main = [k for k in kids if names[k] in ("spine1", "neck") or names[k].endswith("middle1")]
        if name == "head":
            ends[j] = joints[j] + (0.0, 0.18, 0.0)
        elif kids:
            ends[j] = joints[(main or kids)[0]]
        else:  # leaf: continue the parent's direction
            d = joints[j] - joints[parents[j]]
            ends[j] = joints[j] + d / np.linalg.norm(d) * max(0.02, 0.6 * np.linalg.norm(d))
    return joints, ends


def make_model_arrays(model_type: str = "smplh", num_vertices: int = 6890, num_betas: int = 16,
                      posedirs: bool = True, seed: int = 0, num_expression: int = 0) -> dict[str, np.ndarray]:
    """The arrays of a synthetic model in the AMASS npz layout (float64; ``f``/``kintree_table`` uint32).

    Keys: v_template (V,3), f (F,3), J_regressor (J,V), weights (V,J), posedirs (V,3,9(J-1)),
    shapedirs (V,3,num_betas + num_expression), kintree_table (2,J) with root parent 4294967295,
    J (J,3), J_regressor_prior, weights_prior, bs_style, bs_type. Needs ``num_vertices >= 5 J``.
    """
    names, parents = joint_names_for(model_type), parents_for(model_type)
    nj = NUM_JOINTS[model_type]
    starts, ends = _segments(model_type)
    around = 8 if num_vertices >= nj * 18 else 3
    min_rings = 2 if around == 8 else 1
    if num_vertices < nj * (2 + around * min_rings):
        raise ValueError(f"num_vertices={num_vertices} is too small for {nj} joints (need >= {nj * 5})")
    lengths = np.linalg.norm(ends - starts, axis=1)
    total_rings = (num_vertices - 2 * nj) // around
    share = lengths / lengths.sum() * (total_rings - min_rings * nj)
    rings = min_rings + np.floor(share).astype(int)
    for j in np.argsort(-(share - np.floor(share)), kind="stable")[: total_rings - rings.sum()]:
        rings[j] += 1

    verts, faces, owner, tpar, radial = [], [], [], [], []
    for j in range(nj):
        a, b = starts[j], ends[j]
        d = (b - a) / np.linalg.norm(b - a)
        ref = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = np.cross(ref, d)
        u /= np.linalg.norm(u)
        w = np.cross(d, u)  # (u, w, d) right-handed
        r = _radius(names[j])
        base = len(verts)
        verts.append(a - 0.5 * r * d)
        owner.append(j), tpar.append(0.0), radial.append(-d)
        ts = np.linspace(0.0, 1.0, rings[j]) if rings[j] > 1 else np.zeros(1)
        for t in ts:
            for k in range(around):
                th = 2 * np.pi * k / around
                rad = np.cos(th) * u + np.sin(th) * w
                verts.append(a + t * (b - a) + r * rad)
                owner.append(j), tpar.append(t), radial.append(rad)
        verts.append(b + 0.5 * r * d)
        owner.append(j), tpar.append(1.0), radial.append(d)
        ring = lambda i, k: base + 1 + i * around + k % around  # noqa: E731
        for k in range(around):
            faces.append((base, ring(0, k + 1), ring(0, k)))
            for i in range(len(ts) - 1):
                faces += [(ring(i, k), ring(i, k + 1), ring(i + 1, k + 1)),
                          (ring(i, k), ring(i + 1, k + 1), ring(i + 1, k))]
            faces.append((base + 1 + len(ts) * around, ring(len(ts) - 1, k), ring(len(ts) - 1, k + 1)))
    rng = np.random.default_rng(seed)
    for _ in range(num_vertices - len(verts)):  # leftovers: on the pelvis tube, in no face
        th, t = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 0.9)
        rad = np.array([np.cos(th), 0.0, np.sin(th)])
        verts.append(starts[0] + t * (ends[0] - starts[0]) + _RADIUS["pelvis"] * rad)
        owner.append(0), tpar.append(t), radial.append(rad)
    v = np.asarray(verts)
    owner_a, t_a, radial_a = np.asarray(owner), np.asarray(tpar), np.asarray(radial)
    nv = len(v)

    weights = np.zeros((nv, nj))
    own = np.where((owner_a > 0) & (t_a < 0.25), 0.5 + 2.0 * t_a, 1.0)
    weights[np.arange(nv), owner_a] = own
    has_parent = owner_a > 0
    par = np.asarray(parents)[owner_a]
    weights[np.arange(nv)[has_parent], par[has_parent]] += 1.0 - own[has_parent]

    jreg = np.zeros((nj, nv))
    for j in range(nj):
        first = int(np.flatnonzero(owner_a == j)[1])  # index 0 of the tube is its start apex
        jreg[j, first:first + around] = 1.0 / around

    k_total = num_betas + num_expression
    shapedirs = np.zeros((nv, 3, k_total))
    dirs = [np.stack([np.zeros(nv), 0.03 * (v[:, 1] - starts[0, 1]), np.zeros(nv)], axis=1),
            0.01 * radial_a,
            np.stack([0.05 * np.where(np.abs(v[:, 0]) > 0.15, v[:, 0] - np.sign(v[:, 0]) * 0.15, 0.0),
                      np.zeros(nv), np.zeros(nv)], axis=1)]
    for k in range(k_total):
        if k < len(dirs) and k < num_betas:
            shapedirs[:, :, k] = dirs[k]
        else:
            omega = rng.normal(size=3) * 3.0
            e = rng.normal(size=3)
            wave = np.sin(v @ omega + rng.uniform(0, 2 * np.pi))
            shapedirs[:, :, k] = 0.004 * wave[:, None] * (e / np.linalg.norm(e))
    p = 9 * (nj - 1)
    pdirs = rng.normal(size=(nv, 3, p)) * 0.002 if posedirs else np.zeros((nv, 3, p))
    kintree = np.stack([np.asarray(parents, dtype=np.int64), np.arange(nj)]).astype(np.uint32)
    return {
        "v_template": v, "f": np.asarray(faces, dtype=np.uint32), "J_regressor": jreg, "weights": weights,
        "posedirs": pdirs, "shapedirs": shapedirs, "kintree_table": kintree, "J": jreg @ v,
        "J_regressor_prior": jreg.copy(), "weights_prior": weights.copy(),
        "bs_style": np.array("lbs"), "bs_type": np.array("lrotmin"),
    }


def write_npz(path: str | Path, arrays: dict[str, Any]) -> Path:
    """Write ``arrays`` as an uncompressed npz (no pickled objects) and return the path."""
    path = Path(path)
    np.savez(path, **arrays)
    return path


def write_smplh_npz(path: str | Path, num_vertices: int = 6890, num_betas: int = 16, posedirs: bool = True,
                    seed: int = 0) -> Path:
    """An AMASS-style SMPL-H ``model.npz`` (52 joints, posedirs (V, 3, 459)); returns the path."""
    return write_npz(path, make_model_arrays("smplh", num_vertices, num_betas, posedirs, seed))


def write_smpl_npz(path: str | Path, num_vertices: int = 6890, num_betas: int = 10, posedirs: bool = True,
                   seed: int = 0) -> Path:
    """An SMPL-layout npz (24 joints, posedirs (V, 3, 207)); returns the path."""
    return write_npz(path, make_model_arrays("smpl", num_vertices, num_betas, posedirs, seed))


def write_smplx_npz(path: str | Path, num_vertices: int = 2000, num_betas: int = 10, num_expression: int = 10,
                    posedirs: bool = True, seed: int = 0) -> Path:
    """An SMPL-X-style npz (55 joints, posedirs (V, 3, 486), shapedirs = betas then expression
    directions, plus ignored hand-PCA / landmark keys); returns the path."""
    arrays = make_model_arrays("smplx", num_vertices, num_betas, posedirs, seed, num_expression)
    arrays.update(hands_componentsl=np.eye(45), hands_meanl=np.zeros(45), hands_componentsr=np.eye(45),
                  hands_meanr=np.zeros(45), lmk_faces_idx=np.arange(51, dtype=np.int64))
    return write_npz(path, arrays)


class Ch:
    """Pickled under the name ``chumpy.ch.Ch`` (see :func:`write_pkl`); the state keeps ``x``."""

    def __init__(self, x: np.ndarray) -> None:
        self.x = np.asarray(x)


class Select:
    """Pickled as ``chumpy.reordering.Select``: ``a.ravel()[idxs]`` reshaped to ``preferred_shape``."""

    def __init__(self, a: Any, idxs: np.ndarray, preferred_shape: tuple[int, ...]) -> None:
        self.a, self.idxs, self.preferred_shape = a, idxs, preferred_shape


class _Python2Pickler(pickle._Pickler):  # the pure-Python pickler, whose dispatch table can be changed
    dispatch = pickle._Pickler.dispatch.copy()

    def _save_bytes_as_py2_str(self, obj: bytes) -> None:
        # Python 2 wrote byte strings (e.g. numpy's raw array data) as str: read back with latin1.
        n = len(obj)
        self.write((pickle.SHORT_BINSTRING + bytes([n]) if n < 256 else pickle.BINSTRING + struct.pack("<i", n)) + obj)
        self.memoize(obj)

    dispatch[bytes] = _save_bytes_as_py2_str


def chumpy_pickle_bytes(obj: Any, sparse_module: str = "scipy.sparse.csc", python2: bool = True,
                        protocol: int = 2) -> bytes:
    """Pickle ``obj`` as an old SMPL file would be: :class:`Ch` / :class:`Select` under their
    chumpy names, scipy CSC matrices under ``sparse_module``, numpy under 'numpy.core.multiarray';
    with ``python2``, bytes as Python-2 str (needs encoding='latin1'). ``protocol`` <= 2."""
    buf = io.BytesIO()
    (_Python2Pickler if python2 else pickle.Pickler)(buf, protocol=protocol).dump(obj)
    data = buf.getvalue()
    for cls, target in ((Ch, "chumpy.ch"), (Select, "chumpy.reordering")):
        data = data.replace(f"c{cls.__module__}\n{cls.__name__}\n".encode(), f"c{target}\n{cls.__name__}\n".encode())
    csc_module = type(scipy.sparse.csc_matrix((1, 1))).__module__
    data = data.replace(f"c{csc_module}\ncsc_matrix\n".encode(), f"c{sparse_module}\ncsc_matrix\n".encode())
    return data.replace(b"cnumpy._core.multiarray\n", b"cnumpy.core.multiarray\n")


def write_pkl(path: str | Path, arrays: dict[str, Any], sparse_module: str = "scipy.sparse.csc",
              chumpy: bool = True, python2: bool = True) -> Path:
    """Write an SMPL-style pickle of ``arrays``: float arrays wrapped in chumpy ``Ch`` objects (when
    ``chumpy``), ``J_regressor`` as a scipy CSC matrix; see :func:`chumpy_pickle_bytes`."""
    out: dict[str, Any] = {}
    for key, a in arrays.items():
        if key == "J_regressor":
            out[key] = scipy.sparse.csc_matrix(a)
        elif chumpy and isinstance(a, np.ndarray) and a.dtype.kind == "f":
            out[key] = Ch(a)
        else:
            out[key] = a
    path = Path(path)
    path.write_bytes(chumpy_pickle_bytes(out, sparse_module, python2))
    return path


def write_smpl_pkl(path: str | Path, num_vertices: int = 6890, num_betas: int = 10, posedirs: bool = True,
                   seed: int = 0, sparse_module: str = "scipy.sparse.csc") -> Path:
    """An SMPL ``.pkl`` (24 joints) with chumpy-like arrays and a sparse ``J_regressor``; returns the path."""
    return write_pkl(path, make_model_arrays("smpl", num_vertices, num_betas, posedirs, seed), sparse_module)


def write_smplh_pkl(path: str | Path, num_vertices: int = 6890, num_betas: int = 16, posedirs: bool = True,
                    seed: int = 0, sparse_module: str = "scipy.sparse.csc") -> Path:
    """The synthetic SMPL-H model of :func:`write_smplh_npz` as a chumpy-style ``.pkl``; returns the path."""
    return write_pkl(path, make_model_arrays("smplh", num_vertices, num_betas, posedirs, seed), sparse_module)
