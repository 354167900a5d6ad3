#!/usr/bin/env python3
"""Generate ``empose_core/assets/body/default_body.npz``, empose's free default body model.

The output is an SMPL-H-layout ``model.npz`` (the keys and shapes of the AMASS "Extended SMPL+H"
file, so the same loader reads both) derived from the Anny body model. It is *not* SMPL: its
topology, shape space and betas are its own.

Procedure (one function per step below):

1. ``sample_phenotypes``: 1500 training + 200 held-out adult phenotypes from
   ``anny.shape_distribution.SimpleShapeDistribution`` (morphological age U(18, 80), sex U(0, 1)).
2. ``anny_rest``: Anny's rest mesh and rest bones for each phenotype (its A-pose).
3. ``tpose_rotations`` + ``anny_pose``: re-pose every body into an SMPL-like T-pose with Anny's own
   skinning (``world-orient`` pose parameters): upper arms horizontal along +-x, elbows straight,
   hands flat (palm down, fingers 2-5 straight in the palm plane; the forearm-axis part of the hand
   rotation goes to the forearm twist bone ``lowerarm02``), legs straight in the frontal plane
   with the feet kept at their rest orientation.
4. ``to_smpl_frame``: axis change (x, y, z)_SMPL = (x, z, -y)_Anny (y up, facing +z, +x = subject's
   left) and a per-body translation putting its pelvis joint at the origin.
5. ``joints_from_bones``: the 52 SMPL-H joints, each the head of one Anny bone
   (feet: the mean of the toe1-1..toe5-1 heads), see ``JOINT_TABLE``.
6. ``fit_pca``: PCA over the training T-pose meshes; ``v_template`` = mean, ``shapedirs`` = top 16
   components scaled by sqrt(eigenvalue), so betas ~ N(0, 1) over the sampled population.
7. ``fit_joint_regressor``: per joint a signed ridge regression with a sum-to-one constraint on ~300
   candidate vertices (its skinning ring and its nearest vertices), ridge strength chosen on a
   validation split of the training meshes.
8. ``aggregate_weights``: Anny's 104-bone skinning weights summed into the 52 joint groups.
9. ``evaluate``: the quality table (PCA variance, held-out reconstruction, regressor error, weight
   aggregation vs Anny's own skinning on random poses, re-pose edge stretch), then the file is
   written (``write_npz``: fixed zip timestamps, so the same inputs give the same bytes) and its
   sha256 printed.

``posedirs`` are zeros (Anny has no pose correctives) and ``kintree_table`` holds the SMPL-H
parents with the root's parent stored as 4294967295, as in the AMASS file.

Licences: Anny code is Apache-2.0 (c) 2025 NAVER Corp. (arXiv 2511.03589); its mesh, rig and
phenotype data are MakeHuman/MPFB2 assets under CC0 1.0. The output ships with the Apache-2.0 text
(``LICENSE``) and an attribution ``NOTICE``. Only Anny's own topology and rig are used: never its
non-commercial SMPL/SMPL-X correspondence data (``smpl``/``smplx`` topologies, ``anny2smpl``,
``noncommercial.zip``), and nothing here downloads anything.

This script is the only place in the repository that imports anny. It needs, at generation time
only: ``pip install --no-deps anny==0.6.2 roma trimesh`` (warp-lang is not needed: anny falls back to
its torch LBS). The first Anny construction builds a cache (~1-1.5 min, ~790 MB) in
``--cache-dir``.
"""
from __future__ import annotations

import argparse
import hashlib
import io
import os
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from empose_core.rotations import (  # noqa: E402
    axis_angle_to_matrix,
    matrix_to_quaternion,
    quaternion_to_matrix,
)

DEFAULT_OUT = REPO / "empose_core" / "assets" / "body" / "default_body.npz"
MODEL_NAME = "empose-default-anny"
ROOT_PARENT = 4294967295  # uint32(-1), as stored in the AMASS SMPL-H file
N_BETAS = 16
N_POSEDIRS = 459  # 51 joints x 9, SMPL-H

# x_smpl = P @ x_anny: (x, y, z)_SMPL = (x, z, -y)_Anny.
ANNY_TO_SMPL = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], dtype=torch.float64)

TOES = ["toe1-1", "toe1-2"] + [f"toe{t}-{k}" for t in range(2, 6) for k in (1, 2, 3)]
# SMPL-H finger -> Anny finger: index, middle, pinky, ring, thumb = finger2, 3, 5, 4, 1.
FINGERS = [("index", 2), ("middle", 3), ("pinky", 5), ("ring", 4), ("thumb", 1)]


