"""Tests of the EM accuracy analysis (empose_core.evaluate.em_accuracy, ``empose em-accuracy``).

Synthetic streams: an optical trajectory, and an EM stream = optical + a constant offset + Gaussian
jitter, rotated by a constant rotation and a Gaussian angular jitter. With isotropic 3D Gaussian
jitter of sigma per axis, the error norm follows a Maxwell distribution:
mean 2 sigma sqrt(2/pi), std sigma sqrt(3 - 8/pi), median 1.5382 sigma, p95 2.7955 sigma."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from empose_core.cli.main import main
from empose_core.errors import DataFileError, InputError
from empose_core.evaluate.em_accuracy import (PoseStream, angular_disagreement, em_accuracy,
                                              positional_disagreement, quaternion_distance, read_pose_stream,
                                              write_pose_stream)
from empose_core.rotations import (axis_angle_to_matrix, axis_angle_to_quaternion, geodesic_angle,
                                   matrix_to_quaternion, quaternion_to_matrix)

DEG = math.pi / 180.0
MAXWELL = dict(mean=2 * math.sqrt(2 / math.pi), std=math.sqrt(3 - 8 / math.pi), median=1.5382, p95=2.7955)
T, S = 3000, 3
NAMES = ("back", "head", "left_lower_arm")
SIG_P, SIG_A = 0.002, 1.0  # 2 mm, 1 degree per axis


def _streams(seed=0, t_len=T, s=S):
    g = torch.Generator().manual_seed(seed)
    p_opt = torch.rand(t_len, s, 3, generator=g, dtype=torch.float64) * 2 - 1
    r_opt = quaternion_to_matrix(torch.randn(t_len, s, 4, generator=g, dtype=torch.float64))
    offset = torch.tensor([[0.01, -0.02, 0.005]], dtype=torch.float64).expand(s, 3) * torch.arange(1, s + 1)[:, None]
    c = axis_angle_to_matrix(torch.randn(s, 3, generator=g, dtype=torch.float64) * 0.3)  # constant rotation
    p_em = p_opt + offset + SIG_P * torch.randn(t_len, s, 3, generator=g, dtype=torch.float64)
    w = SIG_A * DEG * torch.randn(t_len, s, 3, generator=g, dtype=torch.float64)
    r_em = r_opt @ c @ axis_angle_to_matrix(w)
    return (PoseStream(p_em, r_em, torch.ones(t_len, s, dtype=torch.bool), NAMES[:s]),
            PoseStream(p_opt, r_opt, torch.ones(t_len, s, dtype=torch.bool), NAMES[:s]), offset, c)


def test_quaternion_distance():
    q0 = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    q90 = axis_angle_to_quaternion(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    assert float(quaternion_distance(q0, q90)) == pytest.approx(math.pi / 2, abs=1e-12)
    assert float(quaternion_distance(q0, -q90)) == pytest.approx(math.pi / 2, abs=1e-12)  # sign-invariant
    assert float(quaternion_distance(q90, q90)) == 0.0
    g = torch.Generator().manual_seed(1)
    r1 = quaternion_to_matrix(torch.randn(50, 4, generator=g, dtype=torch.float64))
    r2 = quaternion_to_matrix(torch.randn(50, 4, generator=g, dtype=torch.float64))
    d = quaternion_distance(matrix_to_quaternion(r1), matrix_to_quaternion(r2))
    assert torch.allclose(d, geodesic_angle(r1, r2), atol=1e-7)


def test_hand_computed_case():
    # one sensor, two frames: p_em - p_opt = (1, 0, 0) and (3, 0, 0) mm -> t = (2, 0, 0) mm, errors 1, 1 mm
    p_opt = torch.zeros(2, 1, 3, dtype=torch.float64)
    p_em = torch.tensor([[[0.001, 0, 0]], [[0.003, 0, 0]]], dtype=torch.float64)
    e, t = positional_disagreement(p_em, p_opt)
    assert torch.allclose(t, torch.tensor([[0.002, 0, 0]], dtype=torch.float64))
    assert torch.allclose(e, torch.full((2, 1), 0.001, dtype=torch.float64))
    # R_em = Rz(+10), Rz(-10) against R_opt = I: the constant rotation is I, errors 10 deg each
    r_opt = torch.eye(3, dtype=torch.float64).expand(2, 1, 3, 3)
    r_em = axis_angle_to_matrix(torch.tensor([[[0, 0, 10 * DEG]], [[0, 0, -10 * DEG]]], dtype=torch.float64))
    e, r = angular_disagreement(r_em, r_opt)
    assert torch.allclose(r, torch.eye(3, dtype=torch.float64)[None], atol=1e-12)
    assert torch.allclose(e, torch.full((2, 1), 10 * DEG, dtype=torch.float64), atol=1e-10)
    # a constant rotation only: zero error, R = C^T
    c = axis_angle_to_matrix(torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64))
    e, r = angular_disagreement(r_em @ c, r_em)
    assert float(e.abs().max()) < 1e-6 and torch.allclose(r[0], c.T, atol=1e-12)
    res = em_accuracy(PoseStream(p_em, r_em, torch.ones(2, 1, dtype=torch.bool), ("s",)),
                      PoseStream(p_opt, r_opt, torch.ones(2, 1, dtype=torch.bool), ("s",)))
    s = res.sensors[0]
    assert (s.position.mean, s.position.std, s.position.median) == pytest.approx((1.0, 0.0, 1.0))
    assert (s.angle.mean, s.angle.std, s.angle.p95) == pytest.approx((10.0, 0.0, 10.0))
    assert s.offset_m == pytest.approx((0.002, 0.0, 0.0)) and s.rotation_deg == pytest.approx(0.0, abs=1e-6)


def test_recovers_injected_jitter():
    em, opt, offset, c = _streams()
    res = em_accuracy(em, opt)
    assert torch.allclose(res.offsets, offset, atol=3 * SIG_P / math.sqrt(T) * 2)
    assert float(geodesic_angle(res.rotations, c.transpose(-1, -2)).max()) < 0.05 * DEG
    for s in res.sensors:
        assert s.frames == T
        for summary, sigma in ((s.position, SIG_P * 1000), (s.angle, SIG_A)):
            for key, factor in MAXWELL.items():
                assert getattr(summary, key) == pytest.approx(factor * sigma, rel=0.05), (s.name, key)
        assert s.rotation_deg == pytest.approx(float(geodesic_angle(c[NAMES.index(s.name)],
                                                                    torch.eye(3, dtype=torch.float64))) / DEG,
                                               abs=0.05)
    pos, ang = res.overall
    assert pos.n == T * S and pos.mean == pytest.approx(MAXWELL["mean"] * SIG_P * 1000, rel=0.03)
    assert ang.std == pytest.approx(MAXWELL["std"] * SIG_A, rel=0.05)


def test_validity_and_sensor_frame():
    em, opt, _, _ = _streams(seed=2, t_len=400)
    valid_em = em.valid.clone()
    valid_em[::4, 1] = False
    p = em.positions.clone()
    p[::4, 1] = 5.0  # garbage under invalid samples is ignored
    em2 = PoseStream(p, em.rotations, valid_em, em.names)
    res = em_accuracy(em2, opt)
    keep = valid_em[:, 1]
    ref = em_accuracy(PoseStream(em.positions[keep][:, 1:2], em.rotations[keep][:, 1:2],
                                 torch.ones(int(keep.sum()), 1, dtype=torch.bool), ("head",)),
                      PoseStream(opt.positions[keep][:, 1:2], opt.rotations[keep][:, 1:2],
                                 torch.ones(int(keep.sum()), 1, dtype=torch.bool), ("head",)))
    assert res.sensors[1].frames == 300
    assert res.sensors[1].position.mean == pytest.approx(ref.sensors[0].position.mean, rel=1e-12)
    assert res.sensors[1].angle.p95 == pytest.approx(ref.sensors[0].angle.p95, rel=1e-12)
    # a lever arm l in the optical body's frame: constant in 'sensor', not in 'world'
    lever = torch.tensor([0.05, 0.0, 0.02], dtype=torch.float64)
    p_em = opt.positions + (opt.rotations @ lever)
    em3 = PoseStream(p_em, opt.rotations, opt.valid, opt.names)
    world = em_accuracy(em3, opt)
    sensor = em_accuracy(em3, opt, position_frame="sensor")
    assert world.overall[0].mean > 10.0
    assert sensor.overall[0].max < 1e-9 and torch.allclose(sensor.offsets, lever.expand(S, 3), atol=1e-12)
    with pytest.raises(InputError, match="position_frame"):
        em_accuracy(em3, opt, position_frame="body")


def test_stream_errors():
    em, opt, _, _ = _streams(t_len=50)
    short = PoseStream(opt.positions[:40], opt.rotations[:40], opt.valid[:40], opt.names)
    with pytest.raises(InputError, match="length mismatch.*50 frames.*40"):
        em_accuracy(em, short)
    other = PoseStream(opt.positions, opt.rotations, opt.valid, ("back", "head", "right_lower_arm"))
    with pytest.raises(InputError, match="different sensors.*only in EM: \\['left_lower_arm'\\]"):
        em_accuracy(em, other)
    few = opt.valid.clone()
    few[1:, 0] = False
    with pytest.raises(InputError, match="too few frames.*'back' \\(1\\)"):
        em_accuracy(em, PoseStream(opt.positions, opt.rotations, few, opt.names))
    # same sensors in another order: reordered by name
    perm = [2, 0, 1]
    shuffled = PoseStream(opt.positions[:, perm], opt.rotations[:, perm], opt.valid[:, perm],
                          tuple(opt.names[i] for i in perm))
    a, b = em_accuracy(em, opt), em_accuracy(em, shuffled)
    assert [s.position.mean for s in a.sensors] == pytest.approx([s.position.mean for s in b.sensors], rel=1e-12)


# ------------------------------------------------------------------------------------------- files


def test_file_round_trips(tmp_path):
    em, opt, _, _ = _streams(seed=3, t_len=60)
    ref = em_accuracy(em, opt)
    for suffix in (".npz", ".csv"):
        fe = write_pose_stream(tmp_path / f"em{suffix}", em.positions, em.rotations, em.names)
        fo = write_pose_stream(tmp_path / f"opt{suffix}", opt.positions, opt.rotations, opt.names)
        a, b = read_pose_stream(fe), read_pose_stream(fo)
        assert a.names == NAMES and a.num_frames == 60 and a.path == fe
        got = em_accuracy(a, b)
        tol = 1e-9 if suffix == ".npz" else 1e-5
        for s, r in zip(got.sensors, ref.sensors):
            assert s.position.mean == pytest.approx(r.position.mean, abs=tol)
            assert s.angle.median == pytest.approx(r.angle.median, abs=1e-4)
    # the rotations key instead of quaternions, no names, an explicit valid mask
    valid = np.ones((60, 3), dtype=bool)
    valid[5, 2] = False
    pos = opt.positions.numpy().copy()
    pos[5, 2] = np.nan  # allowed under valid == False
    np.savez(tmp_path / "rot.npz", positions=pos, rotations=opt.rotations.numpy(), valid=valid)
    st = read_pose_stream(tmp_path / "rot.npz")
    assert st.names == ("0", "1", "2") and not bool(st.valid[5, 2]) and float(st.positions[5, 2].abs().sum()) == 0
    assert torch.allclose(st.rotations[st.valid], opt.rotations[st.valid], atol=1e-12)
    assert torch.equal(st.rotations[5, 2], torch.eye(3, dtype=torch.float64))  # invalid: identity


def _csv(path, rows, header="frame,sensor,x,y,z,qx,qy,qz,qw"):
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def test_file_errors(tmp_path):
    q = np.tile([0.0, 0.0, 0.0, 1.0], (4, 2, 1))
    p = np.zeros((4, 2, 3))
    cases = {
        "nokey.npz": dict(quaternions=q),
        "both.npz": dict(positions=p, quaternions=q, rotations=np.tile(np.eye(3), (4, 2, 1, 1))),
        "shape.npz": dict(positions=p, quaternions=q[:3]),
    }
    msgs = {"nokey.npz": "missing key 'positions'", "both.npz": "exactly one of", "shape.npz": "'quaternions' has shape"}
    for name, arrays in cases.items():
        np.savez(tmp_path / name, **arrays)
        with pytest.raises(DataFileError, match=msgs[name]):
            read_pose_stream(tmp_path / name)
    qn = q.copy()
    qn[2, 1] *= 1.1
    np.savez(tmp_path / "norm.npz", positions=p, quaternions=qn)
    with pytest.raises(DataFileError, match="norm.npz: 1 quaternions have a norm off 1.*frame 2, sensor 1, norm 1.1"):
        read_pose_stream(tmp_path / "norm.npz")
    pn = p.copy()
    pn[1, 0, 2] = np.nan
    np.savez(tmp_path / "nan.npz", positions=pn, quaternions=q)
    with pytest.raises(DataFileError, match="nan.npz: 1 valid samples of 'positions' contain NaN.*frame 1, sensor 0"):
        read_pose_stream(tmp_path / "nan.npz")
    rot = np.tile(np.eye(3), (4, 2, 1, 1))
    rot[0, 0, 0, 0] = 2.0
    np.savez(tmp_path / "rot.npz", positions=p, rotations=rot)
    with pytest.raises(DataFileError, match="not rotation matrices"):
        read_pose_stream(tmp_path / "rot.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DataFileError, match="not an .npz archive"):
        read_pose_stream(tmp_path / "junk.npz")
    with pytest.raises(DataFileError, match="no such pose-stream file"):
        read_pose_stream(tmp_path / "absent.npz")
    (tmp_path / "x.txt").write_text("1")
    with pytest.raises(DataFileError, match="unknown pose-stream format"):
        read_pose_stream(tmp_path / "x.txt")
    row = "0,a,0,0,0,0,0,0,1"
    with pytest.raises(DataFileError, match="lacks column.*'qw'"):
        read_pose_stream(_csv(tmp_path / "c1.csv", [row], header="frame,sensor,x,y,z,qx,qy,qz"))
    with pytest.raises(DataFileError, match="line 3: frame 0, sensor 'a' appears twice"):
        read_pose_stream(_csv(tmp_path / "c2.csv", [row, row]))
    with pytest.raises(DataFileError, match="line 2: x..qw must be numbers"):
        read_pose_stream(_csv(tmp_path / "c3.csv", ["0,a,0,zero,0,0,0,0,1"]))
    with pytest.raises(DataFileError, match="c4.csv: 1 quaternions"):
        read_pose_stream(_csv(tmp_path / "c4.csv", ["0,a,0,0,0,0,0,0,2"]))
    with pytest.raises(DataFileError, match="'positions' contain NaN"):
        read_pose_stream(_csv(tmp_path / "c5.csv", ["0,a,nan,0,0,0,0,0,1"]))
    # a missing (frame, sensor) row is an invalid sample
    st = read_pose_stream(_csv(tmp_path / "c6.csv", [row, "0,b,1,0,0,0,0,0,1", "3,a,0,0,0,0,0,0,1"]))
    assert st.names == ("a", "b") and st.frames.tolist() == [0, 3]
    assert st.valid.tolist() == [[True, True], [True, False]]


# --------------------------------------------------------------------------------------------- CLI


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli(tmp_path, capsys):
    em, opt, _, _ = _streams(seed=4, t_len=1500)
    fe = write_pose_stream(tmp_path / "em.npz", em.positions, em.rotations, em.names)
    fo = write_pose_stream(tmp_path / "opt.csv", opt.positions, opt.rotations, opt.names)
    png = tmp_path / "acc.png"
    rc, out, _ = _run(capsys, "em-accuracy", "--em", str(fe), "--optical", str(fo), "--plot", str(png))
    assert rc == 0 and "left_lower_arm" in out and "all" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rc, out, _ = _run(capsys, "em-accuracy", "--em", str(fe), "--optical", str(fo), "--json")
    assert rc == 0
    d = json.loads(out)
    assert [s["name"] for s in d["sensors"]] == list(NAMES) and d["position_frame"] == "world"
    s = d["sensors"][0]
    assert s["frames"] == 1500 and set(s["position_mm"]) >= {"mean", "std", "median", "p95"}
    assert s["position_mm"]["mean"] == pytest.approx(MAXWELL["mean"] * SIG_P * 1000, rel=0.08)
    assert s["angle_deg"]["p95"] == pytest.approx(MAXWELL["p95"] * SIG_A, rel=0.08)


def test_cli_errors(tmp_path, capsys):
    em, opt, _, _ = _streams(seed=5, t_len=30)
    fe = write_pose_stream(tmp_path / "em.npz", em.positions, em.rotations, em.names)
    fo = write_pose_stream(tmp_path / "opt.npz", opt.positions[:20], opt.rotations[:20], opt.names)
    fx = write_pose_stream(tmp_path / "other.npz", opt.positions, opt.rotations, ("a", "b", "c"))
    for other, words in ((fo, ("length mismatch", "em.npz", "opt.npz")), (fx, ("different sensors",)),
                         (tmp_path / "none.csv", ("none.csv", "no such"))):
        rc, _, err = _run(capsys, "em-accuracy", "--em", str(fe), "--optical", str(other))
        assert rc == 2
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("empose: error:"), err
        assert all(w in lines[0] for w in words), lines[0]
    rc, _, err = _run(capsys, "em-accuracy", "--em", str(fe), "--optical", str(fe), "--plot", "x.jpg")
    assert rc == 2 and "--plot x.jpg" in err
