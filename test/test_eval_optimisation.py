"""The optimisation baseline in `empose eval` (lbfgs_6 / lbfgs_12), --frame-stride / --max-frames, the
issue #4 target check and tools/make_results.py (Targets, ablation and denoising tables)."""
import importlib.util
import json
import math
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from empose_core.cli.main import main
from empose_core.data.simulate import simulate_dataset
from empose_core.errors import InputError
from empose_core.evaluate import targets
from empose_core.evaluate.metrics import SPLITS, PoseErrors, pose_metrics
from empose_core.evaluate.protocol import evaluate_model, load_model, load_sequences
from empose_core.evaluate.targets import FAIL, NA, PASS, ModelScore, check_targets, common_mpjpe
from empose_core.models import Estimator, ModelConfig, save_checkpoint
from empose_core.models.optimisation import OptimisationBaseline, OptimisationConfig

FAST = dict(max_iter=10, first_frame_iter=40, shape_frames=2)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """One 4.2 s sequence (252 frames at 60 fps, default noise) and an untrained small 12-sensor LGD RNN
    checkpoint (deploy normalisation)."""
    root = tmp_path_factory.mktemp("evalopt")
    data = root / "data"
    simulate_dataset(data, subjects=1, seed=5, actions=["arms"], minutes_per_action=0.07, progress=False)
    torch.manual_seed(0)
    est = Estimator(ModelConfig(sensors="12", rnn_hidden=24, hidden=24, num_blocks=1)).eval()
    ckpt = save_checkpoint(root / "lgd12", est)
    return {"root": root, "data": data, "ckpt": ckpt}