def _build_joint_table() -> list[tuple[str, int, list[str], list[str]]]:
    """(SMPL-H name, parent index, Anny bones whose heads are averaged, Anny bones it drives)."""
    t: list[tuple[str, int, list[str], list[str]]] = []

    def add(name, parent, heads, driven):
        t.append((name, parent, heads, driven))

    def lr(fmt, side):
        return fmt.replace("#", side)

    add("pelvis", -1, ["root"], ["root", "pelvis.L", "pelvis.R", "spine05"])
    for smpl_side, s in (("left", "L"), ("right", "R")):
        add(f"{smpl_side}_hip", 0, [f"upperleg01.{s}"], [f"upperleg01.{s}", f"upperleg02.{s}"])
    add("spine1", 0, ["spine04"], ["spine04", "spine03"])
    for smpl_side, s in (("left", "L"), ("right", "R")):
        add(f"{smpl_side}_knee", 1 if s == "L" else 2, [f"lowerleg01.{s}"],
            [f"lowerleg01.{s}", f"lowerleg02.{s}"])
    add("spine2", 3, ["spine02"], ["spine02"])
    for smpl_side, s in (("left", "L"), ("right", "R")):
        add(f"{smpl_side}_ankle", 4 if s == "L" else 5, [f"foot.{s}"], [f"foot.{s}"])
    add("spine3", 6, ["spine01"], ["spine01"])
    for smpl_side, s in (("left", "L"), ("right", "R")):
        add(f"{smpl_side}_foot", 7 if s == "L" else 8, [f"toe{k}-1.{s}" for k in range(1, 6)],
            [f"{b}.{s}" for b in TOES])
    add("neck", 9, ["neck01"], ["neck01", "neck02", "neck03"])
    for smpl_side, s in (("left", "L"), ("right", "R")):
        add(f"{smpl_side}_collar", 9, [f"clavicle.{s}"], [f"clavicle.{s}", f"shoulder01.{s}"])
    add("head", 12, ["head"], ["head", "eye.L", "eye.R"])
    for smpl_side, s in (("left", "L"), ("right", "R")):
        add(f"{smpl_side}_shoulder", 13 if s == "L" else 14, [f"upperarm01.{s}"],
            [f"upperarm01.{s}", f"upperarm02.{s}"])
    for smpl_side, s in (("left", "L"), ("right", "R")):
        add(f"{smpl_side}_elbow", 16 if s == "L" else 17, [f"lowerarm01.{s}"],
            [f"lowerarm01.{s}", f"lowerarm02.{s}"])
    for smpl_side, s in (("left", "L"), ("right", "R")):
        add(f"{smpl_side}_wrist", 18 if s == "L" else 19, [f"wrist.{s}"],
            [f"wrist.{s}"] + [f"metacarpal{k}.{s}" for k in range(1, 5)])
    for smpl_side, s in (("left", "L"), ("right", "R")):
        wrist = 20 if s == "L" else 21
        for finger, k in FINGERS:
            for seg in (1, 2, 3):
                parent = wrist if seg == 1 else len(t) - 1
                bone = lr(f"finger{k}-{seg}.#", s)
                add(f"{smpl_side}_{finger}{seg}", parent, [bone], [bone])
    return t


JOINT_TABLE = _build_joint_table()
JOINT_NAMES = [row[0] for row in JOINT_TABLE]
SMPLH_PARENTS = [row[1] for row in JOINT_TABLE]


# ----------------------------------------------------------------------------------------------
# Anny access (the only anny imports of the repository)
# ----------------------------------------------------------------------------------------------

