"""EM-POSE *_clean.npz / *_offsets.npz reading and writing, and the dataset folder listing."""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from empose_core.data.empose_format import (CANONICAL_ACTIONS, EmposeDataset, EmposeSequence,
                                            canonical_action, parse_sequence_name, read_offsets,
                                            read_sequence, write_offsets, write_sequence)
from empose_core.errors import DataFileError, InputError
from empose_core.rotations import axis_angle_to_matrix
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.sensors.offsets import SubjectOffsets, random_subject_offsets
from empose_core.sensors.sets import SENSOR_SET_12

REAL_KEYS = {"id", "sensor_pos", "sensor_oris", "sensor_masks", "smpl_poses", "smpl_shape",
             "smpl_trans", "offset_means", "offset_covs", "offset_r"}

# The 36 sequence ids of subjects 1-4 as listed in the reference README (reference-spec 7.3).
REAL_IDS = """0402_arms_M 0402_arms_fast_M 0402_calibration_M 0402_head_and_shoulders_M
0402_jumping_jacks_M 0402_lower_body_M 0402_lunges_flooring_M 0402_sitting_M 0402_walking_M
0526_arm_M 0526_arms_fast_M 0526_calibration_M 0526_head_and_shoulders_M 0526_jumping_jacks_M
0526_lower_body_M 0526_lunges_flooring_M 0526_sitting_M 0526_walking_M 0612_arm_M
0612_calibration_M 0612_fast_arms_M 0612_head_and_shoulders_M 0612_jumping_jacks_M
0612_lower_body_M 0612_lunges_flooring_M 0612_sitting_M 0612_walking_M 0714_arms_M
0714_calibration_M 0714_fast_arm_motions_M 0714_head_and_shoulders_M 0714_jumping_jacks_M
0714_lower_body_M 0714_lunges_M 0714_sitting_M 0714_walking_M""".split()


def real_arrays(rng, f: int = 20, ident: str = "0402_arms_M") -> dict[str, np.ndarray]:
    """Raw arrays in the layout of the released files (float64, flattened sensor arrays)."""
    rots = axis_angle_to_matrix(torch.as_tensor(rng.normal(size=(f, 12, 3)))).numpy()
    masks = np.ones((f, 12), dtype=bool)
    if f >= 8:
        masks[3, 4] = masks[7, 0] = masks[7, 11] = False
    a = rng.normal(size=(12, 3, 3))
    return {
        "id": np.array(ident),
        "sensor_pos": rng.normal(size=(f, 36)),
        "sensor_oris": rots.reshape(f, 108),
        "sensor_masks": masks,
        "smpl_poses": rng.normal(scale=0.3, size=(f, 66)),
        "smpl_shape": rng.normal(size=10),
        "smpl_trans": rng.normal(size=(f, 3)),
        "offset_means": rng.normal(scale=0.02, size=(12, 3)),
        "offset_covs": 1e-5 * (a @ a.transpose(0, 2, 1)),
        "offset_r": axis_angle_to_matrix(torch.as_tensor(rng.normal(scale=0.2, size=(12, 3)))).numpy(),
    }


def save(path: Path, arrays: dict) -> Path:
    with open(path, "wb") as fh:  # np.savez with a file object: no '.npz' appended
        np.savez(fh, **arrays)
    return path


