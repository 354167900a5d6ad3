"""Tests of ``empose simulate`` (empose_core.data.simulate, empose_core.cli.simulate) and the
skeleton pictures (empose_core.visualize). Small sizes: 2 actions x 5 s."""
from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from empose_core.bodymodel import default_body_model
from empose_core.cli.main import main
from empose_core.data.empose_format import EmposeDataset, read_sequence
from empose_core.data.simulate import (DEFAULT_MINUTES_PER_ACTION, TABLE9_MINUTES, check_output_dir,
                                       normalise_npz_timestamps, resolve_minutes_per_action,
                                       simulate_dataset, subject_id)
from empose_core.errors import InputError
from empose_core.sensors import SENSOR_SET_6, SENSOR_NAMES, VirtualSensors, remove_offsets
from empose_core.visualize import heading, preview_strip, project

ACTIONS = ["arms", "walking"]
MIN5S = 5.0 / 60.0
KEYS = {"id", "sensor_pos", "sensor_oris", "sensor_masks", "smpl_poses", "smpl_shape", "smpl_trans",
        "offset_means", "offset_covs", "offset_r", "fps"}


def _sim(out: Path, **kw):
    args = dict(subjects=1, seed=3, actions=ACTIONS, minutes_per_action=MIN5S, progress=False)
    args.update(kw)
    return simulate_dataset(out, **args)


@pytest.fixture(scope="module")
def ds_holdout(tmp_path_factory):
    out = tmp_path_factory.mktemp("ho")
    return out, _sim(out, subjects=2, hold_out=1)


@pytest.fixture(scope="module")
def ds_clean(tmp_path_factory):
    """noise 'none', offsets at the mean: the sensors are exactly the GT body's."""
    out = tmp_path_factory.mktemp("clean")
    return out, _sim(out, noise="none", offset_draw="mean")


@pytest.fixture(scope="module")
def bm():
    return default_body_model(10)


