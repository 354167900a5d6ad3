"""Model configs, parameter counts, the Estimator interface, losses and the LGD gradient."""
import numpy as np
import pytest
import torch

from empose_core.data.windows import DataConfig, MotionClipData, WindowSynthesizer
from empose_core.errors import InputError
from empose_core.models import (Estimator, LossConfig, ModelConfig, baseline_loss, build_estimator, build_model,
                                count_parameters, estimator_loss, lgd_loss)
from empose_core.models.lgd import reconstruction_loss
from empose_core.models.losses import sequence_mean
from empose_core.train.trainer import load_experiment_config

SMALL = {
    "lgd_rnn": dict(rnn_hidden=24, hidden=24, num_blocks=1),
    "lgd": dict(hidden=24, num_blocks=1),
    "birnn": dict(hidden=16, shape_hidden=16),
    "resnet": dict(hidden=32, num_layers=2, shape_hidden=16),
}


def smooth_clips(n=2, frames=90, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None] / 60.0
    clips = []
    for i in range(n):
        amp, freq, ph = rng.uniform(0, 0.4, 66), rng.uniform(0.2, 1.5, 66), rng.uniform(0, 6.3, 66)
        poses = (amp * np.sin(2 * np.pi * freq * t + ph)).astype(np.float32)
        trans = np.concatenate([0.2 * np.sin(t), 0 * t, 0.1 * t], 1).astype(np.float32)
        clips.append(MotionClipData(poses, trans, rng.normal(0, 0.5, 10).astype(np.float32), f"c{i}", f"s{i}"))
    return clips


def fixed_batch(normalisation="deploy", window=8, batch=2, noise="none", seed=0):
    cfg = DataConfig(source="memory", window=window, batch_size=batch, noise=noise, normalisation=normalisation,
                     offset_subjects=3)
    return WindowSynthesizer(cfg, seed=seed, clips=smooth_clips()).batch()


@pytest.fixture(scope="module")
def batch():
    return fixed_batch()


# -- parameter counts --------------------------------------------------------------------------------

@pytest.mark.parametrize("name,count", [
    ("paper_lgd_rnn_6", 5_721_250), ("paper_lgd_rnn_12", 5_942_434), ("paper_lgd_6", 4_606_124),
    ("paper_resnet_6", 5_918_545), ("paper_birnn_6", 2_683_729)])
def test_reference_parameter_counts(name, count):
    """Reference-spec 5.2: the README's counts minus the 169 SMPL dummy parameters."""
    cfg = load_experiment_config(name)
    assert cfg.model.use_mask is False and cfg.model.normalisation == "paper"
    assert count_parameters(build_model(cfg.model)) == count


def test_mask_input_adds_exactly_its_weights():
    # 6 mask inputs: LSTM 4 * 512 * 6, and the first Linear of both iteration MLPs 512 * 6 each
    deploy = count_parameters(build_model(load_experiment_config("lgd_rnn_6").model))
    assert deploy - 5_721_250 == 4 * 512 * 6 + 2 * 512 * 6


def test_estimator_state_dict_holds_only_the_network():
    est = Estimator(ModelConfig(**SMALL["lgd_rnn"]))
    keys = list(est.state_dict())
    assert keys and all(k.startswith("net.") for k in keys)
    assert est.num_parameters == count_parameters(est.net)


def test_model_config_errors():
    with pytest.raises(InputError, match="model.kind"):
        ModelConfig(kind="transformer")
    with pytest.raises(InputError, match="model.sensors"):
        ModelConfig(sensors="7")
    with pytest.raises(InputError, match="model.output"):
        ModelConfig(output="6d")
    with pytest.raises(InputError, match="no input"):
        ModelConfig(use_positions=False, use_orientations=False)
    with pytest.raises(InputError, match="mlp_dropout"):
        ModelConfig(mlp_dropout=1.5)


