"""`empose eval`: the paper/deploy protocols, frame splits, outputs, plots and bad input."""
import csv
import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from empose_core.cli.main import main
from empose_core.data.empose_format import EmposeDataset, read_sequence, write_sequence
from empose_core.data.simulate import simulate_dataset
from empose_core.evaluate.metrics import SPLITS
from empose_core.evaluate.protocol import evaluate_model, load_sequences
from empose_core.models import load_checkpoint

# 20 MPJPE joints (no feet) and 15 MPJAE joints, by SMPL index (reference-spec 7.1), written out
# here rather than taken from the code under test.
MPJPE_IDX = [j for j in range(22) if j not in (10, 11)]
MPJAE_IDX = [1, 2, 3, 4, 5, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19]


def _train(out: Path, config: str, *extra: str) -> Path:
    rc = main(["train", "--config", config, "--out", str(out), "--steps", "2", "--set", "train.progress=false",
               "--set", "val.source=none", *extra])
    assert rc == 0
    return out


@pytest.fixture(scope="session")
def work(tmp_path_factory):
    """Tiny synthetic data (subject 9001 in the root, 9002 in hold_out/; 360-frame sequences at 60 fps)
    and two smoke checkpoints: a 12-sensor paper-normalisation model and a 6-sensor deploy model."""
    root = tmp_path_factory.mktemp("eval")
    data = root / "data"
    simulate_dataset(data, subjects=2, seed=5, actions=["arms", "jumping_jacks"], minutes_per_action=0.1,
                     hold_out=1, progress=False)
    data6 = root / "data6"
    simulate_dataset(data6, subjects=1, seed=6, actions=["arms"], minutes_per_action=0.07, sensor_set="6",
                     progress=False)
    paper12 = _train(root / "paper12", "lgd_rnn_12_smoke", "--set", "model.normalisation=paper")
    deploy6 = _train(root / "deploy6", "lgd_rnn_6_smoke")
    return {"root": root, "data": data, "data6": data6, "paper12": paper12, "deploy6": deploy6}


def _eval(args, capsys):
    rc = main(["eval", *args])
    out, err = capsys.readouterr()
    return rc, out, err


def _error_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert lines, "no error message"
    assert "Traceback" not in err
    assert lines[-1].startswith("empose: error: "), err
    return lines[-1]


# -- the paper protocol against a straightforward re-computation -----------------------------------

def _fk(local: np.ndarray, rest: np.ndarray, parents: list[int]) -> np.ndarray:
    """(F, 22, 3, 3) local rotations, (22, 3) rest joints -> (F, 22, 3) joints, trans 0, root about J0."""
    f = local.shape[0]
    g = np.zeros((f, 22, 3, 3))
    p = np.zeros((f, 22, 3))
    g[:, 0], p[:, 0] = local[:, 0], rest[0]
    for j in range(1, 22):
        q = parents[j]
        g[:, j] = g[:, q] @ local[:, j]
        p[:, j] = p[:, q] + np.einsum("fab,b->fa", g[:, q], rest[j] - rest[q])
    return p