def load_anny(cache_dir: Path):
    """Anny's default full-body model (rig 'anny', 104 bones; topology 'anny', 13,718 vertices),
    float64, torch LBS. Builds the cache in ``cache_dir`` on first use."""
    os.environ["ANNY_CACHE_DIR"] = str(cache_dir)
    import warnings

    import anny
    import anny.paths

    anny.paths.set_anny_cache_path(cache_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "Fallback to lbs skinning" (no warp) is intended
        model = anny.Anny(rig="anny", topology="anny", skinning_method="lbs")
    return model


def sample_phenotypes(model, n: int, seed: int) -> dict[str, torch.Tensor]:
    """``n`` adult phenotypes from ``SimpleShapeDistribution`` with morphological age U(18, 80).

    Returns a dict label -> (n,) float64 tensor of Anny phenotype values in [0, 1]."""
    from anny.shape_distribution import SimpleShapeDistribution

    torch.manual_seed(seed)
    age = torch.distributions.Uniform(torch.tensor(18.0, dtype=model.dtype), torch.tensor(80.0, dtype=model.dtype))
    dist = SimpleShapeDistribution(model, morphological_age_distribution=age)
    _, phen = dist.sample(n)
    return {k: v.to(model.dtype) for k, v in phen.items()}


def _chunks(phen: dict[str, torch.Tensor], size: int):
    n = next(iter(phen.values())).shape[0]
    for a in range(0, n, size):
        yield a, {k: v[a:a + size] for k, v in phen.items()}


@torch.no_grad()
def anny_rest(model, phen: dict[str, torch.Tensor], chunk: int = 100) -> dict[str, torch.Tensor]:
    """Anny's rest state (A-pose, Anny frame: z up, facing -y, metres) per phenotype:
    ``rest_vertices`` (B, V, 3), ``rest_bone_heads`` (B, 104, 3), ``rest_bone_poses`` (B, 104, 4, 4)."""
    parts: dict[str, list[torch.Tensor]] = {"rest_vertices": [], "rest_bone_heads": [], "rest_bone_poses": []}
    for _, p in _chunks(phen, chunk):
        out = model(phenotype_kwargs=p)
        for k in parts:
            parts[k].append(out[k])
    return {k: torch.cat(v) for k, v in parts.items()}


@torch.no_grad()
def anny_pose(model, phen: dict[str, torch.Tensor], rest_R: torch.Tensor, rest_h: torch.Tensor,
              G: torch.Tensor, chunk: int = 100) -> tuple[torch.Tensor, torch.Tensor]:
    """Skin Anny with its own LBS so that bone ``c`` is rotated by the world rotation ``G[:, c]``
    (relative to its rest orientation), each bone head following its parent, the root head fixed.

    ``rest_R`` (B, 104, 3, 3), ``rest_h`` (B, 104, 3), ``G`` (B, 104, 3, 3), Anny frame.
    Returns posed vertices (B, V, 3) and posed bone heads (B, 104, 3)."""
    D = torch.zeros(G.shape[:-2] + (4, 4), dtype=G.dtype)
    D[..., :3, :3] = G @ rest_R  # 'world-orient': the absolute bone orientation
    D[..., 0, :3, 3] = rest_h[:, 0]  # root pose = its rest position (rotated about its head)
    D[..., 3, 3] = 1.0
    verts, heads = [], []
    for a, p in _chunks(phen, chunk):
        out = model(pose_parameters=D[a:a + chunk], phenotype_kwargs=p, pose_parameterization="world-orient")
        verts.append(out["vertices"])
        heads.append(out["bone_poses"][..., :3, 3])
    return torch.cat(verts), torch.cat(heads)


# ----------------------------------------------------------------------------------------------
# T-pose
# ----------------------------------------------------------------------------------------------

def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True)


def _min_rotation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Smallest rotation taking direction ``a`` to direction ``b``: (..., 3) x2 -> (..., 3, 3)."""
    a, b = _unit(a), _unit(b)
    c = torch.linalg.cross(a, b)
    s = c.norm(dim=-1, keepdim=True)
    angle = torch.atan2(s, (a * b).sum(-1, keepdim=True))
    return axis_angle_to_matrix(c / s.clamp_min(1e-12) * angle)


def _frame(d: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """Right-handed orthonormal frame with columns (d, n', d x n'), n' = n made orthogonal to d."""
    d = _unit(d)
    n = _unit(n - (n * d).sum(-1, keepdim=True) * d)
    return torch.stack([d, n, torch.linalg.cross(d, n)], dim=-1)


