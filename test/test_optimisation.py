"""The optimisation baseline (per-frame LBFGS + pose prior) and the pose prior itself."""
import json

import numpy as np
import pytest
import torch

from empose_core.data.windows import DataConfig, WindowSynthesizer
from empose_core.errors import InputError, ModelFileError
from empose_core.evaluate.metrics import pose_metrics
from empose_core.models.lgd import reconstruction_loss
from empose_core.models.optimisation import OptimisationBaseline, OptimisationConfig
from empose_core.models.prior import PosePrior, fit_gmm, load_pose_prior

FAST = dict(max_iter=15, first_frame_iter=60)


@pytest.fixture(scope="module")
def prior():
    return load_pose_prior()


@pytest.fixture(scope="module")
def synth():
    cfg = DataConfig(noise="none", offset_draw="mean", batch_size=1, window=4, pool_clips=1, clip_seconds=10,
                     normalisation="paper", actions=("arms",), seed=5)
    return WindowSynthesizer(cfg)


@pytest.fixture(scope="module")
def window(synth):
    return synth.batch()


def _model(synth, prior, **kw):
    return OptimisationBaseline(OptimisationConfig(**{"normalisation": "paper", **kw}), body_model=synth.body_model,
                                prior=prior)


# -- the prior -----------------------------------------------------------------------------------------