def _eval(argv, capsys):
    rc = main(["eval", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _fast_baseline(sensors: str = "6", normalisation: str = "deploy") -> OptimisationBaseline:
    return OptimisationBaseline(OptimisationConfig(sensors=sensors, normalisation=normalisation, **FAST))


# -- lbfgs_6 / lbfgs_12 from the command line ----------------------------------------------------------

@pytest.mark.parametrize("protocol", ["deploy", "paper"])
def test_cli_lbfgs_6_gives_finite_metrics_under_both_protocols(work, capsys, protocol):
    rc, out, err = _eval(["--data", str(work["data"]), "--model", "lbfgs_6", "--protocol", protocol,
                          "--max-frames", "12", "--frame-stride", "3", "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    for k in ("mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg"):
        assert math.isfinite(d[k]["mean"]) and math.isfinite(d[k]["std"]), k
    assert d["model_config"] == {"kind": "optimisation", "sensors": "6", "normalisation": protocol, "parameters": 0}
    assert d["checkpoint"] is None and d["warnings"] == []          # built for the protocol: no mismatch warning
    assert d["frame_stride"] == 3 and d["max_frames"] == 12
    assert d["computed_frames"] == 4 and d["splits"]["all"]["frames"] == 4   # frames 0, 3, 6, 9
    assert d["jitter"] is None                                       # no consecutive frames with a stride
    assert d["mpjpe_mm"]["mean"] < 40.0                              # an actual fit, not the mean pose


def test_help_and_unknown_model_name_list_the_baselines(work, capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    out = capsys.readouterr().out
    assert "lbfgs_6" in out and "lbfgs_12" in out and "--frame-stride" in out and "--max-frames" in out
    rc, _, err = _eval(["--data", str(work["data"]), "--model", "lbfgs_7"], capsys)
    line = err.strip().splitlines()[-1]
    assert rc == 2 and line.startswith("empose: error:") and "lbfgs_6, lbfgs_12" in line


@pytest.mark.parametrize("flag,value", [("--frame-stride", "0"), ("--max-frames", "-1")])
def test_bad_stride_or_max_frames_is_a_one_line_error(work, capsys, flag, value):
    rc, _, err = _eval(["--data", str(work["data"]), "--model", "lbfgs_6", flag, value], capsys)
    assert rc == 2 and err.strip().splitlines()[-1] == (
        f"empose: error: {flag} must be a positive number of frames, got {value}")
    seqs = load_sequences(work["data"])
    with pytest.raises(InputError, match="frame_stride"):
        evaluate_model(_fast_baseline(), seqs, frame_stride=0)


def test_load_model_builds_the_baseline_for_the_protocol():
    for protocol, name, n in (("paper", "lbfgs_12", 12), ("deploy", "lbfgs_6", 6)):
        est, info = load_model(name, protocol=protocol)
        assert isinstance(est, OptimisationBaseline) and est.cfg.normalisation == protocol
        assert len(est.active) == n and info["path"] is None and info["builtin"] == name
    with pytest.raises(InputError, match="protocol"):
        load_model("lbfgs_6", protocol="live")


# -- the frame stride ------------------------------------------------------------------------------------

def _count_calls(model: OptimisationBaseline):
    """Record every forward batch (frames, positions) and every per-frame LBFGS solve of ``model``."""
    calls = {"forward": [], "fit_frame": 0, "states": []}
    fit_frame, forward = model._fit_frame, model.forward

    def counting_fit_frame(*a, **kw):
        calls["fit_frame"] += 1
        return fit_frame(*a, **kw)

    def recording_forward(batch, state=None):
        calls["forward"].append(batch["positions"].clone())
        calls["states"].append(state)
        return forward(batch, state)

    model._fit_frame = counting_fit_frame
    model.forward = recording_forward
    return calls


def test_frame_stride_computes_only_every_nth_frame_of_the_baseline(work):
    from empose_core.evaluate.protocol import prepare_sequence

    seqs = load_sequences(work["data"])
    dense_model, sparse_model = _fast_baseline(), _fast_baseline()
    dense_calls, sparse_calls = _count_calls(dense_model), _count_calls(sparse_model)
    dense = evaluate_model(dense_model, seqs, protocol="deploy", max_frames=40, chunk=20)
    sparse = evaluate_model(sparse_model, seqs, protocol="deploy", max_frames=40, chunk=20, frame_stride=5)
    # 40 frames -> 40 LBFGS frame solves; stride 5 -> frames 0, 5, ..., 35: 8 solves
    assert dense_calls["fit_frame"] == 40 and sparse_calls["fit_frame"] == 8
    assert dense.computed_frames == 40 and sparse.computed_frames == 8
    # chunk 20 (original frames) = 4 computed frames per chunk; the second chunk continues the first's state
    assert [x.shape[1] for x in sparse_calls["forward"]] == [4, 4]
    assert sparse_calls["states"][0] is None and sparse_calls["states"][1] is not None
    prep = prepare_sequence(seqs[0], "deploy", body_model=sparse_model.body_model)
    fed = torch.cat(sparse_calls["forward"], dim=1)[0]
    assert torch.equal(fed, prep.positions[0:40:5])                    # it saw exactly frames 0, 5, ..., 35
    # the metrics use only those frames, and they are the metrics of the computed poses
    s = sparse.sequences[0]
    for split in SPLITS:
        assert set(s.errors[split].frame_indices.tolist()) <= set(range(0, 40, 5))
    assert s.errors["all"].frame_indices.tolist() == list(range(0, 40, 5))
    idx = torch.arange(0, 40, 5)
    direct = pose_metrics(s.theta[idx], s.betas[idx], s.gt_pose[idx], s.gt_betas, sparse_model.body_model)
    np.testing.assert_allclose(s.errors["all"].mpjpe_mm, direct.mpjpe_mm, rtol=1e-10)
    np.testing.assert_allclose(s.errors["all"].mpjae_deg, direct.mpjae_deg, rtol=1e-10)
    assert s.errors["all"].jitter is None and dense.sequences[0].errors["all"].jitter is not None
    assert sparse.to_dict()["frames"] == 8 and dense.to_dict()["frames"] == 40


def test_frame_stride_on_a_learned_model_only_subsamples_the_metrics(work):
    est, _ = load_model(work["ckpt"])
    seqs = load_sequences(work["data"])
    full = evaluate_model(est, seqs, protocol="deploy", max_frames=60)
    sub = evaluate_model(est, seqs, protocol="deploy", max_frames=60, frame_stride=4)
    assert sub.computed_frames == full.computed_frames == 60                # it ran on every frame
    assert torch.equal(sub.sequences[0].theta, full.sequences[0].theta)
    assert sub.sequences[0].theta.shape[0] == 60 and sub.sequences[0].errors["all"].total_frames == 60
    for split in SPLITS:
        f, s = full.sequences[0].errors[split], sub.sequences[0].errors[split]
        keep = f.frame_indices % 4 == 0
        np.testing.assert_array_equal(s.frame_indices, f.frame_indices[keep])
        np.testing.assert_allclose(s.mpjpe_mm, f.mpjpe_mm[keep], rtol=1e-12)
    assert sub.table("all").overall.frames == 15


# -- the target check -------------------------------------------------------------------------------------

def _scores(**over):
    base = {"lgd12": ("lgd_rnn", 12, 30.0, 14.0), "lgd6": ("lgd_rnn", 6, 40.0, 16.0),
            "bi6": ("birnn", 6, 50.0, 17.0), "res6": ("resnet", 6, 60.0, 18.0),
            "bi12": ("birnn", 12, 45.0, 15.5), "res12": ("resnet", 12, 55.0, 17.0),
            "opt6": ("optimisation", 6, 70.0, 20.0), "opt12": ("optimisation", 12, 65.0, 19.0)}
    base.update(over)
    return [ModelScore(k, v[0], v[1], v[2], v[3], 100) for k, v in base.items() if v is not None]


def test_target_check_all_pass_and_boundaries():
    rows = check_targets(_scores())
    assert [r.status for r in rows] == [PASS] * 7
    assert rows[0].measured == "30.00 mm" and "`lgd12`" in rows[0].detail
    assert rows[3].measured == "40.0 < 50.0; 50.0 < 60.0 mm"
    # thresholds are inclusive
    rows = check_targets(_scores(lgd12=("lgd_rnn", 12, 35.0, 15.0), lgd6=("lgd_rnn", 6, 45.0, 16.0)))
    assert [r.status for r in rows[:3]] == [PASS, PASS, PASS]
    rows = check_targets(_scores(lgd12=("lgd_rnn", 12, 35.01, 15.01), lgd6=("lgd_rnn", 6, 45.5, 16.0)))
    assert [r.status for r in rows[:3]] == [FAIL, FAIL, FAIL]
    # a 12-sensor LGD RNN that fails the thresholds but still beats the baselines
    assert [r.status for r in rows[3:]] == [PASS] * 4


def test_target_check_orderings_missing_models_and_empty_results():
    rows = check_targets(_scores(res6=("resnet", 6, 49.0, 18.0)))       # BiRNN 6 worse than ResNet 6
    assert rows[3].status == FAIL and rows[3].measured == "40.0 < 50.0; 50.0 >= 49.0 mm"
    assert [r.status for i, r in enumerate(rows) if i != 3] == [PASS] * 6
    rows = check_targets(_scores(opt12=("optimisation", 12, 29.0, 19.0)))  # the baseline beats LGD RNN 12
    assert rows[6].status == FAIL and rows[5].status == PASS
    rows = check_targets(_scores(res12=None, opt6=None, opt12=None, lgd6=None))
    assert [r.status for r in rows] == [PASS, PASS, NA, NA, NA, NA, NA]
    assert "resnet 12" in rows[4].detail and "lgd_rnn 6" in rows[3].detail
    rows = check_targets([ModelScore("lgd12", "lgd_rnn", 12, float("nan"), float("nan"), 0)])
    assert rows[0].status == NA and rows[1].status == NA                 # no frames: never PASS
    assert rows[0].measured == "-"


def test_target_check_compares_on_common_frames():
    scores = _scores(opt12=("optimisation", 12, 65.0, 19.0))
    scores = [ModelScore(s.label, s.kind, s.sensors, s.mpjpe_mm, s.mpjae_deg, 5 if s.label == "opt12" else 100)
              for s in scores]
    with pytest.raises(InputError, match="common frames"):
        check_targets(scores)
    # on the 5 common frames the baseline is better, whatever the overall numbers say
    pair = {("lgd12", "opt12"): (70.0, 65.0, 5)}
    rows = check_targets(scores, pair=lambda a, b: pair.get((a, b)) or _own(scores, a, b))
    assert rows[6].status == FAIL and rows[6].measured == "70.0 >= 65.0 mm" and "5 common frames" in rows[6].detail


def _own(scores, a, b):
    d = {s.label: s for s in scores}
    return d[a].mpjpe_mm, d[b].mpjpe_mm, d[a].frames


def _errors(frames, values):
    v = np.asarray(values, dtype=np.float64)[:, None].repeat(20, 1)
    return PoseErrors(mpjpe_mm=v, pa_mpjpe_mm=v, mpjae_deg=v[:, :15], jitter=None, gt_jitter=None,
                      frame_indices=np.asarray(frames, dtype=np.int64), total_frames=10)


def test_common_mpjpe_pools_the_shared_frames_only():
    a = SimpleNamespace(sequences=[SimpleNamespace(id="s1", errors={"avail": _errors([0, 1, 2, 3], [1, 2, 3, 4])}),
                                   SimpleNamespace(id="s2", errors={"avail": _errors([0, 5], [10, 20])})])
    b = SimpleNamespace(sequences=[SimpleNamespace(id="s1", errors={"avail": _errors([0, 2, 4], [7, 8, 9])}),
                                   SimpleNamespace(id="s3", errors={"avail": _errors([0], [100])})])
    ma, mb, n = common_mpjpe(a, b)
    assert n == 2 and ma == pytest.approx((1 + 3) / 2) and mb == pytest.approx((7 + 8) / 2)
    c = SimpleNamespace(sequences=[SimpleNamespace(id="s9", errors={"avail": _errors([0], [1])})])
    ma, mb, n = common_mpjpe(a, c)
    assert n == 0 and math.isnan(ma) and math.isnan(mb)


# -- tools/make_results.py -----------------------------------------------------------------------------------

def _make_results():
    spec = importlib.util.spec_from_file_location("make_results", Path(__file__).parent.parent / "tools" /
                                                  "make_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _targets_rows(text: str) -> list[list[str]]:
    block = text.split("## Targets", 1)[1].split("\n## ", 1)[0]
    return [[c.strip() for c in line.strip("|").split("|")] for line in block.splitlines()
            if re.match(r"\| \d+ \|", line)]


def test_make_results_targets_follow_the_computed_numbers(work, tmp_path, capsys, monkeypatch):
    mod = _make_results()
    ckpt = str(work["ckpt"])
    # the numbers the Targets table must show, computed independently
    est, _ = load_model(ckpt)
    seqs = load_sequences(work["data"])
    full = evaluate_model(est, seqs, protocol="deploy", max_frames=50).table("avail").overall
    lgd_on_0_25 = evaluate_model(est, seqs, protocol="deploy", max_frames=50, frame_stride=25)
    mpjpe, mpjae = full.mpjpe_mm.mean, full.mpjae_deg.mean
    # injected thresholds: the MPJPE one just above the measured value, the MPJAE one just below
    monkeypatch.setattr(targets, "MPJPE_MAX_LGD_RNN_12", math.ceil(mpjpe) + 1.0)
    monkeypatch.setattr(targets, "MPJAE_MAX_LGD_RNN_12", math.floor(mpjae) - 1.0)
    out = tmp_path / "docs" / "results.md"
    rc = mod.main([f"LGD 12={ckpt}", "lbfgs_12", "--ablation", f"Ours 6={ckpt}", "--denoise", f"2-stage 12={ckpt}",
                   "--frame-stride", "lbfgs_12=25", "--max-frames", "50", "--data", str(work["data"]),
                   "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0, err
    text = out.read_text()
    rows = _targets_rows(text)
    assert len(rows) == 7
    assert rows[0][1] == f"LGD RNN 12: MPJPE <= {math.ceil(mpjpe) + 1:g} mm"
    assert rows[0][2] == f"{mpjpe:.2f} mm" and rows[0][3] == "**PASS**"
    assert rows[1][2] == f"{mpjae:.2f} deg" and rows[1][3] == "**FAIL**"
    assert [r[3] for r in rows[2:6]] == [NA] * 4                   # no 6-sensor models, no BiRNN / ResNet
    # LGD RNN 12 vs the baseline on the frames both evaluated (0 and 25, where no sensor is missing)
    lgd_sub = lgd_on_0_25.table("avail").overall
    m = re.fullmatch(r"([\d.]+) (<|>=) ([\d.]+) mm", rows[6][2])
    assert m and m.group(1) == f"{lgd_sub.mpjpe_mm.mean:.1f}"
    assert rows[6][3] == ("**PASS**" if m.group(2) == "<" else "**FAIL**")
    assert f"{lgd_sub.frames} common frames" in rows[6][4]
    # the other sections, deploy only by default, and the commands that reproduce them
    assert "## Protocol `deploy`" in text and "## Protocol `paper`" not in text
    assert "--model lbfgs_12 --frame-stride 25 --max-frames 50" in text
    assert "every 25th frame computed and evaluated" in text
    assert "| Ours 6 |" in text and "35.4±21.3" in text                     # Table 7 row with the paper's numbers
    assert "| frames | LGD 12 | 2-stage 12 |" in text                      # Table 10: main LGD RNN 12 vs 2-stage
    pngs = sorted((tmp_path / "docs" / "img" / "results" / "deploy").glob("*.png"))
    assert len(pngs) == 3


def test_make_results_bad_arguments(work, tmp_path, capsys):
    mod = _make_results()
    base = ["--data", str(work["data"]), "--out", str(tmp_path / "x.md")]
    assert mod.main(["a=lbfgs_6", "a=lbfgs_12", *base]) == 2
    assert "label 'a' names two models" in capsys.readouterr().err
    assert mod.main(["lbfgs_6", "--frame-stride", "nobody=3", *base]) == 2
    assert "no model labelled 'nobody'" in capsys.readouterr().err
    assert mod.main(["lbfgs_6", "--frame-stride", "0", *base]) == 2
    assert mod.main(["no_such_model", *base]) == 1
    assert not (tmp_path / "x.md").exists()
    assert mod.parse_spec("A B=runs/x", "main") == mod.ModelSpec("A B", "runs/x", "main")
    assert mod.parse_spec("runs/x/checkpoints/best", "main").label == "x"
