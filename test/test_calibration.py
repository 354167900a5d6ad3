"""Tests of subject calibration (empose_core.evaluate.calibration, ``empose calibrate``).

Synthetic calibration data: random poses of the default body model, known offsets applied to the
GT site frames (p = p~ + R~ t, R = R~ r), optionally with per-frame noise."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from empose_core.bodymodel import default_body_model
from empose_core.cli.main import main
from empose_core.data.empose_format import EmposeSequence, write_sequence
from empose_core.errors import InputError
from empose_core.evaluate.calibration import (CalibrationResult, calibrate_offsets, calibrate_sequence,
                                              mad_inliers, parse_frame_range)
from empose_core.rotations import axis_angle_to_matrix, geodesic_angle
from empose_core.sensors.offsets import (SubjectOffsets, apply_offsets, random_subject_offsets,
                                         sample_translations)
from empose_core.sensors.virtual import VirtualSensors

sys.path.insert(0, str(Path(__file__).parent))

T = 400
DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def body():
    """GT motion and its site frames (float64): pose (T, 22, 3), betas (10,), trans (T, 3)."""
    bm = default_body_model(10, dtype=torch.float64)
    vs = VirtualSensors(bm, "12")
    g = torch.Generator().manual_seed(11)
    pose = 0.3 * torch.randn(T, 22, 3, generator=g, dtype=torch.float64)
    betas = torch.randn(10, generator=g, dtype=torch.float64).clamp(-2, 2)
    trans = 0.2 * torch.randn(T, 3, generator=g, dtype=torch.float64)
    with torch.no_grad():
        p_site, r_site = vs(pose, betas, trans)
    return dict(bm=bm, vs=vs, pose=pose, betas=betas, trans=trans, p_site=p_site, r_site=r_site)


@pytest.fixture(scope="module")
def offsets():
    return random_subject_offsets(5, "0402")


def _noisy(body, offsets, sigma_p=0.0, sigma_r_deg=0.0, seed=0):
    """Measurements from the site frames with the known offsets plus world-frame Gaussian noise:
    position N(0, sigma_p^2 I) (m), rotation exp(w) R with w ~ N(0, (sigma_r)^2 I)."""
    g = torch.Generator().manual_seed(seed)
    p, r = apply_offsets(body["p_site"], body["r_site"], offsets.means, offsets.r)
    p = p + sigma_p * torch.randn(p.shape, generator=g, dtype=torch.float64)
    w = sigma_r_deg * DEG * torch.randn(p.shape, generator=g, dtype=torch.float64)
    return p, axis_angle_to_matrix(w) @ r


def _calib(body, p, r, mask=None, **kw):
    vs = body["vs"]
    return calibrate_offsets(p, r, body["p_site"], body["r_site"], mask, names=vs.names,
                             vertex_ids=vs.sites.vertex_ids, subject="0402", **kw)


def _errors(res: CalibrationResult, offsets: SubjectOffsets):
    dt = (res.offsets.means - offsets.means).norm(dim=-1)  # m
    dr = geodesic_angle(res.offsets.r, offsets.r)  # rad
    return dt, dr


# ------------------------------------------------------------------------------------------ library


def test_exact_offsets_recovered(body, offsets):
    p, r = _noisy(body, offsets)
    res = _calib(body, p, r)
    dt, dr = _errors(res, offsets)
    assert float(dt.max()) < 1e-9 and float(dr.max()) < 1e-7
    assert float(res.offsets.covs.abs().max()) < 1e-15
    assert res.offsets.vertex_ids.tolist() == list(body["vs"].sites.vertex_ids)
    s = res.sensors[0]
    assert s.frames_valid == s.frames_used == T
    assert s.offset_mm == pytest.approx(1000 * float(offsets.means[0].norm()), abs=1e-6)
    assert s.offset_deg == pytest.approx(float(geodesic_angle(offsets.r[0], torch.eye(3, dtype=torch.float64)))
                                         / DEG, abs=1e-5)
    assert s.pos_std_mm < 1e-6 and s.rot_max_deg < 1e-5


def test_noisy_offsets_recovered_and_spread_reported(body, offsets):
    sp, sr = 0.003, 1.5  # 3 mm per axis, 1.5 deg per axis
    p, r = _noisy(body, offsets, sp, sr, seed=1)
    res = _calib(body, p, r)
    dt, dr = _errors(res, offsets)
    assert float(dt.max()) < 1e-3, dt
    assert float(dr.max()) < 0.5 * DEG, dr / DEG
    # world-frame isotropic noise is isotropic in the site frame too: cov = sp^2 I
    eye = torch.eye(3, dtype=torch.float64)
    rel = (res.offsets.covs - sp ** 2 * eye).abs().amax(dim=(-1, -2)) / sp ** 2
    assert float(rel.max()) < 0.3, rel
    for s in res.sensors:
        assert s.pos_std_mm == pytest.approx(math.sqrt(3) * sp * 1000, rel=0.1)
        assert all(v == pytest.approx(sp * 1000, rel=0.2) for v in s.pos_axis_std_mm)
        # angle of exp(w) with w ~ N(0, sr^2 I): RMS = sqrt(3) sr
        assert s.rot_rms_deg == pytest.approx(math.sqrt(3) * sr, rel=0.1)
        assert s.rot_max_deg >= s.rot_p95_deg >= 0.5 * s.rot_rms_deg


def test_fitted_covariance_matches_injected_offset_distribution(body, offsets):
    """Per-frame offset draws t(t) ~ N(mean, cov) (the augmentation model): the fit returns cov."""
    g = torch.Generator().manual_seed(2)
    t = sample_translations(offsets, g, per="frame", shape=(T,))  # (T, 12, 3)
    p, r = apply_offsets(body["p_site"], body["r_site"], t, offsets.r)
    res = _calib(body, p, r)
    dt, dr = _errors(res, offsets)
    assert float(dt.max()) < 1e-3 and float(dr.max()) < 1e-7
    rel = torch.linalg.matrix_norm(res.offsets.covs - offsets.covs) / torch.linalg.matrix_norm(offsets.covs)
    assert float(rel.max()) < 0.25, rel
    # the same per-frame maths as the sample: covariance of the drawn t (ddof 0)
    d = t - t.mean(0)
    emp = torch.einsum("tsi,tsj->sij", d, d) / T
    assert torch.allclose(res.offsets.covs, emp, atol=1e-12)


def test_masked_frames_are_ignored(body, offsets):
    p, r = _noisy(body, offsets, 0.002, 1.0, seed=3)
    mask = torch.ones(T, 12, dtype=torch.bool)
    mask[::3, 4] = False
    mask[:50, 7] = False
    p_bad, r_bad = p.clone(), r.clone()
    p_bad[~mask] = float("nan")
    r_bad[~mask] = 5.0
    res = _calib(body, p_bad, r_bad, mask)
    keep = mask[:, 4]
    sub = calibrate_offsets(p[keep, 4:5], r[keep, 4:5], body["p_site"][keep, 4:5], body["r_site"][keep, 4:5],
                            names=("right_shoulder",), vertex_ids=[0])
    assert torch.allclose(res.offsets.means[4], sub.offsets.means[0], atol=1e-12)
    assert torch.allclose(res.offsets.covs[4], sub.offsets.covs[0], atol=1e-15)
    assert torch.allclose(res.offsets.r[4], sub.offsets.r[0], atol=1e-12)
    assert res.sensors[4].frames_valid == int(keep.sum()) and res.sensors[7].frames_valid == T - 50
    assert bool(torch.isfinite(res.offsets.means).all())


def test_mad_rejection_removes_gross_outliers(body, offsets):
    p, r = _noisy(body, offsets, 0.002, 1.0, seed=4)
    g = torch.Generator().manual_seed(5)
    bad = torch.rand(T, 12, generator=g) < 0.05
    jump = torch.zeros(T, 12, 3, dtype=torch.float64)
    jump[..., 0] = 0.08  # 8 cm field-distortion jumps
    p = torch.where(bad[..., None], p + jump, p)
    rot = axis_angle_to_matrix(torch.tensor([0.0, 0.0, 25 * DEG], dtype=torch.float64)).expand(T, 12, 3, 3)
    r = torch.where(bad[..., None, None], rot @ r, r)
    plain = _calib(body, p, r)
    dt, dr = _errors(plain, offsets)
    assert float(dt.max()) > 2e-3  # the outliers bias the plain mean
    robust = _calib(body, p, r, outlier_mad=3.5)
    dt, dr = _errors(robust, offsets)
    assert float(dt.max()) < 1e-3 and float(dr.max()) < 0.5 * DEG
    assert not bool((robust.used & bad).any())  # every outlier rejected
    assert float((~robust.used & ~bad).sum()) < 0.02 * T * 12  # few inliers lost
    for i, s in enumerate(robust.sensors):
        assert s.frames_used == int(robust.used[:, i].sum()) <= s.frames_valid - int(bad[:, i].sum())


def test_mad_inliers_hand_case():
    t = torch.zeros(10, 1, 3, dtype=torch.float64)
    t[:, 0, 0] = torch.tensor([0.0, 1, 2, 1, 0, 1, 2, 1, 0, 50]) * 1e-3
    r = torch.eye(3, dtype=torch.float64).expand(10, 1, 3, 3).clone()
    r[3, 0] = axis_angle_to_matrix(torch.tensor([0.5, 0.0, 0.0], dtype=torch.float64))
    keep = mad_inliers(t, r, torch.ones(10, 1, dtype=torch.bool), 3.5)
    # position: median |t - 1mm| = 1 mm, MAD 0 -> floored: only the 50 mm frame is out;
    # rotation: median angle 0, MAD 0 -> floored: only the 0.5 rad frame is out
    assert keep[:, 0].tolist() == [True, True, True, False, True, True, True, True, True, False]
    with pytest.raises(InputError, match="outlier_mad"):
        mad_inliers(t, r, torch.ones(10, 1, dtype=torch.bool), -1.0)


def test_errors(body, offsets):
    p, r = _noisy(body, offsets)
    mask = torch.ones(T, 12, dtype=torch.bool)
    mask[10:, 2] = False
    with pytest.raises(InputError, match="too few valid frames for sensor.*'right_lower_arm' \\(10\\)"):
        _calib(body, p, r, mask)
    p_nan = p.clone()
    p_nan[7, 3, 1] = float("nan")
    with pytest.raises(InputError, match="p_meas: 1 valid readings contain NaN.*frame 7.*right_upper_arm"):
        _calib(body, p_nan, r)
    with pytest.raises(InputError, match="does not match"):  # another body / wrong trans
        calibrate_offsets(p + torch.tensor([0.0, 0.3, 0.0], dtype=torch.float64), r, body["p_site"],
                          body["r_site"], names=body["vs"].names)
    with pytest.raises(InputError, match="r_meas: has shape"):
        _calib(body, p, r[..., :2])
    with pytest.raises(InputError, match="min_frames"):
        _calib(body, p, r, min_frames=1)


def test_parse_frame_range():
    assert parse_frame_range(None, 100) == (0, 100)
    assert parse_frame_range("10:20", 100) == (10, 20)
    assert parse_frame_range("5:", 100) == (5, 100)
    assert parse_frame_range(":-5", 100) == (0, 95)
    assert parse_frame_range("90:200", 100) == (90, 100)
    for bad in ("20:10", "a:b", "5", "1:2:3", "100:"):
        with pytest.raises(InputError, match="--frames"):
            parse_frame_range(bad, 100)


# ------------------------------------------------------------------------------- sequence and CLI


def _sequence(body, offsets, subject="0402", n=150, sigma_p=0.002, sigma_r=1.0, mask=None, nan_at=None):
    p, r = _noisy(body, offsets, sigma_p, sigma_r, seed=7)
    p, r = p[:n].float().clone(), r[:n].float().clone()
    m = torch.ones(n, 12, dtype=torch.bool) if mask is None else mask
    if nan_at is not None:
        p[nan_at] = float("nan")
    return EmposeSequence(
        id=f"{subject}_calibration_M", subject=subject, action="calibration", sensor_pos=p, sensor_oris=r,
        sensor_masks=m, smpl_poses=body["pose"][:n].reshape(n, 66).float(), smpl_shape=body["betas"].float(),
        smpl_trans=body["trans"][:n].float(), offset_means=offsets.means.float(), offset_covs=offsets.covs.float(),
        offset_r=offsets.r.float(), fps=30.0)


@pytest.fixture(scope="module")
def seq_file(tmp_path_factory, body, offsets):
    d = tmp_path_factory.mktemp("calib")
    return write_sequence(d / "0402_calibration_M_clean.npz", _sequence(body, offsets))


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line_error(rc, err, *words):
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("empose: error:"), err
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_calibrate_sequence_library(seq_file, body, offsets):
    from empose_core.data.empose_format import read_sequence

    seq = read_sequence(seq_file)
    res = calibrate_sequence(seq, body["bm"], frames=(0, 120))
    dt, dr = _errors(res, offsets)
    assert float(dt.max()) < 1e-3 and float(dr.max()) < 0.5 * DEG
    assert res.frames == (0, 120) and res.subject == "0402" and res.sensors[0].frames_valid == 120
    assert res.sensors[0].stored_dpos_mm == pytest.approx(1000 * float(dt[0]), abs=1e-3)
    json.dumps(res.to_dict())
    with pytest.raises(InputError, match="subject '0402', not '0526'"):
        calibrate_sequence(seq, body["bm"], subject="0526")


def test_cli_calibrate_writes_offsets_file(seq_file, offsets, tmp_path, capsys):
    out = tmp_path / "0402_offsets.npz"
    png = tmp_path / "calib.png"
    rc, stdout, _ = _run(capsys, "calibrate", "--sequence", str(seq_file), "--out", str(out), "--plot", str(png))
    assert rc == 0, stdout
    assert "right_lower_arm" in stdout and f"wrote {out}" in stdout
    got = SubjectOffsets.from_npz(out)  # what training and the live system read
    assert got.subject == "0402"
    assert float((got.means - offsets.means).norm(dim=-1).max()) < 1e-3
    assert float(geodesic_angle(got.r, offsets.r).max()) < 0.5 * DEG
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # existing file: refused without --overwrite
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(seq_file), "--out", str(out))
    _one_line_error(rc, err, "exists", "--overwrite")
    rc, stdout, _ = _run(capsys, "calibrate", "--sequence", str(seq_file), "--out", str(out), "--overwrite",
                         "--json", "--frames", "0:100", "--reject-outliers", "3.5")
    assert rc == 0
    d = json.loads(stdout)
    assert d["subject"] == "0402" and d["frames"] == [0, 100] and d["outlier_mad"] == 3.5
    assert len(d["sensors"]) == 12 and d["out"] == str(out)
    s0 = d["sensors"][0]
    assert s0["name"] == "back" and s0["frames_valid"] == 100 and np.asarray(s0["cov_m2"]).shape == (3, 3)
    assert 0.5 * math.sqrt(3) * 2.0 < s0["pos_std_mm"] < 1.5 * math.sqrt(3) * 2.0  # injected 2 mm per axis
    assert np.allclose(SubjectOffsets.from_npz(out).means[0].numpy(), s0["mean_m"])


def test_cli_subject_checks(seq_file, tmp_path, capsys):
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(seq_file), "--out", str(tmp_path / "0526_offsets.npz"))
    _one_line_error(rc, err, "'0526'", "'0402'", "--force")
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(seq_file), "--out", str(tmp_path / "0526_offsets.npz"),
                      "--subject", "0526")
    _one_line_error(rc, err, "--subject 0526", "'0402'", "--force")
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(seq_file), "--out", str(tmp_path / "offsets.npz"))
    _one_line_error(rc, err, "<subject>_offsets.npz")
    assert not any(tmp_path.iterdir())
    out = tmp_path / "0526_offsets.npz"
    rc, _, _ = _run(capsys, "calibrate", "--sequence", str(seq_file), "--out", str(out), "--subject", "0526",
                    "--force")
    assert rc == 0 and SubjectOffsets.from_npz(out).subject == "0526"


def test_cli_data_errors(body, offsets, tmp_path, capsys):
    mask = torch.ones(150, 12, dtype=torch.bool)
    mask[20:, 9] = False
    few = write_sequence(tmp_path / "0402_few_M_clean.npz", _sequence(body, offsets, mask=mask))
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(few), "--out", str(tmp_path / "0402_offsets.npz"))
    _one_line_error(rc, err, "too few valid frames", "'left_shoulder' (20)")
    nan = write_sequence(tmp_path / "0402_nan_M_clean.npz", _sequence(body, offsets, nan_at=(3, 5)))
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(nan), "--out", str(tmp_path / "0402_offsets.npz"))
    _one_line_error(rc, err, "NaN", "--nan-readings mask")
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(nan), "--out", str(tmp_path / "0402_offsets.npz"),
                      "--nan-readings", "mask")
    assert rc == 0 and "empose: warning:" in err and "treated as missing" in err
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(tmp_path / "missing_clean.npz"),
                      "--out", str(tmp_path / "missing_offsets.npz"))
    _one_line_error(rc, err, "missing_clean.npz")
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(few), "--out", str(tmp_path / "x" / "0402_offsets.npz"),
                      "--frames", "50:10")
    _one_line_error(rc, err, "--frames '50:10'")


def test_cli_body_model_mismatch(body, offsets, tmp_path, capsys):
    from synthetic_models import write_smplh_npz

    seq = _sequence(body, offsets)
    moved = EmposeSequence(**{**seq.__dict__, "smpl_trans": seq.smpl_trans + torch.tensor([0.0, 0.0, 0.4])})
    f = write_sequence(tmp_path / "0402_calibration_M_clean.npz", moved)
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(f), "--out", str(tmp_path / "0402_offsets.npz"))
    _one_line_error(rc, err, "does not match", "body model")
    m8 = write_smplh_npz(tmp_path / "model8.npz", num_betas=8)
    rc, _, err = _run(capsys, "calibrate", "--sequence", str(f), "--out", str(tmp_path / "0402_offsets.npz"),
                      "--body-model", str(m8))
    _one_line_error(rc, err, "--body-model", "8")
    assert not (tmp_path / "0402_offsets.npz").exists()


def test_estimate_subject_offsets_ignores_nan_under_false_mask(body, offsets):
    """Regression: 0 * NaN leaked masked-out NaN readings into the means (fixed in sensors/offsets.py)."""
    from empose_core.sensors.offsets import estimate_subject_offsets

    p, r = _noisy(body, offsets, 0.002, 1.0, seed=9)
    mask = torch.ones(T, 12, dtype=torch.bool)
    mask[0, 0] = False
    p_nan, r_nan = p.clone(), r.clone()
    p_nan[0, 0] = float("nan")
    r_nan[0, 0] = float("nan")
    got = estimate_subject_offsets(p_nan, r_nan, body["p_site"], body["r_site"], mask)
    want = estimate_subject_offsets(p[1:], r[1:], body["p_site"][1:], body["r_site"][1:])
    assert torch.allclose(got.means[0], want.means[0], atol=1e-12)
    assert torch.allclose(got.covs[0], want.covs[0], atol=1e-15)
    assert torch.allclose(got.r[0], want.r[0], atol=1e-12)