def test_prior_nll_is_lower_on_generated_motion_than_on_random_poses(prior):
    from empose_core.data.motion import generate_motion

    gen = torch.cat([torch.from_numpy(generate_motion(a, duration_s=6.0, seed=4321).poses.reshape(-1, 66)[::6, 3:])
                     for a in ("walking", "arms", "sitting")]).double()
    rand = torch.randn(500, 63, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 0.5
    nll_gen, nll_rand = prior.nll(gen), prior.nll(rand)
    assert nll_gen.shape == (gen.shape[0],) and torch.isfinite(nll_gen).all()
    assert float(nll_gen.mean()) < float(nll_rand.mean()) - 100.0
    assert float((nll_gen[:, None] < nll_rand[None]).double().mean()) > 0.99
    # the mean pose (z = 0) is far more likely than random poses too
    assert float(prior.nll(prior.decode(torch.zeros(63, dtype=torch.float64)))) < float(nll_rand.median())


def test_shipped_prior_files(prior):
    from empose_core.models.prior import DEFAULT_PRIOR_DIR

    meta = json.loads((DEFAULT_PRIOR_DIR / "config.json").read_text())
    assert meta["format"] == "empose-pose-prior" and meta["components"] == prior.num_components >= 1
    assert prior.means.shape == (prior.num_components, 63)
    assert abs(float(prior.weights.sum()) - 1.0) < 1e-9


def test_single_gaussian_regulariser_is_the_latent_norm():
    g = torch.Generator().manual_seed(1)
    a = torch.randn(63, 63, generator=g, dtype=torch.float64) * 0.1
    x = torch.randn(4000, 63, generator=g, dtype=torch.float64) @ a.T + 0.3
    p = fit_gmm(x, num_components=1, var_floor=1e-4)
    assert torch.allclose(p.means[0], x.mean(0), atol=1e-10)
    cov = torch.from_numpy(np.cov(x.numpy().T, bias=True)) + 1e-4 * torch.eye(63, dtype=torch.float64)
    assert torch.allclose(p.covariances[0], cov, atol=1e-10)
    y = x[:10]
    z = p.encode(y)
    assert torch.allclose(p.regulariser(y), (z * z).sum(-1), atol=1e-8)
    assert torch.allclose(p.decode(z), y, atol=1e-10)
    # NLL agrees with torch's MultivariateNormal
    mvn = torch.distributions.MultivariateNormal(p.means[0], p.covariances[0])
    assert torch.allclose(p.nll(y), -mvn.log_prob(y), atol=1e-8)


def test_em_recovers_a_two_component_mixture():
    g = torch.Generator().manual_seed(2)
    mu = torch.zeros(2, 63, dtype=torch.float64)
    mu[1, :5] = 2.0
    x = torch.cat([mu[0] + 0.1 * torch.randn(600, 63, generator=g, dtype=torch.float64),
                   mu[1] + 0.2 * torch.randn(1400, 63, generator=g, dtype=torch.float64)])
    p = fit_gmm(x, num_components=2, var_floor=1e-6, seed=0)
    order = torch.argsort(p.means[:, 0])
    assert torch.allclose(p.weights[order], torch.tensor([0.3, 0.7], dtype=torch.float64), atol=1e-3)
    assert torch.allclose(p.means[order], mu, atol=0.05)
    var = torch.diagonal(p.covariances[order], dim1=-2, dim2=-1).mean(-1)
    assert torch.allclose(var, torch.tensor([0.01, 0.04], dtype=torch.float64), rtol=0.1)


def test_prior_save_load_round_trip_and_errors(tmp_path, prior):
    prior.save(tmp_path / "p")
    back = load_pose_prior(tmp_path / "p")
    assert torch.equal(back.means, prior.means) and torch.equal(back.covariances, prior.covariances)
    x = torch.randn(3, 63, dtype=torch.float64)
    assert torch.allclose(back.nll(x), prior.nll(x))
    (tmp_path / "p" / "config.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(ModelFileError, match=r"config\.json: not a pose-prior config"):
        load_pose_prior(tmp_path / "p")
    with pytest.raises(ModelFileError, match=r"prior\.safetensors: missing|config\.json: missing"):
        load_pose_prior(tmp_path / "nothing")
    with pytest.raises(InputError, match=r"theta_body: expected \(\.\.\., 63\)"):
        prior.nll(torch.zeros(3, 66))


# -- the LBFGS fit ---------------------------------------------------------------------------------------

def _loss_at(model, window, theta, beta):
    inp = model.prepare(window)
    n, t, m = inp["mask"].shape
    p, r, _, _ = model.renderer(theta.reshape(-1, 66), beta.reshape(-1, 10),
                                inp["offset_t"][:, None].expand(n, t, 12, 3).reshape(-1, 12, 3),
                                inp["offset_r"][:, None].expand(n, t, 12, 3, 3).reshape(-1, 12, 3, 3))
    return reconstruction_loss(inp["positions"].reshape(-1, m, 3), inp["rotations"].reshape(-1, m, 3, 3), p, r,
                               inp["mask"].reshape(-1, m)).reshape(n, t)


def test_lbfgs_recovers_a_noise_free_window(synth, prior, window):
    model = _model(synth, prior, sensors="12")
    with torch.no_grad():  # evaluation code runs models under no_grad; the fit enables grad itself
        out = model(window)
    n, t = window["pose"].shape[:2]
    assert out["theta"].shape == (n, t, 66) and out["beta"].shape == (n, t, 10)
    assert out["joints"].shape == (n, t, 22, 3) and out["pelvis"].shape == (n, t, 3)
    start = torch.cat([torch.zeros(n, t, 3), prior.decode(torch.zeros(n, t, 63)).float()], -1)
    l0 = _loss_at(model, window, start, torch.zeros(n, t, 10))
    assert torch.allclose(out["loss"], _loss_at(model, window, out["theta"], out["beta"]), atol=1e-5)
    assert float(out["loss"].max()) < 0.1 * float(l0.min())
    e = pose_metrics(out["theta"][0], out["beta"][0], window["pose"][0], window["betas"][0], synth.body_model)
    s = e.summary()
    assert s["mpjae_deg"][0] < 4.0 and s["mpjpe_mm"][0] < 20.0  # a few degrees, a couple of cm
    e0 = pose_metrics(start[0], torch.zeros(10), window["pose"][0], window["betas"][0], synth.body_model).summary()
    assert e0["mpjae_deg"][0] > 3 * s["mpjae_deg"][0]
    # the joints are FK of the returned parameters
    fk = synth.body_model.forward_joints(out["theta"][0].reshape(t, 22, 3), out["beta"][0]).joints[:, :22]
    assert torch.allclose(out["joints"][0], fk, atol=1e-5)
    assert torch.equal(out["beta"][0, 0], out["beta"][0, -1])  # shape='sequence'


def test_masked_sensor_with_garbage_does_not_change_the_fit(synth, prior, window):
    model = _model(synth, prior, sensors="6", **FAST)
    w = {k: v[:, :2].clone() if k in ("positions", "rotations", "mask", "frame_valid", "pose") else v
         for k, v in window.items()}
    w["mask"][:, :, 2] = False                    # right lower arm (one of the 6)
    clean = model(w)
    bad = dict(w)
    bad["positions"] = w["positions"].clone()
    bad["rotations"] = w["rotations"].clone()
    bad["positions"][:, :, 2] = 50.0
    bad["rotations"][:, :, 2] = float("nan")
    garbage = model(bad)
    assert torch.equal(clean["theta"], garbage["theta"]) and torch.equal(clean["beta"], garbage["beta"])
    # ...whereas the same values on a valid sensor do change it
    bad["mask"] = w["mask"].clone()
    bad["mask"][:, :, 2] = True
    bad["rotations"][:, :, 2] = w["rotations"][:, :, 2]
    moved = model(bad)
    assert float((moved["theta"] - clean["theta"]).abs().max()) > 0.05


def test_frames_without_data_keep_the_previous_solution(synth, prior, window):
    model = _model(synth, prior, sensors="6", **FAST)
    w = {k: v[:, :3].clone() if k in ("positions", "rotations", "mask", "frame_valid", "pose") else v
         for k, v in window.items()}
    w["mask"][:, 1] = False
    out = model(w)
    assert torch.equal(out["theta"][:, 1], out["theta"][:, 0])
    assert not torch.equal(out["theta"][:, 2], out["theta"][:, 0])
    assert float(out["loss"][:, 1]) == 0.0


def test_state_carries_over_between_chunks(synth, prior, window):
    model = _model(synth, prior, sensors="6", **FAST)
    first = {k: v[:, :2] if v.dim() > 1 and v.shape[1] == 4 else v for k, v in window.items()}
    second = {k: v[:, 2:] if v.dim() > 1 and v.shape[1] == 4 else v for k, v in window.items()}
    a = model(first)
    assert isinstance(a["state"], tuple) and a["state"][0].shape == (1, 1, 3)   # nn.LSTM layout: batch on dim 1
    b = model(second, a["state"])
    fresh = model(second)
    assert torch.equal(b["beta"][0, 0], a["beta"][0, 0])        # the first chunk's shape is kept
    assert b["iterations"] < fresh["iterations"]                 # warm start: no shape fit, no fresh first frame
    with pytest.raises(InputError, match="state"):
        model(second, a["state"][:2])


def test_batch_mode_and_per_frame_shape_reduce_the_loss(synth, prior, window):
    start = torch.cat([torch.zeros(1, 4, 3), prior.decode(torch.zeros(1, 4, 63)).float()], -1)
    for kw in ({"warm_start": False}, {"shape": "frame"}):
        model = _model(synth, prior, sensors="12", **FAST, **kw)
        l0 = _loss_at(model, window, start, torch.zeros(1, 4, 10))
        out = model(window)
        assert float(out["loss"].max()) < 0.3 * float(l0.min()), kw
    assert not torch.equal(out["beta"][0, 0], out["beta"][0, -1])  # shape='frame': one beta per frame


def test_usable_where_an_estimator_is(synth, prior):
    model = _model(synth, prior)
    assert model.cfg.kind == "optimisation" and not model.cfg.is_lgd and model.num_parameters == 0
    assert model.body_model.device == torch.device("cpu")  # what the evaluation protocol uses
    assert model.active == (0, 1, 2, 6, 7, 11)
    assert model.summary()["parameters"] == 0
    with pytest.raises(InputError, match="positions"):
        model({"rotations": torch.zeros(1, 2, 12, 3, 3)})


@pytest.mark.parametrize("kw,pattern", [
    ({"shape": "window"}, "model.shape"), ({"kind": "lgd"}, "model.kind"), ({"rho1": -1.0}, "model.rho1"),
    ({"max_iter": 0}, "model.max_iter"), ({"sensors": "7"}, "model.sensors"),
    ({"use_positions": False, "use_orientations": False}, "no loss left")])
def test_config_errors(kw, pattern):
    with pytest.raises(InputError, match=pattern):
        OptimisationConfig(**kw)


def test_prior_input_validation():
    with pytest.raises(InputError, match="weights"):
        PosePrior(torch.ones(2), torch.zeros(3, 63), torch.eye(63).expand(3, 63, 63))
    with pytest.raises(InputError, match="not positive definite"):
        PosePrior(torch.ones(1), torch.zeros(1, 63), torch.zeros(1, 63, 63))