# -- the Estimator interface ------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["lgd_rnn", "lgd", "birnn", "resnet"])
def test_forward_shapes_for_every_kind(kind, batch):
    torch.manual_seed(0)
    est = Estimator(ModelConfig(kind=kind, **SMALL[kind])).eval()
    out = est(batch)
    n, t = batch["pose"].shape[:2]
    assert out["theta"].shape == (n, t, 66) and out["beta"].shape == (n, t, 10)
    assert out["joints"].shape == (n, t, 22, 3) and out["pelvis"].shape == (n, t, 3)
    assert len(out["history"]) == (3 if kind.startswith("lgd") else 1)
    assert out["history"][-1]["positions"].shape == (n, t, 6, 3)
    assert torch.isfinite(out["theta"]).all()
    # shape is averaged over the window
    assert torch.allclose(out["beta"], out["beta"][:, :1].expand_as(out["beta"]), atol=1e-6)


@pytest.mark.parametrize("kind", ["lgd_rnn", "resnet"])
def test_six_sensor_subset_taken_from_twelve(kind, batch):
    torch.manual_seed(1)
    est = Estimator(ModelConfig(kind=kind, **SMALL[kind])).eval()
    idx = torch.tensor(est.active)
    assert est.active == (0, 1, 2, 6, 7, 11)
    sub = dict(batch, positions=batch["positions"][:, :, idx], rotations=batch["rotations"][:, :, idx],
               mask=batch["mask"][:, :, idx])
    a, b = est(batch), est(sub)
    assert torch.allclose(a["theta"], b["theta"], atol=1e-6)
    # a sensor outside the 6 does not matter to a 6-sensor model
    other = dict(batch, positions=batch["positions"].clone())
    other["positions"][:, :, 3] += 1.0
    assert torch.allclose(est(other)["theta"], a["theta"], atol=1e-6)


def test_masked_sensors_are_ignored_and_nan_in_valid_sensor_rejected(batch):
    torch.manual_seed(2)
    est = Estimator(ModelConfig(**SMALL["lgd_rnn"])).eval()
    mask = batch["mask"].clone()
    mask[:, 3:, 1] = False
    clean = dict(batch, mask=mask)
    garbage = dict(clean, positions=batch["positions"].clone(), rotations=batch["rotations"].clone())
    garbage["positions"][:, 3:, 1] = float("nan")
    garbage["rotations"][:, 3:, 1] = 7.0
    assert torch.equal(est(clean)["theta"], est(garbage)["theta"])
    bad = dict(batch, positions=batch["positions"].clone())
    bad["positions"][0, 0, 0, 0] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        est(bad)
    with pytest.raises(InputError, match="positions"):
        est({"rotations": batch["rotations"]})
    with pytest.raises(InputError, match="sensors"):
        est(dict(batch, positions=batch["positions"][:, :, :5], rotations=batch["rotations"][:, :, :5],
                 mask=batch["mask"][:, :, :5]))


def test_mask_input_tells_missing_from_origin(batch):
    est = Estimator(ModelConfig(**SMALL["lgd_rnn"]))
    x = est.prepare(batch)["x"]
    assert x.shape[-1] == 6 * 13
    mask = batch["mask"].clone()
    mask[0, 0, 2] = False  # sensor 2 of the 12 is active sensor 2 of the 6
    x2 = est.prepare(dict(batch, mask=mask))["x"]
    assert x2[0, 0, 72 + 2] == 0 and x[0, 0, 72 + 2] == 1
    assert torch.all(x2[0, 0, 6:9] == 0)  # its position block is zero-filled


def test_lstm_state_carries_over_chunks(batch):
    """Without window shape averaging, two chunks with the carried state equal one pass."""
    torch.manual_seed(3)
    est = Estimator(ModelConfig(average_shape=False, **SMALL["lgd_rnn"])).eval()
    full = est(batch)
    first = est({k: (v[:, :4] if v.dim() > 1 and v.shape[1] == 8 else v) for k, v in batch.items()})
    second = est({k: (v[:, 4:] if v.dim() > 1 and v.shape[1] == 8 else v) for k, v in batch.items()},
                 state=first["state"])
    both = torch.cat([first["theta"], second["theta"]], 1)
    assert torch.allclose(both, full["theta"], atol=1e-5)
    fresh = est({k: (v[:, 4:] if v.dim() > 1 and v.shape[1] == 8 else v) for k, v in batch.items()})
    assert not torch.allclose(fresh["theta"], full["theta"][:, 4:], atol=1e-5)