def _twist_swing(Q: torch.Tensor, axis: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Q = swing @ twist with twist about ``axis`` (..., 3). Returns (twist, swing) matrices."""
    q = matrix_to_quaternion(Q)  # (x, y, z, w)
    proj = (q[..., :3] * axis).sum(-1, keepdim=True) * axis
    tw = torch.cat([proj, q[..., 3:]], dim=-1)
    tw = tw / tw.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    twist = quaternion_to_matrix(tw)
    return twist, Q @ twist.transpose(-1, -2)


def _descendants(parents: list[int], root: int) -> list[int]:
    out = [root]
    for c in range(len(parents)):  # Anny bones are topologically ordered
        if parents[c] in out and c not in out:
            out.append(c)
    return out


def tpose_rotations(bone_labels: list[str], bone_parents: list[int], heads: torch.Tensor,
                    rest_R: torch.Tensor) -> torch.Tensor:
    """World rotations (B, 104, 3, 3) that take Anny's A-pose to a T-pose (Anny frame).

    ``heads`` (B, 104, 3) rest bone heads, ``rest_R`` (B, 104, 3, 3) rest bone orientations (the
    bone's y axis runs along the bone). Rotations are composed from the root outwards; every bone
    of a rotated subtree gets the subtree rotation, so its pivot is the subtree's (already moved)
    head.
    """
    ix = {n: i for i, n in enumerate(bone_labels)}
    B = heads.shape[0]
    dt = heads.dtype
    G = torch.eye(3, dtype=dt).expand(B, len(bone_labels), 3, 3).clone()
    down = torch.tensor([0.0, 0.0, -1.0], dtype=dt)

    def h(name):
        return heads[:, ix[name]]

    def rotate_subtree(name, Q):
        for c in _descendants(bone_parents, ix[name]):
            G[:, c] = Q @ G[:, c]

    for s, sign in (("L", 1.0), ("R", -1.0)):
        lateral = torch.tensor([sign, 0.0, 0.0], dtype=dt).expand(B, 3)
        # Arm: upper arm along +-x, then the forearm straight along it.
        q_arm = _min_rotation(h(f"lowerarm01.{s}") - h(f"upperarm01.{s}"), lateral)
        rotate_subtree(f"upperarm01.{s}", q_arm)
        fore = G[:, ix[f"lowerarm01.{s}"]] @ (h(f"wrist.{s}") - h(f"lowerarm01.{s}"))[..., None]
        rotate_subtree(f"lowerarm01.{s}", _min_rotation(fore[..., 0], lateral))
        # Hand: knuckle line mean along +-x, palm facing down (-z). The part of that rotation
        # about the forearm axis goes to the forearm twist bone, the rest to the wrist.
        Gw = G[:, ix[f"wrist.{s}"]]
        knuckles = [h(f"finger{k}-1.{s}") for k in (2, 3, 4, 5)]
        d = Gw @ (torch.stack(knuckles).mean(0) - h(f"wrist.{s}"))[..., None]
        across = Gw @ (knuckles[0] - knuckles[3])[..., None]  # pinky -> index knuckle, rotated
        palm = sign * torch.linalg.cross(d[..., 0], across[..., 0])
        current = _frame(d[..., 0], palm)
        target = _frame(lateral, down.expand(B, 3))
        q_hand = target @ current.transpose(-1, -2)
        twist, swing = _twist_swing(q_hand, lateral)
        rotate_subtree(f"lowerarm02.{s}", twist)
        rotate_subtree(f"wrist.{s}", swing)
        # Fingers 2-5 straight: every phalanx along the horizontal part of its proximal phalanx.
        for k in (2, 3, 4, 5):
            y1 = G[:, ix[f"finger{k}-1.{s}"]] @ rest_R[:, ix[f"finger{k}-1.{s}"], :, 1:2]
            t = y1[..., 0].clone()
            t[:, 2] = 0.0
            for seg in (1, 2, 3):
                b = ix[f"finger{k}-{seg}.{s}"]
                y = G[:, b] @ rest_R[:, b, :, 1:2]
                rotate_subtree(f"finger{k}-{seg}.{s}", _min_rotation(y[..., 0], t))
        # Leg: thigh and shin along the hip->ankle line without its forward component; the foot
        # keeps its rest orientation (flat).
        leg = h(f"foot.{s}") - h(f"upperleg01.{s}")
        leg[:, 1] = 0.0
        rotate_subtree(f"upperleg01.{s}", _min_rotation(h(f"lowerleg01.{s}") - h(f"upperleg01.{s}"), leg))
        shin = G[:, ix[f"lowerleg01.{s}"]] @ (h(f"foot.{s}") - h(f"lowerleg01.{s}"))[..., None]
        rotate_subtree(f"lowerleg01.{s}", _min_rotation(shin[..., 0], leg))
        for c in _descendants(bone_parents, ix[f"foot.{s}"]):
            G[:, c] = torch.eye(3, dtype=dt)
    return G


# ----------------------------------------------------------------------------------------------
# Frames, joints, PCA, regressor, weights
# ----------------------------------------------------------------------------------------------

def joints_from_bones(bone_labels: list[str], heads: torch.Tensor) -> torch.Tensor:
    """(B, 104, 3) bone heads -> (B, 52, 3) SMPL-H joints per ``JOINT_TABLE`` (any frame)."""
    ix = {n: i for i, n in enumerate(bone_labels)}
    return torch.stack([heads[:, [ix[b] for b in row[2]]].mean(1) for row in JOINT_TABLE], dim=1)


def to_smpl_frame(verts: torch.Tensor, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Anny frame -> SMPL frame (y up, facing +z, +x = subject's left), each body translated so
    that its pelvis joint is at the origin. (B, V, 3), (B, 52, 3) -> same shapes."""
    P = ANNY_TO_SMPL.to(verts.dtype)
    v, j = verts @ P.T, joints @ P.T
    pelvis = j[:, :1]
    return v - pelvis, j - pelvis


def group_matrix(bone_labels: list[str]) -> torch.Tensor:
    """(104, 52) one-hot: bone -> the SMPL-H joint that drives it. Every bone exactly once."""
    ix = {n: i for i, n in enumerate(bone_labels)}
    M = torch.zeros(len(bone_labels), len(JOINT_TABLE), dtype=torch.float64)
    for j, row in enumerate(JOINT_TABLE):
        for b in row[3]:
            M[ix[b], j] += 1.0
    if not torch.equal(M.sum(1), torch.ones(len(bone_labels), dtype=torch.float64)):
        bad = [bone_labels[i] for i in torch.nonzero(M.sum(1) != 1).flatten().tolist()]
        raise RuntimeError(f"bones not driven by exactly one joint: {bad}")
    return M


def aggregate_weights(dense_bone_weights: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
    """(V, 104) Anny skinning weights -> (V, 52), rows summing to 1."""
    w = dense_bone_weights.to(torch.float64) @ M
    return w / w.sum(1, keepdim=True)


def fit_pca(X: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """PCA of training meshes X (N, V, 3). Returns mean (V, 3), unit components (k, V, 3) and all
    eigenvalues (N,) (variance per component, m^2), via the N x N Gram matrix."""
    N = X.shape[0]
    mean = X.mean(0)
    Xc = (X - mean).reshape(N, -1)
    evals, U = torch.linalg.eigh(Xc @ Xc.T)
    order = torch.argsort(evals, descending=True)
    evals, U = evals[order].clamp_min(0.0), U[:, order]
    comps = (U[:, :k].T @ Xc) / evals[:k].sqrt()[:, None]
    comps = comps / comps.norm(dim=1, keepdim=True)
    # Deterministic signs: component 0 positive = taller (head-top vertex up); the others with
    # their largest-magnitude coordinate positive.
    top = int(torch.argmax(mean[:, 1]))
    signs = torch.sign(comps[torch.arange(k), comps.abs().argmax(1)])
    signs[0] = 1.0 if comps[0].reshape(-1, 3)[top, 1] >= 0 else -1.0
    comps = comps * signs[:, None]
    return mean, comps.reshape(k, -1, 3), evals / (N - 1)


def candidate_vertices(j: int, joint: torch.Tensor, verts: torch.Tensor, w52: torch.Tensor,
                       n_ring: int = 150, n_total: int = 300) -> torch.Tensor:
    """Candidate vertex ids for joint ``j``: the ``n_ring`` vertices nearest to it among those
    skinned to both it and its parent (or a child, for the root), filled up to ``n_total`` with
    the nearest remaining vertices. ``joint`` (3,), ``verts`` (V, 3), ``w52`` (V, 52)."""
    dist = (verts - joint).norm(dim=1)
    other = SMPLH_PARENTS[j] if SMPLH_PARENTS[j] >= 0 else None
    if other is None:
        kids = [c for c, p in enumerate(SMPLH_PARENTS) if p == j]
        w_other = w52[:, kids].sum(1)
    else:
        w_other = w52[:, other]
    ring = torch.nonzero((w52[:, j] > 0.01) & (w_other > 0.01)).flatten()
    ring = ring[torch.argsort(dist[ring])[:n_ring]]
    mask = torch.ones(verts.shape[0], dtype=torch.bool)
    mask[ring] = False
    rest = torch.nonzero(mask).flatten()
    rest = rest[torch.argsort(dist[rest])[: n_total - ring.numel()]]
    return torch.cat([ring, rest])


def _ridge_sum_to_one(A: torch.Tensor, b: torch.Tensor, lam: float) -> torch.Tensor:
    """argmin_w ||A w - b||^2 + lam ||w||^2 subject to sum(w) = 1 (KKT system). A (M, n), b (M,)."""
    n = A.shape[1]
    K = torch.zeros(n + 1, n + 1, dtype=A.dtype)
    K[:n, :n] = A.T @ A + lam * torch.eye(n, dtype=A.dtype)
    K[:n, n] = 1.0
    K[n, :n] = 1.0
    rhs = torch.cat([A.T @ b, torch.ones(1, dtype=A.dtype)])
    return torch.linalg.solve(K, rhs)[:n]


def _design(verts: torch.Tensor, joints: torch.Tensor, cand: torch.Tensor, j: int):
    # The three coordinates share one weight per vertex (SMPL's regressor convention).
    A = verts[:, cand].permute(0, 2, 1).reshape(-1, cand.numel())
    return A, joints[:, j].reshape(-1)


def fit_joint_regressor(verts: torch.Tensor, joints: torch.Tensor, w52: torch.Tensor,
                        lams: tuple[float, ...] = (1e-12, 1e-11, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5),
                        tol_m: float = 5e-5) -> tuple[torch.Tensor, dict[int, float]]:
    """Signed ridge J_regressor (52, V), rows summing to 1, from training meshes (N, V, 3) and
    joints (N, 52, 3) (metres).

    Per joint, the ridge strength (relative to the mean diagonal of A^T A) is the largest on the
    grid whose RMS error on the last fifth of the training meshes (fit on the others) stays below
    max(``tol_m``, 1.25 x the best RMS on the grid) (``tol_m`` = 50 um): the smallest ridge fits
    best but with large, cancelling weights, and 50 um is far below what joint centres mean. The
    row is then refitted on all training meshes."""
    N, V, _ = verts.shape
    n_val = N // 5
    mean_v, mean_j = verts.mean(0), joints.mean(0)
    reg = torch.zeros(len(JOINT_TABLE), V, dtype=torch.float64)
    chosen: dict[int, float] = {}
    for j in range(len(JOINT_TABLE)):
        cand = candidate_vertices(j, mean_j[j], mean_v, w52)
        A, b = _design(verts[: N - n_val], joints[: N - n_val], cand, j)
        Av, bv = _design(verts[N - n_val:], joints[N - n_val:], cand, j)
        scale = float((A * A).sum(0).mean())
        rms = [float(((Av @ _ridge_sum_to_one(A, b, lam * scale) - bv) ** 2).mean().sqrt()) for lam in lams]
        lam = max(lam for lam, e in zip(lams, rms) if e <= max(tol_m, 1.25 * min(rms)))
        chosen[j] = lam
        A, b = _design(verts, joints, cand, j)
        reg[j, cand] = _ridge_sum_to_one(A, b, lam * float((A * A).sum(0).mean()))
    return reg, chosen


# ----------------------------------------------------------------------------------------------
# Evaluation
# ----------------------------------------------------------------------------------------------

def world_lbs(v_rest: torch.Tensor, heads: torch.Tensor, parents: list[int], weights: torch.Tensor,
              rot: torch.Tensor) -> torch.Tensor:
    """LBS from a rest pose with per-bone *world* rotations about the bones' heads, each head
    following its parent, the root head fixed (no correctives). For SMPL-H joints this is SMPL's
    LBS with trans = 0 and pelvis-relative positions.

    v_rest (B, V, 3), heads (B, J, 3), parents (J,) with -1 for the root (topologically ordered),
    weights (V, J), rot (B, J, 3, 3) world rotations. Returns (B, V, 3)."""
    posed = [heads[:, 0]]
    for c in range(1, len(parents)):
        p = parents[c]
        posed.append(posed[p] + (rot[:, p] @ (heads[:, c] - heads[:, p])[..., None])[..., 0])
    t = torch.stack(posed, 1) - (rot @ heads[..., None])[..., 0]
    Rv = torch.einsum("vj,bjkl->bvkl", weights, rot)
    tv = torch.einsum("vj,bjk->bvk", weights, t)
    return (Rv @ v_rest[..., None])[..., 0] + tv


def global_rotations(local: torch.Tensor) -> torch.Tensor:
    """SMPL-H local joint rotations (B, 52, 3, 3) -> world rotations (B, 52, 3, 3)."""
    glob = [local[:, 0]]
    for j in range(1, local.shape[1]):
        glob.append(glob[SMPLH_PARENTS[j]] @ local[:, j])
    return torch.stack(glob, 1)


def weight_aggregation_error(model, phen, rest, G, w52, M, n_poses: int, sigma: float,
                             seed: int) -> dict[str, float]:
    """The 52-joint LBS of the T-pose bodies (stored weights) on random poses (axis-angle
    ~ N(0, sigma^2) per component, every joint) against (a) Anny's 104-bone LBS of the same
    T-pose bodies, each bone rotated with its joint (isolates the weight aggregation), and (b)
    Anny's own skinning from its A-pose rest with the re-pose composed in (adds the re-pose,
    which LBS cannot undo exactly where a vertex blends differently re-posed bones).
    Returns vertex distances (mm), also excluding the toe-weighted vertices."""
    B = next(iter(phen.values())).shape[0]
    reps = n_poses // B
    phen = {k: v.repeat_interleave(reps) for k, v in phen.items()}
    R_A, h_A = rest["rest_bone_poses"][..., :3, :3], rest["rest_bone_heads"]
    R_A, h_A, G = (x.repeat_interleave(reps, 0) for x in (R_A, h_A, G))
    v_t, heads_t = anny_pose(model, phen, R_A, h_A, G)
    j_anny = joints_from_bones(model.bone_labels, heads_t)
    P = ANNY_TO_SMPL
    heads_s = heads_t @ P.T - (j_anny[:, :1] @ P.T)
    v_t, j_t = to_smpl_frame(v_t, j_anny)
    gen = torch.Generator().manual_seed(seed)
    aa = torch.randn(v_t.shape[0], len(JOINT_TABLE), 3, generator=gen, dtype=torch.float64) * sigma
    Rg = global_rotations(axis_angle_to_matrix(aa))
    ours = world_lbs(v_t, j_t, SMPLH_PARENTS, w52, Rg)
    group = torch.argmax(M, dim=1)
    bone_w = model.dense_vertex_bone_weights.to(torch.float64)
    anny_t = world_lbs(v_t, heads_s, [int(p) for p in model.bone_parents], bone_w, Rg[:, group])
    v_a, heads_a = anny_pose(model, phen, R_A, h_A, (P.T @ Rg @ P)[:, group] @ G)
    v_a, _ = to_smpl_frame(v_a, joints_from_bones(model.bone_labels, heads_a))
    toe_cols = [j for j, row in enumerate(JOINT_TABLE) if row[0].endswith("_foot")]
    no_toes = w52[:, toe_cols].sum(1) == 0
    res: dict[str, float] = {"n_samples": int(v_t.shape[0]), "n_toe_vertices": int((~no_toes).sum())}
    for key, ref in (("agg", anny_t), ("anny", v_a)):
        err = (ours - ref).norm(dim=-1) * 1000.0
        res[f"{key}_mean"] = float(err.mean())
        res[f"{key}_p99"] = float(torch.quantile(err.flatten(), 0.99))
        res[f"{key}_max"] = float(err.max())
        res[f"{key}_mean_no_toes"] = float(err[:, no_toes].mean())
        res[f"{key}_p99_no_toes"] = float(torch.quantile(err[:, no_toes].flatten(), 0.99))
        res[f"{key}_max_no_toes"] = float(err[:, no_toes].max())
    return res


def edge_stretch(faces: torch.Tensor, v_rest: torch.Tensor, v_t: torch.Tensor) -> dict[str, float]:
    """Edge-length ratio T-pose / A-pose: percentiles over the unique edges of the given bodies."""
    e = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).sort(dim=1).values.unique(dim=0)
    la = (v_rest[:, e[:, 0]] - v_rest[:, e[:, 1]]).norm(dim=-1)
    lt = (v_t[:, e[:, 0]] - v_t[:, e[:, 1]]).norm(dim=-1)
    r = (lt / la.clamp_min(1e-9)).flatten()
    q = torch.quantile(r, torch.tensor([0.01, 0.5, 0.99], dtype=r.dtype))
    return {"p1": float(q[0]), "p50": float(q[1]), "p99": float(q[2]), "max": float(r.max())}


def signed_volume(v: torch.Tensor, f: torch.Tensor) -> float:
    """Enclosed volume (m^3) of mesh (V, 3) with faces (F, 3); > 0 for outward-facing winding."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float((a * torch.linalg.cross(b, c)).sum() / 6.0)


# ----------------------------------------------------------------------------------------------
# Output
# ----------------------------------------------------------------------------------------------

def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """np.savez_compressed-compatible file with fixed zip timestamps (byte-reproducible).
    Returns its sha256 (hex)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(arr), allow_pickle=False)
    data = buf.getvalue()
    path.write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0] + " Needs, at generation time only: "
        "pip install --no-deps anny==0.6.2 roma trimesh (no warp-lang). Prints a quality table "
        "and the sha256 of the output.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .npz")
    ap.add_argument("--cache-dir", type=Path,
                    default=Path(os.environ.get("ANNY_CACHE_DIR", "/tmp/anny_cache")),
                    help="Anny cache (built on first use: ~790 MB); default $ANNY_CACHE_DIR or /tmp/anny_cache")
    ap.add_argument("--n-train", type=int, default=1500, help="training phenotypes for the PCA/regressor")
    ap.add_argument("--n-test", type=int, default=200, help="held-out phenotypes for the quality table")
    ap.add_argument("--seed", type=int, default=0, help="seed of the phenotype sampling and random poses")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (fixed for reproducibility)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True)

    model = load_anny(args.cache_dir)
    labels, parents = list(model.bone_labels), [int(p) for p in model.bone_parents]
    log(f"anny loaded: {model.template_vertices.shape[0]} vertices, {len(labels)} bones")
    M = group_matrix(labels)

    n = args.n_train + args.n_test
    phen = sample_phenotypes(model, n, args.seed)
    rest = anny_rest(model, phen)
    log(f"rest meshes of {n} phenotypes")
    R_A, h_A = rest["rest_bone_poses"][..., :3, :3], rest["rest_bone_heads"]
    G = tpose_rotations(labels, parents, h_A, R_A)
    v_t, heads_t = anny_pose(model, phen, R_A, h_A, G)
    faces = model.faces.long()
    stretch = edge_stretch(faces, rest["rest_vertices"][:100], v_t[:100])
    verts, joints = to_smpl_frame(v_t, joints_from_bones(labels, heads_t))
    del v_t
    log("re-posed to the T-pose, SMPL frame")

    ntr = args.n_train
    X, Xte, Jtr, Jte = verts[:ntr], verts[ntr:], joints[:ntr], joints[ntr:]
    mean, comps, evals = fit_pca(X, N_BETAS)
    shapedirs = comps.permute(1, 2, 0) * evals[:N_BETAS].sqrt()  # (V, 3, 16)
    log("PCA")

    w52 = aggregate_weights(model.dense_vertex_bone_weights, M)
    jreg, lams = fit_joint_regressor(X, Jtr, w52)
    log("joint regressor")

    if signed_volume(mean, faces) < 0:  # keep outward-facing (counter-clockwise) winding
        faces = faces[:, [0, 2, 1]]

    V = mean.shape[0]
    kintree = np.stack([np.array(SMPLH_PARENTS, dtype=np.int64), np.arange(52, dtype=np.int64)])
    kintree[0, 0] = ROOT_PARENT
    arrays = {
        "v_template": mean.numpy().astype(np.float32),
        "f": faces.numpy().astype(np.uint32),
        "J_regressor": jreg.numpy().astype(np.float32),
        "weights": w52.numpy().astype(np.float32),
        "posedirs": np.zeros((V, 3, N_POSEDIRS), dtype=np.float32),
        "shapedirs": shapedirs.numpy().astype(np.float32),
        "kintree_table": kintree,
        "model_name": np.array(MODEL_NAME),
        "joint_names": np.array(JOINT_NAMES),
    }

    # Quality, measured on the float32 arrays as stored.
    vt = torch.from_numpy(arrays["v_template"]).double()
    sd = torch.from_numpy(arrays["shapedirs"]).double()
    jr = torch.from_numpy(arrays["J_regressor"]).double()
    frac = torch.cumsum(evals, 0) / evals.sum()
    print("\nquality table")
    print("  PCA variance explained: " + ", ".join(f"K={k} {100 * float(frac[k - 1]):.2f} %" for k in (1, 2, 4, 6, 10, 16)))
    basis = sd.reshape(-1, N_BETAS)
    Xc = (Xte - vt).reshape(Xte.shape[0], -1)
    for k in (6, 10, 16):
        beta = torch.linalg.lstsq(basis[:, :k], Xc.T).solution
        err = (Xc - (basis[:, :k] @ beta).T).reshape(Xte.shape[0], -1, 3).norm(dim=-1) * 1000
        print(f"  held-out vertex reconstruction K={k}: mean {float(err.mean()):.3f} mm, max {float(err.max()):.2f} mm")
    beta16 = torch.linalg.lstsq(basis, Xc.T).solution.T  # (n_test, 16)
    print(f"  held-out betas (16): std per component {float(beta16.std(0).min()):.2f}..{float(beta16.std(0).max()):.2f}")
    jerr = (torch.einsum("jv,bvk->bjk", jr, Xte) - Jte).norm(dim=-1) * 1000
    worst = int(jerr.mean(0).argmax())
    print(f"  J_regressor on held-out meshes: mean {float(jerr.mean()):.3f} mm, max {float(jerr.max()):.3f} mm "
          f"(worst joint {JOINT_NAMES[worst]} mean {float(jerr.mean(0)[worst]):.3f} mm)")
    recon = vt + (sd @ beta16.T).permute(2, 0, 1)
    jerr2 = (torch.einsum("jv,bvk->bjk", jr, recon) - Jte).norm(dim=-1) * 1000
    print(f"  joints of the 16-beta fit of held-out bodies: mean {float(jerr2.mean()):.3f} mm, max {float(jerr2.max()):.3f} mm")
    print(f"  J_regressor: {int((jr != 0).sum(1).float().mean())} vertices/joint, |w| max {float(jr.abs().max()):.3f}, "
          f"sum|w| max {float(jr.abs().sum(1).max()):.2f}, ridge per joint {sorted(set(lams.values()))}")
    ev_phen = {k: v[ntr:ntr + 4] for k, v in phen.items()}
    ev_rest = {k: v[ntr:ntr + 4] for k, v in rest.items()}
    we = weight_aggregation_error(model, ev_phen, ev_rest, G[ntr:ntr + 4], torch.from_numpy(arrays["weights"]).double(),
                                  M, n_poses=32, sigma=0.35, seed=args.seed)
    for key, what in (("agg", "weight aggregation (52 joints vs Anny's 104 bones, both from the T-pose)"),
                      ("anny", "model vs Anny's own skinning from its A-pose (re-pose composed in)")):
        print(f"  {what}, {we['n_samples']} random poses (sigma 0.35 rad/joint): mean {we[key + '_mean']:.3f} mm, "
              f"p99 {we[key + '_p99']:.2f} mm, max {we[key + '_max']:.2f} mm; excluding the "
              f"{we['n_toe_vertices']} toe-weighted vertices: mean {we[key + '_mean_no_toes']:.4f} mm, "
              f"p99 {we[key + '_p99_no_toes']:.2f} mm, max {we[key + '_max_no_toes']:.3f} mm")
    print(f"  re-pose edge-length ratio (T/A): p1 {stretch['p1']:.3f}, p50 {stretch['p50']:.3f}, "
          f"p99 {stretch['p99']:.3f}, max {stretch['max']:.2f}")
    jm = torch.from_numpy(arrays["J_regressor"]).double() @ vt
    height = float(vt[:, 1].max() - vt[:, 1].min())
    print(f"  mean body: height {height:.3f} m, feet at y = {float(vt[:, 1].min()):.3f} m, pelvis joint "
          f"{[round(float(x), 4) for x in jm[0]]}, volume {signed_volume(vt, faces):.4f} m^3")
    heights = (verts[:, :, 1].max(1).values - verts[:, :, 1].min(1).values)
    print(f"  sampled heights: {float(heights.min()):.2f}..{float(heights.max()):.2f} m (mean {float(heights.mean()):.2f})")

    sha = write_npz(args.out, arrays)
    log(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB)")
    print(f"sha256 {sha}  {args.out.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
