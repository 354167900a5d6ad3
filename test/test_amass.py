"""AMASS sequence reading, tree walking, and resampling (SQUAD/SLERP rotations, cubic spline)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from empose_core.data.amass import (DEFAULT_DENYLIST, find_amass_files, iter_amass,
                                    read_amass_sequence)
from empose_core.data.resample import (cubic_spline, num_output_frames, resample_axis_angle,
                                       resample_quaternions, resample_translation, source_positions,
                                       time_grids)
from empose_core.errors import DataFileError, InputError
from empose_core.rotations import axis_angle_to_matrix, axis_angle_to_quaternion, geodesic_angle

AXIS = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
OMEGA = 2.5  # rad/s: the angle passes pi within the sequences below


def rotating(t: np.ndarray) -> np.ndarray:
    """(F, 3) axis-angle of a rotation at constant angular velocity about AXIS."""
    return (OMEGA * t)[:, None] * AXIS


def wobble(t: np.ndarray) -> np.ndarray:
    """(F, 3) a smooth, non-uniform rotation."""
    w = 2 * math.pi
    return np.stack([0.8 * np.sin(w * 0.7 * t), 0.3 * np.cos(w * 1.1 * t), 0.5 * np.sin(w * 0.4 * t)], -1)


def sine_trans(t: np.ndarray) -> np.ndarray:
    """(F, 3) metres: a sinusoidal translation plus a drift."""
    return np.stack([0.3 * np.sin(2 * math.pi * 0.5 * t), 0.9 + 0.05 * np.cos(2 * math.pi * 1.3 * t),
                     0.4 * t], -1)


def angle_deg(aa1: torch.Tensor, aa2: torch.Tensor) -> torch.Tensor:
    return torch.rad2deg(geodesic_angle(axis_angle_to_matrix(aa1), axis_angle_to_matrix(aa2)))


def amass_arrays(rng, f: int, fps: float, gender="male", pose_dim: int = 156,
                 rate_key: str = "mocap_framerate") -> dict:
    t = np.arange(f) / fps
    poses = rng.normal(scale=0.2, size=(f, pose_dim))
    poses[:, 0:3] = rotating(t)
    poses[:, 3:6] = wobble(t)
    return {"poses": poses, "trans": sine_trans(t), "betas": rng.normal(size=16),
            "gender": np.array(gender), rate_key: np.array(float(fps)),
            "dmpls": np.zeros((f, 8))}


def save(path: Path, arrays: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


# ------------------------------------------------------------------------------------ resampling


def test_frame_counts_and_grids():
    assert num_output_frames(240, 120, 60) == 120
    assert num_output_frames(241, 120, 60) == 121
    assert num_output_frames(250, 100, 60) == 150
    assert num_output_frames(251, 100, 60) == 151  # ceil(150.6)
    assert num_output_frames(77, 60, 60) == 77
    assert num_output_frames(10, 30, 60) == 20
    for f, fi in ((250, 100.0), (251, 100.0), (333, 120.0), (100, 59.94)):
        t_in, t_out = time_grids(f, fi, 60.0)
        assert t_in.shape == (f,) and t_in[1].item() == pytest.approx(1 / fi)
        assert t_out.shape[0] == len(np.arange(0, f / fi, 1 / 60.0))
        assert t_out[-1].item() < f / fi
    pos = source_positions(11, 30, 60)  # upsampling: the last output lies past the last frame
    assert pos[-1].item() == 10.0 and pos[-2].item() == 10.0 and pos[1].item() == 0.5
    with pytest.raises(InputError, match="fps_in must be a positive"):
        num_output_frames(10, 0, 60)


def test_spline_matches_scipy(rng):
    scipy_interp = pytest.importorskip("scipy.interpolate")
    for n in (2, 3, 4, 5, 9, 40):
        x = np.cumsum(rng.uniform(0.1, 1.0, n))
        y = rng.normal(size=(n, 2, 3))
        q = np.linspace(x[0] - 0.3, x[-1] + 0.3, 57)
        for bc in ("not-a-knot", "natural"):
            ref = scipy_interp.CubicSpline(x, y, bc_type=bc)(q)
            ours = cubic_spline(torch.tensor(x), torch.tensor(y), torch.tensor(q), bc=bc,
                                extrapolate=True)
            assert ours.shape == (57, 2, 3)
            np.testing.assert_allclose(ours.numpy(), ref, atol=1e-10, err_msg=f"n={n} {bc}")
            clamped = cubic_spline(torch.tensor(x), torch.tensor(y), torch.tensor(q), bc=bc)
            np.testing.assert_allclose(clamped[0].numpy(), y[0], atol=1e-12)
            np.testing.assert_allclose(clamped[-1].numpy(), y[-1], atol=1e-12)


def test_spline_reproduces_cubics():
    x = torch.tensor([0.0, 0.3, 1.0, 1.4, 2.5, 3.0], dtype=torch.float64)
    f = lambda v: 2 * v ** 3 - v ** 2 + 0.5 * v - 1  # noqa: E731 - not-a-knot is exact on cubics
    q = torch.linspace(0, 3, 31, dtype=torch.float64)
    torch.testing.assert_close(cubic_spline(x, f(x), q), f(q), atol=1e-12, rtol=0)
    with pytest.raises(InputError, match="strictly increasing"):
        cubic_spline(torch.tensor([0.0, 1.0, 1.0]), torch.zeros(3), q)


@pytest.mark.parametrize("method", ["squad", "slerp"])
def test_constant_angular_velocity(method):
    f, fi = 601, 120.0
    aa = torch.from_numpy(rotating(np.arange(f) / fi))[:, None].repeat(1, 4, 1)  # (F, J, 3)
    for fo in (60.0, 50.0, 100.0):
        out = resample_axis_angle(aa, fi, fo, method=method)
        t_out = np.minimum(np.arange(out.shape[0]) / fo, (f - 1) / fi)
        assert out.shape == (num_output_frames(f, fi, fo), 4, 3)
        err = angle_deg(out, torch.from_numpy(rotating(t_out))[:, None].expand_as(out))
        assert err.max().item() < 0.5  # constant angular velocity: SLERP and SQUAD are exact
        assert err.max().item() < 1e-6


def test_smooth_rotation_100_to_60():
    f, fi, fo = 500, 100.0, 60.0
    aa = torch.from_numpy(wobble(np.arange(f) / fi))
    ref = torch.from_numpy(wobble(np.arange(num_output_frames(f, fi, fo)) / fo))
    err_squad = angle_deg(resample_axis_angle(aa, fi, fo, "squad"), ref).max().item()
    err_slerp = angle_deg(resample_axis_angle(aa, fi, fo, "slerp"), ref).max().item()
    assert err_squad < 0.01 and err_slerp < 0.5
    assert err_squad < err_slerp  # SQUAD is the smoother (C1) interpolant


def test_quaternion_resampling_is_sign_invariant():
    t = np.arange(200) / 120.0
    q = axis_angle_to_quaternion(torch.from_numpy(rotating(t)))
    flipped = q * torch.where(torch.arange(200) % 3 == 0, -1.0, 1.0).double()[:, None]
    a = resample_quaternions(q, 120, 50)
    b = resample_quaternions(flipped, 120, 50)
    dots = (a * b).sum(-1).abs()
    assert torch.all(dots > 1 - 1e-12)


def test_translation_resampling_within_1mm():
    for f, fi in ((1200, 120.0), (1000, 100.0), (777, 250.0)):
        tr = torch.from_numpy(sine_trans(np.arange(f) / fi))
        out = resample_translation(tr, fi, 60.0)
        ref = sine_trans(np.arange(out.shape[0]) / 60.0)
        assert out.shape == (num_output_frames(f, fi, 60.0), 3)
        assert np.abs(out.numpy() - ref).max() < 1e-3
    # upsampling: samples past the last frame hold the last value (clamped)
    tr = torch.from_numpy(sine_trans(np.arange(30) / 30.0))
    out = resample_translation(tr, 30.0, 60.0)
    assert out.shape == (60, 3) and torch.equal(out[-1], tr[-1]) and torch.equal(out[-2], tr[-1])


def test_same_rate_is_identity(rng):
    aa = torch.from_numpy(rng.normal(size=(33, 52, 3)) * 2.0)  # norms beyond pi are kept
    tr = torch.from_numpy(rng.normal(size=(33, 3)))
    assert torch.equal(resample_axis_angle(aa, 60.0, 60.0), aa)
    assert torch.equal(resample_translation(tr, 60.0, 60.0), tr)
    # 120 -> 60 hits every second input frame exactly: a bit-exact subsampling
    assert torch.equal(resample_axis_angle(aa, 120.0, 60.0), aa[::2])


# ------------------------------------------------------------------------------------------ files


def test_read_sequence_120_to_60(tmp_path, rng):
    raw = amass_arrays(rng, f=241, fps=120.0, gender="female")
    raw["gender"] = np.array(b"female")  # bytes, as in some AMASS releases
    p = save(tmp_path / "01_01_poses.npz", raw)
    seq = read_amass_sequence(p)
    assert (seq.source_fps, seq.fps, seq.gender, seq.model_type) == (120.0, 60.0, "female", "smplh")
    assert seq.num_frames == 121 and seq.poses.shape == (121, 66) and seq.full_poses.shape == (121, 156)
    assert seq.trans.shape == (121, 3) and seq.poses.dtype == torch.float32
    assert seq.betas.shape == (10,) and seq.betas_full.shape == (16,)
    np.testing.assert_allclose(seq.betas_full.numpy(), raw["betas"], atol=1e-6)
    assert torch.equal(seq.full_poses[:, :66], seq.poses)
    t_out = np.arange(121) / 60.0
    assert angle_deg(seq.root_orient.double(), torch.from_numpy(rotating(t_out))).max() < 0.5
    assert angle_deg(seq.body_pose[:, :3].double(), torch.from_numpy(wobble(t_out))).max() < 0.5
    assert np.abs(seq.trans.numpy() - sine_trans(t_out)).max() < 1e-3
    assert seq.id == "01_01_poses.npz" and seq.path == p and seq.duration == pytest.approx(121 / 60)

    same = read_amass_sequence(p, target_fps=None)
    assert same.fps == 120.0 and same.num_frames == 241
    assert torch.equal(same.full_poses, torch.from_numpy(raw["poses"]).float())
    assert torch.equal(same.trans, torch.from_numpy(raw["trans"]).float())


def test_read_60_identity_and_100_count(tmp_path, rng):
    raw = amass_arrays(rng, f=90, fps=60.0)
    seq = read_amass_sequence(save(tmp_path / "a_poses.npz", raw))
    assert seq.num_frames == 90 and seq.gender == "male"
    assert torch.equal(seq.full_poses, torch.from_numpy(raw["poses"]).float())
    assert torch.equal(seq.trans, torch.from_numpy(raw["trans"]).float())
    seq = read_amass_sequence(save(tmp_path / "b_poses.npz", amass_arrays(rng, f=251, fps=100.0)))
    assert seq.num_frames == 151 and seq.fps == 60.0


def test_smplx_layout(tmp_path, rng):
    raw = amass_arrays(rng, f=40, fps=120.0, pose_dim=165, rate_key="mocap_frame_rate")
    seq = read_amass_sequence(save(tmp_path / "x_stageii.npz", raw))
    assert seq.model_type == "smplx" and seq.full_poses.shape == (20, 165) and seq.poses.shape == (20, 66)
    np.testing.assert_allclose(seq.poses[:, 3:66].numpy(), raw["poses"][::2, 3:66], atol=1e-6)


def test_read_errors(tmp_path, rng):
    raw = amass_arrays(rng, f=20, fps=120.0)
    cases = {
        "nopose_poses.npz": ({k: v for k, v in raw.items() if k != "poses"},
                             r"missing key\(s\) \['poses'\]"),
        "norate_poses.npz": ({k: v for k, v in raw.items() if k != "mocap_framerate"},
                             r"missing key\(s\) \['mocap_framerate \(or mocap_frame_rate\)'\]"),
        "wide_poses.npz": (dict(raw, poses=np.zeros((20, 72))),
                           r"key 'poses' has shape \(20, 72\), expected \(T, 156\) \(SMPL-H\) or "
                           r"\(T, 165\)"),
        "empty_poses.npz": (dict(raw, poses=np.zeros((0, 156)), trans=np.zeros((0, 3))),
                            "the sequence has zero frames"),
        "frames_poses.npz": (dict(raw, trans=np.zeros((19, 3))), "inconsistent frame counts"),
        "betas_poses.npz": (dict(raw, betas=np.zeros(8)), r"key 'betas' has shape \(8,\)"),
        "rate_poses.npz": (dict(raw, mocap_framerate=np.array(0.0)),
                           "key .mocap_framerate. must be one positive frame rate"),
    }
    nan = raw["poses"].copy()
    nan[3, 10] = np.nan
    cases["nan_poses.npz"] = (dict(raw, poses=nan), r"key 'poses' contains 1 NaN/inf values "
                                                    r"\(first at index \(3, 10\)\)")
    for name, (arrays, msg) in cases.items():
        with pytest.raises(DataFileError, match=name.replace(".", r"\.") + ": " + msg):
            read_amass_sequence(save(tmp_path / name, arrays))
    shape = save(tmp_path / "shape.npz", {"betas": raw["betas"], "gender": raw["gender"]})
    with pytest.raises(DataFileError, match=r"shape\.npz: is a per-subject shape file"):
        read_amass_sequence(shape)
    (tmp_path / "junk_poses.npz").write_text("junk")
    with pytest.raises(DataFileError, match=r"junk_poses\.npz: not an \.npz archive"):
        read_amass_sequence(tmp_path / "junk_poses.npz")
    with pytest.raises(InputError, match="target_fps"):
        read_amass_sequence(tmp_path / "x.npz", target_fps=-1)


def make_tree(root: Path, rng) -> None:
    save(root / "CMU" / "01" / "01_02_poses.npz", amass_arrays(rng, 24, 120.0, gender="male"))
    a = amass_arrays(rng, 30, 120.0)
    a["gender"] = np.array(b"female")
    save(root / "CMU" / "01" / "01_01_poses.npz", a)
    save(root / "CMU" / "01" / "shape.npz", {"betas": np.zeros(16), "gender": np.array("male")})
    save(root / "BMLmovi" / "Subject_1_F_MoSh" / "Subject_1_F_1_poses.npz",
         amass_arrays(rng, 50, 100.0, gender="female"))
    save(root / "BMLmovi" / "Subject_1_F_MoSh" / "female_shape.npz", {"betas": np.zeros(16)})
    save(root / "MPI_Limits" / "03099" / DEFAULT_DENYLIST[0], amass_arrays(rng, 10, 120.0))
    save(root / "KIT" / "3" / DEFAULT_DENYLIST[1], amass_arrays(rng, 10, 120.0))


def test_walk_tree(tmp_path, rng):
    make_tree(tmp_path, rng)
    rel = [f.relative_to(tmp_path).as_posix() for f in find_amass_files(tmp_path)]
    assert rel == ["BMLmovi/Subject_1_F_MoSh/Subject_1_F_1_poses.npz", "CMU/01/01_01_poses.npz",
                   "CMU/01/01_02_poses.npz"]
    assert [f.name for f in find_amass_files(tmp_path, datasets=["CMU"])] == \
        ["01_01_poses.npz", "01_02_poses.npz"]
    assert len(find_amass_files(tmp_path, denylist=())) == 5
    seqs = list(iter_amass(tmp_path))
    assert [s.id for s in seqs] == rel
    assert [s.gender for s in seqs] == ["female", "female", "male"]
    assert [s.source_fps for s in seqs] == [100.0, 120.0, 120.0]
    assert [s.num_frames for s in seqs] == [30, 15, 12]
    assert all(s.fps == 60.0 for s in seqs)
    with pytest.raises(DataFileError, match="no such AMASS sub-dataset"):
        find_amass_files(tmp_path, datasets=["HumanEva"])


def test_walk_errors(tmp_path, rng):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataFileError, match=r"no AMASS sequence files .* found under .*empty"):
        find_amass_files(tmp_path / "empty")
    with pytest.raises(DataFileError, match="does not exist"):
        find_amass_files(tmp_path / "missing")
    save(tmp_path / "d" / "A" / "a_poses.npz", amass_arrays(rng, 10, 60.0))
    (tmp_path / "d" / "A" / "b_poses.npz").write_bytes(b"broken")
    with pytest.raises(DataFileError, match=r"b_poses\.npz"):
        list(iter_amass(tmp_path / "d"))
    with pytest.warns(UserWarning, match=r"skipping AMASS file: .*b_poses\.npz"):
        seqs = list(iter_amass(tmp_path / "d", skip_errors=True))
    assert [s.id for s in seqs] == ["A/a_poses.npz"]