def test_double_precision_rebinds_body_model(batch):
    est = Estimator(ModelConfig(**SMALL["lgd_rnn"])).double().eval()
    assert est.body_model.dtype == torch.float64
    b64 = {k: (v.double() if v.is_floating_point() else v) for k, v in batch.items()}
    assert est(b64)["joints"].dtype == torch.float64


# -- training signal --------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["lgd_rnn", "lgd", "birnn", "resnet"])
def test_a_few_steps_on_a_fixed_batch_reduce_the_loss(kind, batch):
    torch.manual_seed(4)
    est = build_estimator(ModelConfig(kind=kind, **SMALL[kind])).train()
    opt = torch.optim.Adam(est.parameters(), lr=2e-3)
    lc = LossConfig() if kind.startswith("lgd") else LossConfig(1.0, 1.0, 10.0, 0.0)
    losses = []
    for _ in range(6):
        opt.zero_grad()
        loss = estimator_loss(est, est(batch), batch, lc)["total"]
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.9 * losses[0], losses


def test_lgd_gradient_input_matches_finite_differences():
    """g = dL_r/d(theta, beta) fed to the LGD MLPs equals central differences of L_r (float64)."""
    torch.manual_seed(5)
    b = fixed_batch(noise="default", window=4, batch=1, seed=2)
    b = {k: (v.double() if v.is_floating_point() else v) for k, v in b.items()}
    est = Estimator(ModelConfig(**SMALL["lgd_rnn"])).double().eval()
    seen = []
    est.net.pose_iter.register_forward_pre_hook(lambda m, args: seen.append(args[0].detach().clone()))
    est(b)
    z = seen[0]  # first LGD step: z = [x, theta, beta, g_theta, g_beta]
    d = est.prepare(b)
    dx = d["x"].shape[-1]
    theta, beta = z[:, dx:dx + 66], z[:, dx + 66:dx + 76]
    g = z[:, dx + 76:]
    rows = theta.shape[0]
    pos, rot, mask = (d[k].reshape(rows, *d[k].shape[2:]) for k in ("positions", "rotations", "mask"))
    off_t = d["offset_t"][:, None].expand(1, 4, 12, 3).reshape(rows, 12, 3)
    off_r = d["offset_r"][:, None].expand(1, 4, 12, 3, 3).reshape(rows, 12, 3, 3)

    def loss(params):
        p, r, _, _ = est.renderer(params[:, :66], params[:, 66:], off_t, off_r)
        return float(reconstruction_loss(pos, rot, p, r, mask).sum())

    omega = torch.cat([theta, beta], 1)
    fd = torch.zeros_like(omega)
    eps = 1e-6
    for i in range(rows):
        for j in range(76):
            hi, lo = omega.clone(), omega.clone()
            hi[i, j] += eps
            lo[i, j] -= eps
            fd[i, j] = (loss(hi) - loss(lo)) / (2 * eps)
    assert float(g.abs().max()) > 1e-2  # a real signal
    torch.testing.assert_close(g, fd, rtol=1e-5, atol=1e-6)


# -- losses -----------------------------------------------------------------------------------------

def test_sequence_mean_respects_frame_validity():
    per = torch.tensor([[1.0, 3.0, 100.0], [2.0, 2.0, 2.0]])
    valid = torch.tensor([[True, True, False], [True, True, True]])
    assert float(sequence_mean(per, valid)) == pytest.approx((2.0 + 2.0) / 2)
    none = torch.zeros(2, 3, dtype=torch.bool)
    assert float(sequence_mean(per, none)) == 0.0