def _similarity_align(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Per frame, s R x + t closest to y (Umeyama, no reflection); x, y (F, J, 3)."""
    out = np.empty_like(x)
    for f in range(x.shape[0]):
        mx, my = x[f].mean(0), y[f].mean(0)
        xc, yc = x[f] - mx, y[f] - my
        u, s, vt = np.linalg.svd(yc.T @ xc)
        d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
        r = u @ d @ vt
        scale = np.trace(np.diag(s) @ d) / (xc ** 2).sum()
        out[f] = scale * xc @ r.T + my
    return out


def _global_root_identity(local: np.ndarray, parents: list[int]) -> np.ndarray:
    g = np.zeros_like(local)
    g[:, 0] = np.eye(3)
    for j in range(1, 22):
        g[:, j] = g[:, parents[j]] @ local[:, j]
    return g


def _reference_errors(est, seq, chunk: int):
    """The paper protocol written out directly: numpy normalisation, the model chunk by chunk with the
    state carried over, the first frame's shape, numpy FK and errors over the frames with all 12 sensors."""
    pos = seq.sensor_pos.double().numpy()
    rot = seq.sensor_oris.double().numpy()
    mask = seq.sensor_masks.numpy()
    trans = seq.smpl_trans.double().numpy()
    aa = seq.smpl_poses.double().numpy()
    r_root = Rotation.from_rotvec(aa[:, :3]).as_matrix()
    r0 = r_root[0]
    p_n = np.einsum("ba,fsb->fsa", r0, pos - trans[:, None])          # R0^T (p - trans)
    r_n = np.einsum("ba,fsbc->fsac", r0, rot)                         # R0^T R
    p_n[~mask], r_n[~mask] = 0.0, 0.0
    gt_root = Rotation.from_matrix(np.einsum("ba,fbc->fac", r0, r_root)).as_rotvec()
    gt = np.concatenate([gt_root, aa[:, 3:]], 1)

    thetas, betas, state = [], [], None
    n = seq.num_frames
    with torch.no_grad():
        for a in range(0, n, chunk):
            b = min(a + chunk, n)
            batch = {"positions": torch.from_numpy(p_n[None, a:b]).float(),
                     "rotations": torch.from_numpy(r_n[None, a:b]).float(),
                     "mask": torch.from_numpy(mask[None, a:b]),
                     "offset_t": seq.offset_means[None], "offset_r": seq.offset_r[None]}
            out = est(batch, state)
            state = out["state"]
            thetas.append(out["theta"][0].double().numpy())
            betas.append(out["beta"][0].double().numpy())
    theta = np.concatenate(thetas)
    beta0 = betas[0][0]
    assert not np.allclose(betas[0][0], betas[-1][-1])  # the shape really differs between chunks

    bm = est.body_model
    parents = [int(v) for v in bm.parents[:22]]
    with torch.no_grad():
        rest_p = bm.rest_joints(torch.from_numpy(beta0)[None].float())[0, :22].double().numpy()
        rest_g = bm.rest_joints(seq.smpl_shape[None].float())[0, :22].double().numpy()
    loc_p = Rotation.from_rotvec(theta.reshape(-1, 3)).as_matrix().reshape(n, 22, 3, 3)
    loc_g = Rotation.from_rotvec(gt.reshape(-1, 3)).as_matrix().reshape(n, 22, 3, 3)
    jp, jg = _fk(loc_p, rest_p, parents), _fk(loc_g, rest_g, parents)
    keep = mask.all(1)
    jp, jg, loc_p, loc_g = jp[keep], jg[keep], loc_p[keep], loc_g[keep]
    mpjpe = 1000 * np.linalg.norm(jp - jg, axis=-1)[:, MPJPE_IDX]
    pa = 1000 * np.linalg.norm(_similarity_align(jp, jg) - jg, axis=-1)[:, MPJPE_IDX]
    gp, gg = _global_root_identity(loc_p, parents), _global_root_identity(loc_g, parents)
    rel = np.einsum("fjba,fjbc->fjac", gp, gg)
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    mpjae = np.degrees(np.arccos(cos))[:, MPJAE_IDX]
    return {"mpjpe_mm": mpjpe, "pa_mpjpe_mm": pa, "mpjae_deg": mpjae}, theta


def test_paper_protocol_reproduces_a_straightforward_computation(work):
    est, _ = load_checkpoint(work["paper12"])
    seqs = load_sequences(work["data"])
    assert all(s.subject == "9001" for s in seqs) and len(seqs) == 2
    res = evaluate_model(est, seqs, label="p12", protocol="paper", chunk=100)
    pooled = {k: [] for k in ("mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg")}
    for seq, got in zip(seqs, res.sequences):
        ref, theta = _reference_errors(est, seq, 100)
        np.testing.assert_allclose(got.theta.numpy(), theta, atol=2e-5)
        row = res.table("avail").sequences[[s.id for s in res.sequences].index(seq.id)]
        assert row.frames == int(seq.sensor_masks.all(1).sum()) < seq.num_frames
        for k, v in ref.items():
            pooled[k].append(v)
            m = getattr(row, k)
            assert m.mean == pytest.approx(v.mean(), abs=2e-3), k
            assert m.std == pytest.approx(v.std(), abs=2e-3), k
    overall = res.table("avail").overall
    for k, parts in pooled.items():
        allv = np.concatenate(parts)
        assert getattr(overall, k).mean == pytest.approx(allv.mean(), abs=2e-3)
        assert getattr(overall, k).std == pytest.approx(allv.std(), abs=2e-3)
    assert overall.mpjpe_mm.mean > 10  # an untrained model: clearly non-zero errors


def test_batched_run_equals_sequence_by_sequence(work):
    est, _ = load_checkpoint(work["deploy6"])
    seqs = load_sequences(work["data"])
    for protocol in ("paper", "deploy"):
        with pytest.warns(UserWarning) if protocol == "paper" else _nullcontext():
            a = evaluate_model(est, seqs, protocol=protocol, chunk=100, batch=True)
            b = evaluate_model(est, seqs, protocol=protocol, chunk=100, batch=False)
        for x, y in zip(a.sequences, b.sequences):
            np.testing.assert_allclose(x.theta.numpy(), y.theta.numpy(), atol=1e-5)
            np.testing.assert_allclose(x.betas.numpy(), y.betas.numpy(), atol=1e-5)
        assert a.table().overall.mpjpe_mm.mean == pytest.approx(b.table().overall.mpjpe_mm.mean, abs=1e-3)


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_frame_splits_partition_the_frames(work):
    est, _ = load_checkpoint(work["paper12"])
    seqs = load_sequences(work["data"])
    res = evaluate_model(est, seqs, protocol="paper")
    for seq, s in zip(seqs, res.sequences):
        a, v, m = (s.errors[k] for k in SPLITS)
        assert a.frames == v.frames + m.frames == seq.num_frames
        assert m.frames > 0 and v.frames > 0
        assert set(v.frame_indices) | set(m.frame_indices) == set(a.frame_indices)
        assert not set(v.frame_indices) & set(m.frame_indices)
        np.testing.assert_array_equal(np.sort(v.frame_indices), np.nonzero(seq.sensor_masks.all(1).numpy())[0])
    t = {k: res.table(k).overall for k in SPLITS}
    assert t["all"].frames == t["avail"].frames + t["miss"].frames
    # the pooled 'all' mean is the frame-weighted mix of the two parts
    mix = (t["avail"].mpjpe_mm.mean * t["avail"].frames + t["miss"].mpjpe_mm.mean * t["miss"].frames) / t["all"].frames
    assert t["all"].mpjpe_mm.mean == pytest.approx(mix, rel=1e-9)


def test_deploy_protocol_uses_per_frame_shape_and_the_deploy_root(work):
    est, _ = load_checkpoint(work["deploy6"])
    seqs = load_sequences(work["data"])
    dep = evaluate_model(est, seqs, protocol="deploy", chunk=100)
    with pytest.warns(UserWarning, match="normalisation"):
        pap = evaluate_model(est, seqs, protocol="paper", chunk=100)
    d, p = dep.sequences[0], pap.sequences[0]
    assert not torch.allclose(d.betas[0], d.betas[-1])       # per-frame (per-chunk) shape
    assert torch.equal(p.betas, p.betas[:1].expand_as(p.betas))  # first frame's shape everywhere
    # GT root in the deploy frame: heading of the back sensor removed, so it differs from the paper GT
    assert (d.gt_pose[:, :3] - p.gt_pose[:, :3]).abs().max() > 0.05
    np.testing.assert_allclose(d.gt_pose[:, 3:].numpy(), p.gt_pose[:, 3:].numpy(), atol=1e-6)
    assert dep.to_dict()["split"] == "all" and pap.to_dict()["split"] == "avail"
    assert dep.split_sensors == ("back", "head", "right_lower_arm", "right_lower_leg", "left_lower_arm",
                                 "left_lower_leg")  # deploy splits: the model's 6 sensors
    assert len(pap.split_sensors) == 12  # paper splits: all 12, as the reference


# -- the command line --------------------------------------------------------------------------------

def _finite(d):
    return all(d[k] is not None and math.isfinite(d[k]["mean"]) and math.isfinite(d[k]["std"])
               for k in ("mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg", "jitter"))


def test_cli_json_has_the_keys_and_finite_values(work, capsys):
    rc, out, err = _eval(["--data", str(work["data"]), "--model", str(work["paper12"]), "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    for k in ("mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg", "jitter", "frames", "sequences", "splits"):
        assert k in d
    assert _finite(d) and d["split"] == "avail" and d["protocol"] == "paper"
    assert set(d["splits"]) == {"all", "avail", "miss"} and _finite(d["splits"]["all"])
    assert d["splits"]["all"]["frames"] == d["splits"]["avail"]["frames"] + d["splits"]["miss"]["frames"]
    assert d["frames"] == d["splits"]["avail"]["frames"]
    assert sorted(d["sequences"]) == ["9001_arms_M", "9001_jumping_jacks_M"]
    assert "eval" not in err  # no progress bar with --json


def test_cli_table_csv_and_cross_subject(work, capsys, tmp_path):
    f = tmp_path / "r.csv"
    rc, out, err = _eval(["--data", str(work["data"]), "--model", str(work["paper12"]), "--csv", str(f),
                          "--cross-subject"], capsys)
    assert rc == 0, err
    assert "9002_arms_M" in out and "9001_arms_M" not in out and "Overall average" in out
    head = [ln for ln in out.splitlines() if "sequence (frames)" in ln][0].split()
    assert head[:9] == ["#", "sequence", "(frames)", "MPJPE", "std", "PA-MPJPE", "std", "MPJAE", "std"]
    rows = list(csv.DictReader(io.StringIO(f.read_text())))
    assert [r["sequence"] for r in rows] == ["9002_arms_M", "9002_jumping_jacks_M", "Overall average"]
    rc, out, _ = _eval(["--data", str(work["data"]), "--model", str(work["paper12"]), "--cross-subject",
                        "--json"], capsys)
    d = json.loads(out)
    assert float(rows[-1]["mpjpe_mm_mean"]) == pytest.approx(d["mpjpe_mm"]["mean"])
    assert int(rows[-1]["frames"]) == d["frames"]


def test_cli_several_models_give_one_comparison_table_and_plots(work, capsys, tmp_path):
    plots = tmp_path / "plots"
    args = ["--data", str(work["data"]), "--model", str(work["paper12"]), "--model", str(work["deploy6"]),
            "--protocol", "deploy", "--chunk", "128"]
    rc, out, err = _eval(args + ["--plots", str(plots)], capsys)
    assert rc == 0, err
    table = out.split("comparison")[1]
    assert "| paper12 " in table and "| deploy6 " in table
    assert "trained with the 'paper' normalisation" in err  # the paper model under deploy: warned
    pngs = sorted(p.name for p in plots.iterdir())
    assert pngs == ["error_over_time_9001_arms_M.png", "error_per_action.png", "error_per_joint.png"]
    for p in plots.iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    rc, out, _ = _eval(args + ["--json"], capsys)
    d = json.loads(out)
    assert list(d) == ["paper12", "deploy6"]
    assert d["paper12"]["mpjpe_mm"]["mean"] != d["deploy6"]["mpjpe_mm"]["mean"]


# -- bad input: one line, exit code 2 -----------------------------------------------------------------

def test_empty_folder_is_a_clear_error(work, capsys, tmp_path):
    rc, _, err = _eval(["--data", str(tmp_path), "--model", str(work["paper12"])], capsys)
    assert rc == 2 and "_clean.npz" in _error_line(err)


def test_unknown_model_lists_the_available_ones(work, capsys):
    rc, _, err = _eval(["--data", str(work["data"]), "--model", "no_such_model"], capsys)
    line = _error_line(err)
    assert rc == 2 and "no_such_model" in line and "shipped models" in line


def test_mixed_sensor_sets_are_a_clear_error(work, capsys, tmp_path):
    d = tmp_path / "mixed"
    d.mkdir()
    src = sorted(Path(work["data"]).glob("*_clean.npz"))
    shutil.copy(src[0], d / src[0].name)
    with np.load(src[1]) as z:
        arrays = {k: z[k] for k in z.files}
    keep = [0, 1, 2, 6, 7, 11]
    f = arrays["sensor_pos"].shape[0]
    arrays["sensor_pos"] = arrays["sensor_pos"].reshape(f, 12, 3)[:, keep].reshape(f, 18)
    arrays["sensor_oris"] = arrays["sensor_oris"].reshape(f, 12, 9)[:, keep].reshape(f, 54)
    arrays["sensor_masks"] = arrays["sensor_masks"][:, keep]
    np.savez(d / src[1].name, **arrays)
    rc, _, err = _eval(["--data", str(d), "--model", str(work["paper12"])], capsys)
    line = _error_line(err)
    assert rc == 2 and "different sensor sets" in line and "18 columns" in line


def test_offsets_of_another_subject_need_force(work, capsys):
    other = Path(work["data"]) / "hold_out" / "9002_offsets.npz"
    base = ["--data", str(work["data"]), "--model", str(work["paper12"]), "--offsets", str(other)]
    rc, _, err = _eval(base, capsys)
    line = _error_line(err)
    assert rc == 2 and "9002" in line and "9001" in line and "--force" in line
    rc, out, err = _eval(base + ["--force", "--json"], capsys)
    assert rc == 0, err
    rc2, out2, _ = _eval(["--data", str(work["data"]), "--model", str(work["paper12"]), "--json"], capsys)
    assert json.loads(out)["mpjpe_mm"]["mean"] != json.loads(out2)["mpjpe_mm"]["mean"]  # they were used


def test_twelve_sensor_model_on_six_sensor_data_says_what_is_missing(work, capsys):
    rc, _, err = _eval(["--data", str(work["data6"]), "--model", str(work["paper12"])], capsys)
    line = _error_line(err)
    assert rc == 2 and "lacks sensor" in line and "right_upper_arm" in line and "left_shoulder" in line
    # the 6-sensor model runs on the same data; avail/miss then look at the sensors present
    rc, out, err = _eval(["--data", str(work["data6"]), "--model", str(work["deploy6"]), "--protocol", "deploy",
                          "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    assert len(d["split_sensors"]) == 6 and d["splits"]["avail"]["frames"] > 0


def test_nan_readings_are_masked_not_fatal(work, capsys, tmp_path):
    d = tmp_path / "nan"
    d.mkdir()
    src = sorted(Path(work["data"]).glob("*_clean.npz"))[0]
    seq = read_sequence(src)
    frames = [3, 4, 5]
    pos = seq.sensor_pos.clone()
    pos[frames, 2] = float("nan")
    masks = seq.sensor_masks.clone()
    masks[frames, 2] = True
    seq.sensor_pos, seq.sensor_masks = pos, masks
    write_sequence(d / src.name, seq)
    rc, out, err = _eval(["--data", str(d), "--model", str(work["paper12"]), "--json"], capsys)
    assert rc == 0, err
    assert "NaN" in err and "empose: warning:" in err
    res = json.loads(out)
    assert res["nan_readings"] == 3
    with pytest.warns(UserWarning, match="NaN"):
        back = EmposeDataset(d)[0]
    assert not bool(back.sensor_masks[frames, 2].any())  # masked on reading: in the 'miss' split
    assert res["splits"]["miss"]["frames"] >= 3


def test_make_results_writes_tables_and_plots_and_skips_missing_models(work, tmp_path, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_results", Path(__file__).parent.parent / "tools" /
                                                  "make_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "docs" / "results.md"
    rc = mod.main([str(work["paper12"]), "no_such_model", "--data", str(work["data"]), "--out", str(out),
                   "--protocols", "paper,deploy"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "skipping model 'no_such_model'" in err
    text = out.read_text()
    assert "## Protocol `paper`" in text and "## Protocol `deploy`" in text and "Overall average" in text
    assert "`no_such_model`" in text
    for protocol in ("paper", "deploy"):
        pngs = sorted((tmp_path / "docs" / "img" / "results" / protocol).glob("*.png"))
        assert len(pngs) == 3
        assert f"](img/results/{protocol}/{pngs[0].name})" in text
    assert mod.main(["no_such_model", "--data", str(work["data"]), "--out", str(tmp_path / "x.md")]) == 1
    assert not (tmp_path / "x.md").exists()