def test_read_real_layout(tmp_path, rng):
    raw = real_arrays(rng, f=20)
    p = save(tmp_path / "0402_arms_M_clean.npz", raw)
    seq = read_sequence(p)
    assert (seq.id, seq.subject, seq.action, seq.canonical_action) == \
        ("0402_arms_M", "0402", "arms", "arms")
    assert seq.fps is None and seq.path == p and seq.num_frames == 20
    assert seq.sensor_pos.shape == (20, 12, 3) and seq.sensor_pos.dtype == torch.float32
    assert seq.sensor_oris.shape == (20, 12, 3, 3)
    assert seq.sensor_masks.dtype == torch.bool
    # sensor-major flattening: sensor s occupies columns 3s..3s+2 and 9s..9s+8 (row-major 3x3)
    assert seq.sensor_pos[5, 7, 2].item() == pytest.approx(raw["sensor_pos"][5, 7 * 3 + 2], abs=1e-6)
    assert seq.sensor_oris[2, 5, 1, 2].item() == pytest.approx(raw["sensor_oris"][2, 5 * 9 + 1 * 3 + 2],
                                                                abs=1e-6)
    np.testing.assert_allclose(seq.smpl_poses.numpy(), raw["smpl_poses"], atol=1e-6)
    np.testing.assert_allclose(seq.smpl_shape.numpy(), raw["smpl_shape"], atol=1e-6)
    np.testing.assert_allclose(seq.offset_r.numpy(), raw["offset_r"], atol=1e-6)
    assert torch.equal(seq.sensor_masks, torch.from_numpy(raw["sensor_masks"]))
    assert seq.num_nan_readings == 0
    assert int(seq.all_valid.sum()) == 18  # frames 3 and 7 have a missing sensor

    m = seq.measurements()
    assert isinstance(m, SensorMeasurements)
    assert m.names == tuple(SENSOR_SET_12.names) and m.num_frames == 20 and m.num_sensors == 12
    assert torch.all(m.positions[3, 4] == 0) and torch.all(m.rotations[7, 11] == 0)
    assert torch.equal(m.positions[0], seq.sensor_pos[0])
    # the stored rotations are proper rotations (columns = sensor axes)
    r = m.rotations[0]
    torch.testing.assert_close(r @ r.transpose(-1, -2), torch.eye(3).expand(12, 3, 3), atol=1e-5, rtol=0)

    off = seq.offsets()
    assert isinstance(off, SubjectOffsets) and off.subject == "0402"
    assert off.vertex_ids.tolist() == [3027, 3748, 5430, 5178, 5006, 4447, 4559, 1961, 1391, 1535,
                                       959, 1072]
    torch.testing.assert_close(off.means, torch.from_numpy(raw["offset_means"]), atol=1e-7, rtol=0)


def test_other_reshapeable_layouts(tmp_path, rng):
    raw = real_arrays(rng, f=6)
    raw2 = dict(raw, sensor_pos=raw["sensor_pos"].reshape(6, 12, 3),
                sensor_oris=raw["sensor_oris"].reshape(6, 12, 9))
    a = read_sequence(save(tmp_path / "a_clean.npz", raw))
    b = read_sequence(save(tmp_path / "b_clean.npz", raw2))
    assert torch.equal(a.sensor_pos, b.sensor_pos) and torch.equal(a.sensor_oris, b.sensor_oris)


def test_round_trip_exact(tmp_path, rng):
    raw = real_arrays(rng, f=15, ident="0714_fast_arm_motions_M")
    raw["sensor_pos"][3, 12:15] = 7.0  # a finite value under a False mask is kept as is
    seq = read_sequence(save(tmp_path / "0714_fast_arm_motions_M_clean.npz", raw))
    seq.fps = 30.0
    out = write_sequence(tmp_path / "out" / "0714_fast_arm_motions_M_clean.npz", seq)
    with np.load(out, allow_pickle=False) as z:
        assert set(z.files) == REAL_KEYS | {"fps"}
        assert z["sensor_pos"].shape == (15, 36) and z["sensor_oris"].shape == (15, 108)
        assert z["sensor_masks"].dtype == bool and z["id"].shape == () and z["id"].dtype.kind == "U"
        assert str(z["id"]) == "0714_fast_arm_motions_M" and float(z["fps"]) == 30.0
    back = read_sequence(out)
    for k in ("sensor_pos", "sensor_oris", "sensor_masks", "smpl_poses", "smpl_shape", "smpl_trans",
              "offset_means", "offset_covs", "offset_r"):
        assert torch.equal(getattr(back, k), getattr(seq, k)), k
    assert (back.id, back.subject, back.action, back.fps) == \
        ("0714_fast_arm_motions_M", "0714", "fast_arm_motions", 30.0)
    assert back.canonical_action == "arms_fast"
    assert back.sensor_pos[3, 4, 0].item() == 7.0

    # without fps the writer emits exactly the real keys
    seq.fps = None
    out2 = write_sequence(tmp_path / "x_clean.npz", seq)
    with np.load(out2) as z:
        assert set(z.files) == REAL_KEYS
    assert read_sequence(out2).fps is None