def _hashes(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*.npz"))}


def test_reads_back_with_hold_out(ds_holdout):
    out, rep = ds_holdout
    assert rep.subjects == ("9001", "9002") and rep.hold_out_subjects == ("9002",)
    main_ds = EmposeDataset(out)
    assert main_ds.ids == ["9001_arms_M", "9001_walking_M"]
    ho = EmposeDataset(out, hold_out="only")
    assert ho.ids == ["9002_arms_M", "9002_walking_M"]
    assert all(e.hold_out for e in ho.entries)
    assert (out / "hold_out" / "9002_offsets.npz").is_file() and not (out / "9002_offsets.npz").exists()
    assert set(EmposeDataset(out, hold_out="include").offsets_files) == {"9001", "9002"}
    for ds in (main_ds, ho):
        for seq in ds:
            assert seq.num_frames == 300 and seq.fps == 60.0
            assert seq.canonical_action in ACTIONS
            assert seq.sensor_pos.shape == (300, 12, 3) and seq.sensor_oris.shape == (300, 12, 3, 3)
            # the same subject offsets in the sequence file and in the offsets file
            off = ds.offsets(seq.subject)
            assert torch.allclose(seq.offset_means.double(), off.means, atol=1e-7)
            assert torch.allclose(seq.offset_r.double(), off.r, atol=1e-7)
    with np.load(main_ds.paths[0]) as z:
        assert set(z.files) == KEYS
        assert z["sensor_pos"].shape == (300, 36) and z["sensor_oris"].shape == (300, 108)
        assert z["sensor_masks"].shape == (300, 12) and z["sensor_masks"].dtype == bool
        assert z["smpl_poses"].shape == (300, 66) and z["smpl_shape"].shape == (10,)
        assert z["smpl_trans"].shape == (300, 3) and str(z["id"]) == "9001_arms_M"
        assert z["offset_means"].shape == (12, 3) and z["offset_covs"].shape == (12, 3, 3)
    assert rep.num_frames == 4 * 300
    assert "9002" in rep.summary() and "hold_out" in rep.summary()


def test_subjects_differ_in_shape_and_offsets(ds_holdout):
    out, _ = ds_holdout
    a = EmposeDataset(out)[0]
    b = EmposeDataset(out, hold_out="only")[0]
    assert not torch.allclose(a.smpl_shape, b.smpl_shape)
    assert not torch.allclose(a.offset_means, b.offset_means)
    # one shape for all actions of a subject
    assert torch.equal(EmposeDataset(out)[1].smpl_shape, a.smpl_shape)


def test_gt_sensors_match_rerendered_body(ds_clean, bm):
    out, _ = ds_clean
    vs = VirtualSensors(bm, "12")
    for seq in EmposeDataset(out):
        assert bool(seq.sensor_masks.all())
        f = seq.num_frames
        m = vs.measurements(seq.smpl_poses.reshape(1, f, 22, 3), seq.smpl_shape, seq.smpl_trans[None],
                            (seq.offset_means, seq.offset_r))
        assert torch.allclose(m.positions[0], seq.sensor_pos, atol=1e-5)
        assert torch.allclose(m.rotations[0], seq.sensor_oris, atol=1e-5)
        # and the sensors move: not a constant stream
        assert float(seq.sensor_pos.std(0).max()) > 0.05


def test_offset_draw_is_one_translation_per_sequence(tmp_path, bm):
    _sim(tmp_path, noise="none")
    vs = VirtualSensors(bm, "12")
    seq = EmposeDataset(tmp_path)[0]
    f = seq.num_frames
    site = vs.measurements(seq.smpl_poses.reshape(1, f, 22, 3), seq.smpl_shape, seq.smpl_trans[None])
    t, r = remove_offsets(seq.sensor_pos, seq.sensor_oris, site.positions[0], site.rotations[0])
    assert float((t - t[0]).abs().max()) < 1e-5  # constant over frames
    assert torch.allclose(r, seq.offset_r.expand_as(r), atol=1e-5)
    dev = (t[0] - seq.offset_means).norm(dim=-1)  # drawn from N(mean, cov), sigma 3-8 mm
    assert float(dev.max()) > 1e-3 and float(dev.max()) < 0.06


def test_same_seed_identical_files_and_different_seed_differs(tmp_path, ds_holdout):
    out, _ = ds_holdout
    again = tmp_path / "again"
    _sim(again, subjects=2, hold_out=1)
    assert _hashes(again) == _hashes(out)
    for p in again.rglob("*.npz"):
        assert {i.date_time for i in zipfile.ZipFile(p).infolist()} == {(1980, 1, 1, 0, 0, 0)}
    other = tmp_path / "other"
    _sim(other, subjects=1, seed=4)
    a, b = read_sequence(out / "9001_arms_M_clean.npz"), read_sequence(other / "9001_arms_M_clean.npz")
    assert not torch.allclose(a.smpl_poses, b.smpl_poses)
    assert not torch.allclose(a.smpl_shape, b.smpl_shape)
    assert not torch.allclose(a.sensor_pos, b.sensor_pos)


def test_action_data_does_not_depend_on_other_actions(tmp_path, ds_holdout):
    out, _ = ds_holdout
    _sim(tmp_path, actions=["walking"])
    a = np.load(out / "9001_walking_M_clean.npz")
    b = np.load(tmp_path / "9001_walking_M_clean.npz")
    for k in ("smpl_poses", "smpl_trans", "sensor_pos", "sensor_masks"):
        np.testing.assert_array_equal(a[k], b[k])


def test_six_sensors_mask_the_other_six(tmp_path):
    _sim(tmp_path, sensor_set="6", noise="none", actions=["arms"])
    seq = EmposeDataset(tmp_path)[0]
    worn = [SENSOR_NAMES.index(n) for n in SENSOR_SET_6.names]
    other = [i for i in range(12) if i not in worn]
    assert worn == [0, 1, 2, 6, 7, 11]
    assert bool(seq.sensor_masks[:, worn].all())
    assert not bool(seq.sensor_masks[:, other].any())
    assert float(seq.sensor_pos[:, other].abs().max()) == 0.0
    assert float(seq.sensor_pos[:, worn].abs().max()) > 0.1


def test_default_noise_changes_readings_and_masks(ds_holdout, ds_clean):
    noisy = EmposeDataset(ds_holdout[0])[0]
    clean = EmposeDataset(ds_clean[0])[0]
    assert torch.equal(noisy.smpl_poses, clean.smpl_poses)  # same motion (same seed)
    both = noisy.sensor_masks
    d = (noisy.sensor_pos - clean.sensor_pos).norm(dim=-1)[both]
    assert 1e-3 < float(d.median()) < 0.05


def test_default_sizes_follow_table9():
    assert set(DEFAULT_MINUTES_PER_ACTION) == set(TABLE9_MINUTES)
    assert sum(TABLE9_MINUTES.values()) == pytest.approx(36.8, abs=0.05)  # 5 subjects, 9 actions
    assert TABLE9_MINUTES["arms"] == pytest.approx(7.8, abs=0.05)
    # 0.4 x a real subject's share, at least 10 s (raises jumping jacks and calibration)
    for a, m in DEFAULT_MINUTES_PER_ACTION.items():
        want = 0.4 * TABLE9_MINUTES[a] / 5
        assert m == pytest.approx(max(want, 10.0 / 60.0))
    assert DEFAULT_MINUTES_PER_ACTION["jumping_jacks"] == pytest.approx(10.0 / 60.0)
    assert DEFAULT_MINUTES_PER_ACTION["arms"] == pytest.approx(0.4 * 14109 / 1800 / 5)
    assert sum(DEFAULT_MINUTES_PER_ACTION.values()) == pytest.approx(3.02, abs=0.01)
    assert resolve_minutes_per_action(["arms", "lunges"], {"arms": 0.2}) == {
        "arms": 0.2, "lunges": DEFAULT_MINUTES_PER_ACTION["lunges"]}
    assert resolve_minutes_per_action(["arms"], 0.3) == {"arms": 0.3}
    with pytest.raises(InputError, match="positive"):
        resolve_minutes_per_action(["arms"], 0.0)
    with pytest.raises(InputError, match="'jogging'"):
        resolve_minutes_per_action(["arms"], {"jogging": 1.0})
    assert subject_id(0) == "9001" and subject_id(41) == "9042"


def test_library_argument_errors(tmp_path):
    with pytest.raises(InputError, match="'dancing'"):
        _sim(tmp_path / "a", actions=["arms", "dancing"])
    with pytest.raises(InputError, match="'loud'"):
        _sim(tmp_path / "b", noise="loud")
    with pytest.raises(InputError, match="hold_out"):
        _sim(tmp_path / "c", subjects=2, hold_out=3)
    with pytest.raises(InputError, match="sensor_set"):
        _sim(tmp_path / "d", sensor_set="7")
    with pytest.raises(InputError, match="minimum"):
        _sim(tmp_path / "e", minutes_per_action=0.01)
    assert not (tmp_path / "a").exists()  # nothing created on a bad argument


def test_thread_count_is_restored(tmp_path):
    before = torch.get_num_threads()
    _sim(tmp_path, actions=["arms"], num_threads=1)
    assert torch.get_num_threads() == before
    with pytest.raises(InputError, match="num_threads"):
        _sim(tmp_path / "x", num_threads=0)


def test_force_replaces_only_data_set_files(tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    with pytest.raises(InputError, match="not empty"):
        check_output_dir(tmp_path)
    _sim(tmp_path, subjects=2, hold_out=1, actions=["arms"], force=True)
    _sim(tmp_path, subjects=1, actions=["arms"], force=True)
    names = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file())
    assert names == ["9001_arms_M_clean.npz", "9001_offsets.npz", "notes.txt"]
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        check_output_dir(f)


def test_normalise_timestamps_keeps_arrays(tmp_path):
    p = tmp_path / "x.npz"
    np.savez_compressed(p, a=np.arange(5.0), b=np.eye(3))
    normalise_npz_timestamps(p)
    with np.load(p) as z:
        np.testing.assert_array_equal(z["a"], np.arange(5.0))
        np.testing.assert_array_equal(z["b"], np.eye(3))
    assert {i.date_time for i in zipfile.ZipFile(p).infolist()} == {(1980, 1, 1, 0, 0, 0)}


# --------------------------------------------------------------------------------------------- CLI


def test_cli_runs_and_writes_preview(tmp_path, capsys):
    png = tmp_path / "prev.png"
    rc = main(["simulate", "--out", str(tmp_path / "d"), "--subjects", "1", "--seed", "1",
               "--actions", "arms,lunges", "--minutes-per-action", "0.07", "--sensors", "6",
               "--preview", str(png), "--fps", "30", "--quiet"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "wrote 2 sequences" in out and "preview:" in out
    seq = EmposeDataset(tmp_path / "d")[0]
    assert seq.fps == 30.0 and seq.num_frames == 126
    assert not bool(seq.sensor_masks[:, 3].any())  # right_upper_arm is not in the 6-set
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image
    img = matplotlib.image.imread(png)
    assert img.shape[0] > 200 and img.shape[1] > 600  # 2 rows x 6 panels


@pytest.mark.parametrize("argv, word", [
    (["--actions", "arms,flying"], "'flying'"),
    (["--noise", "thunder"], "'thunder'"),
    (["--hold-out", "5"], "hold_out"),
])
def test_cli_bad_arguments_exit_2(tmp_path, capsys, argv, word):
    rc = main(["simulate", "--out", str(tmp_path / "d"), "--quiet", *argv])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and word in err and err.startswith("empose: error:")


def test_cli_non_empty_dir_needs_force(tmp_path, capsys):
    (tmp_path / "something").write_text("x")
    assert main(["simulate", "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--force" in err and str(tmp_path) in err
    assert main(["simulate", "--out", str(tmp_path), "--quiet", "--force", "--actions", "calibration",
                 "--minutes-per-action", "0.07"]) == 0
    assert (tmp_path / "9002_calibration_M_clean.npz").is_file()


# ---------------------------------------------------------------------------------------- pictures


def test_projection_keeps_y_up_and_front_view_shows_left_on_the_right():
    p = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    front = project(p, "front")
    np.testing.assert_allclose(front[0], [1, 0, 0], atol=1e-12)  # subject's left -> picture right
    np.testing.assert_allclose(front[1], [0, 1, 0], atol=1e-12)  # y up
    np.testing.assert_allclose(front[2], [0, 0, 1], atol=1e-12)  # facing the camera
    side = project(p, "side")
    np.testing.assert_allclose(side[2], [-1, 0, 0], atol=1e-12)  # faces left in the side view
    with pytest.raises(InputError, match="view"):
        project(p, "top")


def test_heading_of_a_turned_body(bm):
    from empose_core.rotations import axis_angle_to_matrix
    j = bm.forward_joints(torch.zeros(1, 22, 3)).joints[0, :22].double()
    assert heading(j) == pytest.approx(0.0, abs=1e-6)
    turn = axis_angle_to_matrix(torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))  # 1 rad about +y
    assert heading(j @ turn.T) == pytest.approx(np.degrees(1.0), abs=1e-6)
    # the front view turned by the heading sees the turned body exactly as the unturned one
    np.testing.assert_allclose(project(j @ turn.T, np.degrees(1.0))[:, :2], project(j, 0.0)[:, :2],
                               atol=1e-9)


def test_preview_strip_rows_and_frames(tmp_path, ds_clean, bm):
    seqs = list(EmposeDataset(ds_clean[0]))
    path = preview_strip(seqs, bm, tmp_path / "sub" / "p.png", frames_per_action=3, dpi=50)
    import matplotlib.image
    h, w = matplotlib.image.imread(path).shape[:2]
    assert (w, h) == (int(3 * 1.5 * 50), int(2 * 1.5 * 1.15 * 50))
    with pytest.raises(InputError):
        preview_strip([], bm, tmp_path / "q.png")
    with pytest.raises(InputError, match="frames_per_action"):
        preview_strip(seqs, bm, tmp_path / "q.png", frames_per_action=0)