def _fake_output(n=2, t=3, m=6, hist=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    inputs = {"x": r(n, t, 5), "positions": r(n, t, m, 3), "rotations": r(n, t, m, 3, 3),
              "mask": torch.ones(n, t, m, dtype=torch.bool), "frame_valid": torch.ones(n, t, dtype=torch.bool)}
    history = [{"theta": r(n, t, 66), "beta": r(n, t, 10), "positions": r(n, t, m, 3),
                "rotations": r(n, t, m, 3, 3), "joints": r(n, t, 22, 3)} for _ in range(hist)]
    out = {"inputs": inputs, "history": history, "theta": history[-1]["theta"], "beta": history[-1]["beta"],
           "joints": history[-1]["joints"]}
    batch = {"pose": r(n, t, 66), "betas": r(n, 10), "joints": r(n, t, 22, 3)}
    return out, batch


def test_lgd_loss_formula_and_leaked_term():
    out, batch = _fake_output()
    cfg = LossConfig(pose_weight=10.0, shape_weight=1.0, fk_weight=0.1, recon_weight=0.01)
    res = lgd_loss(out, batch, cfg)
    inp = out["inputs"]
    pose = np.mean([float((h["theta"] - batch["pose"]).abs().mean()) for h in out["history"]])
    shape = np.mean([float((h["beta"] - batch["betas"][:, None]).abs().mean()) for h in out["history"]])
    fk = float((out["history"][-1]["joints"] - batch["joints"]).norm(dim=-1).sum(-1).mean())
    recs = [float(((inp["positions"] - h["positions"]).norm(dim=-1).sum(-1)
                   + (inp["rotations"] - h["rotations"]).flatten(-2).norm(dim=-1).sum(-1)).mean())
            for h in out["history"]]
    want = 10 * pose + 1 * shape + 0.01 * np.mean(recs) + 0.1 * fk
    assert float(res["total"]) == pytest.approx(want, rel=1e-5)
    assert float(res["fk"]) == pytest.approx(fk, rel=1e-5)
    leaked = lgd_loss(out, batch, cfg, leaked_recon=True)
    assert float(leaked["total"]) - float(res["total"]) == pytest.approx(recs[0] + recs[1], rel=1e-5)


def test_loss_ignores_invalid_frames_and_missing_sensors():
    out, batch = _fake_output()
    out["inputs"]["frame_valid"][0, 2] = False
    out["inputs"]["mask"][1, :, 3] = False
    cfg = LossConfig()
    base = lgd_loss(out, batch, cfg, leaked_recon=True)
    out2, batch2 = _fake_output()
    out2["inputs"]["frame_valid"], out2["inputs"]["mask"] = out["inputs"]["frame_valid"], out["inputs"]["mask"]
    batch2["pose"][0, 2] += 5.0
    batch2["joints"][0, 2] += 5.0
    out2["inputs"]["positions"][1, :, 3] += 5.0
    out2["inputs"]["positions"][0, 2] += 5.0
    again = lgd_loss(out2, batch2, cfg, leaked_recon=True)
    assert float(again["total"]) == pytest.approx(float(base["total"]), rel=1e-6)
    batch2["pose"][0, 1] += 5.0  # a valid frame does count
    assert float(lgd_loss(out2, batch2, cfg, leaked_recon=True)["total"]) > float(base["total"]) + 1.0


def test_baseline_loss_formula():
    out, batch = _fake_output(hist=1)
    res = baseline_loss(out, batch, LossConfig(1.0, 1.0, 10.0, 0.0))
    d2 = (out["theta"] - batch["pose"]) ** 2
    body, root = float(d2[..., 3:].sum(-1).mean()), float(d2[..., :3].sum(-1).mean())
    shape = float((out["beta"] - batch["betas"][:, None]).abs().mean())
    fk = float((out["joints"] - batch["joints"]).norm(dim=-1).sum(-1).mean())
    assert float(res["total"]) == pytest.approx(body + root + shape + 10 * fk, rel=1e-5)
    assert float(res["pose_root"]) == pytest.approx(root, rel=1e-5)