def test_write_in_memory_sequence(tmp_path):
    f = 4
    seq = EmposeSequence(
        id="0999_walking_M", subject="0999", action="walking",
        sensor_pos=torch.arange(f * 36, dtype=torch.float32).reshape(f, 12, 3),
        sensor_oris=torch.eye(3).expand(f, 12, 3, 3).clone(),
        sensor_masks=torch.ones(f, 12, dtype=torch.bool), smpl_poses=torch.zeros(f, 66),
        smpl_shape=torch.ones(10), smpl_trans=torch.zeros(f, 3), offset_means=torch.zeros(12, 3),
        offset_covs=torch.zeros(12, 3, 3), offset_r=torch.eye(3).expand(12, 3, 3).clone(), fps=60.0)
    p = write_sequence(tmp_path / "0999_walking_M_clean.npz", seq)
    with np.load(p) as z:
        assert z["sensor_pos"][1, 3] == 39.0  # frame 1, sensor 1, x -> column 3
    assert read_sequence(p).fps == 60.0
    with pytest.raises(InputError, match="smpl_poses has shape"):
        EmposeSequence(**{**seq.__dict__, "smpl_poses": torch.zeros(f, 72)})


def test_errors_name_file_and_problem(tmp_path, rng):
    raw = real_arrays(rng, f=10)
    good = save(tmp_path / "good_clean.npz", raw)

    trunc = tmp_path / "trunc_clean.npz"
    trunc.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(DataFileError, match=r"trunc_clean\.npz.*(truncated|not an \.npz)"):
        read_sequence(trunc)

    text = tmp_path / "text_clean.npz"
    text.write_text("hello")
    with pytest.raises(DataFileError, match=r"text_clean\.npz: not an \.npz archive"):
        read_sequence(text)

    with pytest.raises(DataFileError, match=r"nothere_clean\.npz: no such"):
        read_sequence(tmp_path / "nothere_clean.npz")

    p = save(tmp_path / "nokey_clean.npz", {k: v for k, v in raw.items() if k != "smpl_trans"})
    with pytest.raises(DataFileError, match=r"nokey_clean\.npz: missing key\(s\) \['smpl_trans'\]"):
        read_sequence(p)

    p = save(tmp_path / "wide_clean.npz", dict(raw, smpl_poses=np.zeros((10, 72))))
    with pytest.raises(DataFileError, match=r"wide_clean\.npz: key 'smpl_poses' has shape \(10, 72\), "
                                            r"expected \(F, 66\)"):
        read_sequence(p)

    p = save(tmp_path / "pos_clean.npz", dict(raw, sensor_pos=np.zeros((10, 33))))
    with pytest.raises(DataFileError, match=r"pos_clean\.npz: key 'sensor_pos' has shape \(10, 33\)"):
        read_sequence(p)

    p = save(tmp_path / "frames_clean.npz", dict(raw, smpl_trans=np.zeros((9, 3))))
    with pytest.raises(DataFileError, match=r"frames_clean\.npz: inconsistent frame counts.*"
                                            r"smpl_trans 9"):
        read_sequence(p)

    trans = raw["smpl_trans"].copy()
    trans[4, 1] = np.nan
    p = save(tmp_path / "nan_clean.npz", dict(raw, smpl_trans=trans))
    with pytest.raises(DataFileError, match=r"nan_clean\.npz: ground truth 'smpl_trans' contains 1 "
                                            r"NaN/inf values \(first at index \(4, 1\)\)"):
        read_sequence(p)

    p = save(tmp_path / "mask_clean.npz", dict(raw, sensor_masks=np.full((10, 12), 2)))
    with pytest.raises(DataFileError, match=r"mask_clean\.npz: key 'sensor_masks' must be boolean"):
        read_sequence(p)


def test_corrupt_member_is_reported(tmp_path, rng):
    raw = real_arrays(rng, f=200)
    p = tmp_path / "corrupt_clean.npz"
    with open(p, "wb") as fh:
        np.savez_compressed(fh, **raw)
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(64)  # zip directory intact, one member's compressed data damaged
    p.write_bytes(bytes(data))
    with pytest.raises(DataFileError, match=r"corrupt_clean\.npz: key '\w+' cannot be read"):
        read_sequence(p)


def test_nan_sensor_readings(tmp_path, rng):
    raw = real_arrays(rng, f=10)
    pos = raw["sensor_pos"].copy()
    oris = raw["sensor_oris"].copy()
    pos[3, 4 * 3] = np.nan      # under a False mask: allowed, zero-filled, not counted
    pos[5, 2 * 3 + 1] = np.nan  # under a True mask
    oris[6, 9 * 9 + 4] = np.inf  # under a True mask
    p = save(tmp_path / "0402_walking_M_clean.npz", dict(raw, sensor_pos=pos, sensor_oris=oris))
    with pytest.warns(UserWarning, match="2 sensor readings marked valid contain NaN"):
        seq = read_sequence(p)
    assert seq.num_nan_readings == 2
    assert not seq.sensor_masks[5, 2] and not seq.sensor_masks[6, 9] and not seq.sensor_masks[3, 4]
    assert int(seq.sensor_masks.sum()) == 120 - 3 - 2
    assert torch.isfinite(seq.sensor_pos).all() and torch.isfinite(seq.sensor_oris).all()
    assert torch.all(seq.sensor_pos[5, 2] == 0) and torch.all(seq.sensor_oris[6, 9] == 0)
    seq.measurements().check_finite()
    with pytest.raises(DataFileError, match=r"0402_walking_M_clean\.npz: 2 sensor readings marked "
                                            r"valid .*frame 5, sensor 2 'right_lower_arm'"):
        read_sequence(p, nan_readings="error")
    # NaN only under False masks: no warning, nothing counted
    pos2 = raw["sensor_pos"].copy()
    pos2[7, 0] = np.nan
    p2 = save(tmp_path / "b_clean.npz", dict(raw, sensor_pos=pos2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        seq2 = read_sequence(p2, nan_readings="error")
    assert seq2.num_nan_readings == 0 and seq2.sensor_pos[7, 0, 0].item() == 0.0


def test_pickled_id_falls_back_to_file_name(tmp_path, rng):
    raw = real_arrays(rng, f=5)
    raw["id"] = np.array("something_else", dtype=object)  # saving an object array pickles it
    p = save(tmp_path / "0526_lunges_flooring_M_clean.npz", raw)
    seq = read_sequence(p)
    assert (seq.id, seq.subject, seq.action, seq.canonical_action) == \
        ("0526_lunges_flooring_M", "0526", "lunges_flooring", "lunges")
    raw.pop("id")
    seq = read_sequence(save(tmp_path / "0612_sitting_M_clean.npz", raw))
    assert seq.id == "0612_sitting_M"


def test_aliases_of_the_real_names():
    assert len(REAL_IDS) == 36
    per_subject: dict[str, list[str]] = {}
    for ident in REAL_IDS:
        n = parse_sequence_name(ident + "_clean.npz")
        assert n.id == ident and n.canonical_action is not None, ident
        per_subject.setdefault(n.subject, []).append(n.canonical_action)
    assert sorted(per_subject) == ["0402", "0526", "0612", "0714"]
    for subject, acts in per_subject.items():  # every subject has each of the 9 actions once
        assert sorted(acts) == sorted(CANONICAL_ACTIONS), subject
    n = parse_sequence_name("/data/hold_out/0715_fast_arm_motions_M_clean.npz")
    assert (n.subject, n.action, n.canonical_action) == ("0715", "fast_arm_motions", "arms_fast")
    assert canonical_action("Lunges-Flooring") == "lunges"
    n = parse_sequence_name("0715_dancing_M_clean.npz")
    assert (n.subject, n.action, n.canonical_action) == ("0715", "dancing", None)


def test_offsets_round_trip(tmp_path):
    off = random_subject_offsets(3, subject="0402")
    p = write_offsets(tmp_path / "0402_offsets.npz", off)
    with np.load(p) as z:
        assert set(z.files) == {"means", "covs", "r", "vertex_ids"}
    back = read_offsets(p)
    assert back.subject == "0402"
    for k in ("means", "covs", "r", "vertex_ids"):
        assert torch.equal(getattr(back, k), getattr(off, k)), k
    with pytest.raises(DataFileError, match=r"missing_offsets\.npz"):
        read_offsets(tmp_path / "missing_offsets.npz")


def make_dataset(root: Path, rng) -> None:
    for ident in ("0526_arm_M", "0402_walking_M", "0402_arms_M"):
        save(root / f"{ident}_clean.npz", real_arrays(rng, f=4, ident=ident))
    (root / "0402_arms_M.npz").write_bytes(b"not listed")  # not *_clean.npz
    (root / "nested").mkdir()
    save(root / "nested" / "0402_sitting_M_clean.npz", real_arrays(rng, f=4))  # not recursive
    for s in ("0402", "0526"):
        write_offsets(root / f"{s}_offsets.npz", random_subject_offsets(int(s), subject=s))
    (root / "hold_out").mkdir()
    for ident in ("0715_walking_M", "0715_arms_M"):
        save(root / "hold_out" / f"{ident}_clean.npz", real_arrays(rng, f=3, ident=ident))
    write_offsets(root / "hold_out" / "0715_offsets.npz", random_subject_offsets(715, subject="0715"))


def test_dataset_listing(tmp_path, rng):
    make_dataset(tmp_path, rng)
    ds = EmposeDataset(tmp_path)
    assert ds.ids == ["0402_arms_M", "0402_walking_M", "0526_arm_M"]
    assert ds.subjects == ("0402", "0526") and len(ds) == 3
    assert [e.canonical_action for e in ds.entries] == ["arms", "walking", "arms"]
    assert not any(e.hold_out for e in ds.entries)
    assert sorted(ds.offsets_files) == ["0402", "0526"]
    seq = ds[ds.index("0526_arm_M")]
    assert seq.id == "0526_arm_M" and seq.num_frames == 4
    assert [s.id for s in ds] == ds.ids
    assert ds.offsets("0526").subject == "0526"
    with pytest.raises(DataFileError, match="no 0715_offsets.npz"):
        ds.offsets("0715")

    only = EmposeDataset(tmp_path, hold_out="only")
    assert only.ids == ["0715_arms_M", "0715_walking_M"] and all(e.hold_out for e in only.entries)
    assert only[0].num_frames == 3
    assert only.offsets("0715").subject == "0715"

    both = EmposeDataset(tmp_path, hold_out="include")
    assert both.ids == ds.ids + only.ids
    assert sorted(both.offsets_files) == ["0402", "0526", "0715"]
    assert both.offsets_files["0715"] == tmp_path / "hold_out" / "0715_offsets.npz"

    with pytest.raises(InputError, match="hold_out must be"):
        EmposeDataset(tmp_path, hold_out=True)


def test_dataset_empty_folders(tmp_path):
    with pytest.raises(DataFileError, match=r"no \*_clean\.npz found in " + re.escape(str(tmp_path)) + "$"):
        EmposeDataset(tmp_path)
    with pytest.raises(DataFileError, match=r"no \*_clean\.npz found in .*hold_out"):
        EmposeDataset(tmp_path, hold_out="only")
    with pytest.raises(DataFileError, match="does not exist"):
        EmposeDataset(tmp_path / "nope")
