"""empose import-reference: a released EM-POSE model folder (model.pth + config.json) -> an empose checkpoint.

The reference network is rebuilt here with plain torch.nn in the reference's key layout
(reference-spec 5: ``rnn`` LSTM, ``pose_net_init``/``shape_net_init`` Linear, ``pose_net_iter``/
``shape_net_iter`` MLPs of Linear+BN+PReLU blocks, plus the embedded SMPL-H placeholders and buffers),
and the converted model is compared with a direct computation of LGD on the original modules.
"""
import json
import os

import pytest
import torch
from torch import nn

from empose_core.cli.main import main
from empose_core.errors import ModelFileError, UnsafePickleError
from empose_core.models import load_checkpoint
from empose_core.models.reference_import import (import_reference, load_reference, read_reference_state,
                                                 reference_model_config)

from test_models import fixed_batch


# -- the reference's module structure ------------------------------------------------------------------

def _dense(n_in, n_out, bn=True):
    return [nn.Linear(n_in, n_out)] + ([nn.BatchNorm1d(n_out)] if bn else []) + [nn.PReLU(), nn.Dropout(0.0)]


class RefLinearLayers(nn.Module):
    def __init__(self, h, bn=True):
        super().__init__()
        self.layers = nn.Sequential(*_dense(h, h, bn), *_dense(h, h, bn))

    def forward(self, x):
        return self.layers(x)


class RefMLP(nn.Module):
    def __init__(self, n_in, n_out, h, num_layers, bn=True):
        super().__init__()
        self.input_to_hidden = nn.Sequential(*_dense(n_in, h, bn))
        self.hidden = nn.Sequential(*[RefLinearLayers(h, bn) for _ in range(num_layers)])
        self.hidden_to_output = nn.Linear(h, n_out)

    def forward(self, x):
        return self.hidden_to_output(self.hidden(self.input_to_hidden(x)))


class RefRNNLayer(nn.Module):
    def __init__(self, d, h, num_layers):
        super().__init__()
        self.rnn = nn.LSTM(d, h, num_layers)  # time-major, as the reference's packed sequences

    def forward(self, x):
        return self.rnn(x.transpose(0, 1))[0].transpose(0, 1)


class SmplStub(nn.Module):
    """The body model the reference embeds: 169 placeholder parameters and (here: tiny) buffers."""

    def __init__(self):
        super().__init__()
        for name, n in (("trans", 3), ("root_orient", 3), ("pose_body", 63), ("pose_hand", 90), ("betas", 10)):
            self.register_parameter(name, nn.Parameter(torch.zeros(1, n)))
        self.register_buffer("v_template", torch.randn(20, 3))
        self.register_buffer("shapedirs", torch.randn(20, 3, 10))
        self.register_buffer("J_regressor", torch.rand(52, 20))
        self.register_buffer("weights", torch.rand(20, 52))
        self.register_buffer("kintree_table", torch.zeros(2, 52, dtype=torch.long))
        self.register_buffer("f", torch.zeros(10, 3, dtype=torch.long))


class SmplLayer(nn.Module):
    def __init__(self):
        super().__init__()
        self.bm = SmplStub()


class RefLGD(nn.Module):
    def __init__(self, d, rnn_h, rnn_layers, h, num_layers, use_rnn=True):
        super().__init__()
        self.smpl_model = SmplLayer()
        d_it = d + 2 * 76
        if use_rnn:
            self.rnn = RefRNNLayer(d, rnn_h, rnn_layers)
            self.pose_net_init = nn.Linear(rnn_h, 66)
            self.shape_net_init = nn.Linear(rnn_h, 10)
        else:
            self.pose_net_init = RefMLP(d, 66, h, num_layers)
            self.shape_net_init = RefMLP(d, 10, h, num_layers)
        self.pose_net_iter = RefMLP(d_it, 66, h, num_layers)
        self.shape_net_iter = RefMLP(d_it, 10, h, num_layers)
        self.use_rnn = use_rnn


def _randomise(model, seed=0):
    g = torch.Generator().manual_seed(seed)
    for name, p in model.named_parameters():
        if "smpl" not in name:
            p.data = 0.1 * torch.randn(p.shape, generator=g)
    for mod in model.modules():
        if isinstance(mod, nn.BatchNorm1d):
            mod.running_mean = 0.1 * torch.randn(mod.num_features, generator=g)
            mod.running_var = torch.rand(mod.num_features, generator=g) + 0.5
            mod.num_batches_tracked.fill_(123)
    return model.eval()


def _flags(n_markers=6, h=32, layers=1, rnn_h=24, iterations=2, rnn_init=True, **extra):
    d = 12 * n_markers
    flags = {"m_type": "ief", "m_hidden_size": h, "m_num_layers": layers, "m_num_iterations": iterations,
             "window_size": 32, "use_marker_pos": True, "use_marker_ori": True, "use_real_offsets": True,
             "offset_noise_level": 0, "m_average_shape": True, "m_use_gradient": True, "eval_every": 700,
             "n_epochs": 50, "m_reprojection_loss_weight": 0.01, "eval_window_size": 256, "m_rnn_init": rnn_init,
             "m_rnn_hidden_size": rnn_h, "m_rnn_num_layers": 2, "lr": 0.0005, "n_markers": n_markers,
             "m_pose_loss_weight": 10.0, "m_fk_loss": 0.1, "bs_train": 12, "bs_eval": 12, "experiment_id": 1615631737,
             "m_shape_hidden_size": "256", "input_size": d, "pose_size": 66, "shape_size": 10,
             "input_iter_size": d + 152}
    flags.update(extra)
    return flags


def write_reference(folder, model=None, flags=None, seed=0):
    folder.mkdir(parents=True, exist_ok=True)
    flags = flags or _flags()
    if model is None:
        model = _randomise(RefLGD(12 * flags["n_markers"], flags["m_rnn_hidden_size"], flags["m_rnn_num_layers"],
                                  flags["m_hidden_size"], flags["m_num_layers"], flags["m_rnn_init"]), seed)
    torch.save(model.state_dict(), folder / "model.pth")
    (folder / "config.json").write_text(json.dumps(flags))
    return model


def reference_lgd(ref, est, batch, iterations=2, step=0.1):
    """LGD computed directly with the reference's modules (the oracle)."""
    inp = est.prepare(batch)
    x = inp["x"]
    n, t = x.shape[:2]
    if ref.use_rnn:
        h = ref.rnn(x)
        theta, beta = ref.pose_net_init(h), ref.shape_net_init(h)
    else:
        theta, beta = ref.pose_net_init(x.reshape(n * t, -1)), ref.shape_net_init(x.reshape(n * t, -1))
    theta = theta.reshape(n * t, 66)
    beta = beta.reshape(n, t, 10).mean(1, keepdim=True).expand(n, t, 10).reshape(-1, 10)
    off_t = inp["offset_t"][:, None].expand(n, t, 12, 3).reshape(-1, 12, 3)
    off_r = inp["offset_r"][:, None].expand(n, t, 12, 3, 3).reshape(-1, 12, 3, 3)
    pos, rot = inp["positions"].reshape(n * t, -1, 3), inp["rotations"].reshape(n * t, -1, 3, 3)
    for _ in range(iterations):
        th, be = theta.detach().requires_grad_(), beta.detach().requires_grad_()
        p, r, _, _ = est.renderer(th, be, off_t, off_r)
        loss = ((pos - p) ** 2).sum(-1).sqrt().sum() + ((rot - r) ** 2).sum((-1, -2)).sqrt().sum()
        g_th, g_be = torch.autograd.grad(loss, [th, be])
        z = torch.cat([x.reshape(n * t, -1), th.detach(), be.detach(), g_th, g_be], -1)
        d_be = ref.shape_net_iter(z).reshape(n, t, 10).mean(1, keepdim=True).expand(n, t, 10).reshape(-1, 10)
        theta, beta = th.detach() + step * ref.pose_net_iter(z), be.detach() + step * d_be
    with torch.no_grad():
        joints = est.renderer(theta, beta, off_t, off_r)[2]
    return theta.detach().reshape(n, t, 66), beta.detach().reshape(n, t, 10), joints.reshape(n, t, -1, 3)


@pytest.fixture(scope="module")
def batch():
    return fixed_batch(normalisation="paper", window=6, batch=2)


# -- round trip --------------------------------------------------------------------------------------

def test_converted_lgd_rnn_matches_the_reference_computation(tmp_path, batch):
    ref = write_reference(tmp_path / "1615631737-IEF-test")
    path, report = import_reference(tmp_path / "1615631737-IEF-test", tmp_path / "ck")
    est, info = load_checkpoint(path)
    c = est.cfg
    assert (c.kind, c.sensors, c.normalisation, c.use_mask) == ("lgd_rnn", "6", "paper", False)
    assert (c.rnn_hidden, c.hidden, c.num_blocks, c.num_iterations, c.average_shape) == (24, 32, 1, 2, True)
    # every network tensor was copied exactly
    src = ref.state_dict()
    for s_key, d_key, _ in report.mapping:
        assert torch.equal(src[s_key], est.state_dict()[d_key]), (s_key, d_key)
    assert len(report.mapping) == len(est.state_dict())
    out = est(batch)
    theta, beta, joints = reference_lgd(ref, est, batch)
    assert torch.allclose(out["theta"], theta, atol=1e-5, rtol=1e-4)
    assert torch.allclose(out["beta"], beta, atol=1e-5, rtol=1e-4)
    assert torch.allclose(out["joints"], joints, atol=1e-5)
    assert float(out["theta"].abs().max()) > 0.05  # not a trivially zero network
    assert info["training"]["experiment_id"] == 1615631737
    assert info["config"]["reference_config"]["m_pose_loss_weight"] == 10.0


def test_body_model_is_dropped_and_reported(tmp_path):
    write_reference(tmp_path / "m")
    path, report = import_reference(tmp_path / "m", tmp_path / "ck")
    assert report.dropped_parameters == 169
    assert sorted(k.rsplit(".", 1)[-1] for k in report.dropped) == sorted(
        ["trans", "root_orient", "pose_body", "pose_hand", "betas", "v_template", "shapedirs", "J_regressor",
         "weights", "kintree_table", "f"])
    est, _ = load_checkpoint(path)
    assert not any("smpl" in k or "v_template" in k for k in est.state_dict())
    assert report.dropped_buffer_bytes > 0


def test_lgd_without_rnn_round_trip(tmp_path, batch):
    flags = _flags(rnn_init=False)
    ref = write_reference(tmp_path / "m", flags=flags, seed=3)
    est, report, _ = load_reference(tmp_path / "m")
    assert est.cfg.kind == "lgd"
    theta, _, _ = reference_lgd(ref, est, batch)
    assert torch.allclose(est(batch)["theta"], theta, atol=1e-5, rtol=1e-4)


def test_full_size_lgd_rnn_6_parameter_count(tmp_path):
    """Reference-spec 5.2: 5,721,250 network parameters + 169 SMPL placeholders = the README's 5,721,419."""
    flags = _flags(h=512, layers=2, rnn_h=512)
    ref = write_reference(tmp_path / "m", flags=flags)
    assert sum(p.numel() for p in ref.parameters()) == 5_721_419
    est, report, _ = load_reference(tmp_path / "m")
    assert est.num_parameters == report.parameter_count == 5_721_250


def test_state_dict_inside_a_container_and_dataparallel_prefix(tmp_path):
    ref = _randomise(RefLGD(72, 24, 2, 32, 1))
    (tmp_path / "m").mkdir()
    state = {f"module.{k}": v for k, v in ref.state_dict().items()}
    torch.save({"model_state_dict": state, "iteration": 5, "best_loss": 1.5}, tmp_path / "m" / "model.pth")
    (tmp_path / "m" / "config.json").write_text(json.dumps(_flags()))
    est, report, _ = load_reference(tmp_path / "m")
    assert torch.equal(est.state_dict()["net.pose_init.weight"], ref.pose_net_init.weight.detach())


# -- refusing bad inputs -------------------------------------------------------------------------------

class Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_malicious_pickle_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "config.json").write_text(json.dumps(_flags()))
    torch.save({"rnn.rnn.weight_ih_l0": torch.zeros(2), "payload": Evil(marker)}, tmp_path / "m" / "model.pth")
    with pytest.raises(UnsafePickleError, match=r"model\.pth: refused.*(GLOBAL|nsupported).*weights_only"):
        import_reference(tmp_path / "m", tmp_path / "ck")
    assert not marker.exists()
    assert not (tmp_path / "ck").exists()
    assert main(["import-reference", str(tmp_path / "m"), "--out", str(tmp_path / "ck")]) == 2
    assert not marker.exists()


def test_missing_files_and_garbage(tmp_path, capsys):
    (tmp_path / "m").mkdir()
    with pytest.raises(ModelFileError, match=r"config\.json: missing"):
        import_reference(tmp_path / "m")
    (tmp_path / "m" / "config.json").write_text(json.dumps(_flags()))
    with pytest.raises(ModelFileError, match=r"model\.pth: missing"):
        import_reference(tmp_path / "m")
    (tmp_path / "m" / "model.pth").write_bytes(b"not a torch file at all")
    with pytest.raises(ModelFileError, match=r"model\.pth: not a readable PyTorch file"):
        read_reference_state(tmp_path / "m" / "model.pth")
    (tmp_path / "m" / "config.json").write_text("{not json")
    assert main(["import-reference", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "config.json: not valid JSON" in err and len(err.strip().splitlines()) == 1
    assert main(["import-reference", str(tmp_path / "nope")]) == 2


def test_wrong_shapes_are_reported(tmp_path, capsys):
    ref = _randomise(RefLGD(72, 24, 2, 32, 1))
    state = ref.state_dict()
    state["pose_net_iter.hidden_to_output.weight"] = torch.zeros(66, 31)
    (tmp_path / "m").mkdir()
    torch.save(state, tmp_path / "m" / "model.pth")
    (tmp_path / "m" / "config.json").write_text(json.dumps(_flags()))
    with pytest.raises(ModelFileError, match=r"pose_net_iter.*hidden_to_output\.weight.*\(66, 31\).*\(66, 32\)"):
        load_reference(tmp_path / "m")
    # config.json says 12 sensors but the weights are for 6
    (tmp_path / "m" / "config.json").write_text(json.dumps(_flags(n_markers=12)))
    torch.save(ref.state_dict(), tmp_path / "m" / "model.pth")
    assert main(["import-reference", str(tmp_path / "m"), "--out", str(tmp_path / "ck")]) == 2
    assert "shape" in capsys.readouterr().err
    assert not (tmp_path / "ck").exists()


def test_unmapped_and_missing_keys_are_reported(tmp_path):
    ref = _randomise(RefLGD(72, 24, 2, 32, 1))
    state = dict(ref.state_dict())
    state["extra_head.weight"] = torch.zeros(3, 3)
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "config.json").write_text(json.dumps(_flags()))
    torch.save(state, tmp_path / "m" / "model.pth")
    with pytest.raises(ModelFileError, match=r"unmapped keys in the file: extra_head\.weight"):
        load_reference(tmp_path / "m")
    state = {k: v for k, v in ref.state_dict().items() if not k.startswith("shape_net_init")}
    torch.save(state, tmp_path / "m" / "model.pth")
    with pytest.raises(ModelFileError, match=r"no keys under 'shape_net_init'"):
        load_reference(tmp_path / "m")
    # the number of hidden layers differs from m_num_layers
    (tmp_path / "m" / "config.json").write_text(json.dumps(_flags(layers=2)))
    torch.save(ref.state_dict(), tmp_path / "m" / "model.pth")
    with pytest.raises(ModelFileError, match=r"pose_net_iter: .*linear module\(s\) in the file"):
        load_reference(tmp_path / "m")


@pytest.mark.parametrize("extra,pattern", [
    ({"m_transformer_heads": 4}, r"unknown architecture flag\(s\) \['m_transformer_heads'\]"),
    ({"m_type": "transformer"}, r"'m_type' = 'transformer' is unknown"),
    ({"n_markers": 7}, r"'n_markers' = 7"),
    ({"m_skip_connections": True}, r"'m_skip_connections' = true is not supported"),
    ({"m_learn_init_state": True}, r"'m_learn_init_state' = true is not supported"),
    ({"m_rnn_bidirectional": True}, r"'m_rnn_bidirectional' = true.*broken"),
    ({"use_marker_nor": True}, r"'use_marker_nor' = true is not supported"),
    ({"input_size": 144}, r"input_size = 144 .* is 72"),
    ({"input_iter_size": 200}, r"input_iter_size = 200 .* is 224"),
    ({"m_hidden_size": "wide"}, r"'m_hidden_size' must be an integer"),
])
def test_bad_flags_give_model_file_error(extra, pattern):
    with pytest.raises(ModelFileError, match=r"x/config\.json: (flag )?" + pattern):
        reference_model_config(_flags(**extra), "x/config.json")


def test_flag_mapping_of_the_baselines():
    cfg, training, ignored, notes = reference_model_config(
        {"m_type": "rnn", "m_bidirectional": True, "m_hidden_size": 256, "m_num_layers": 2, "n_markers": 12,
         "use_marker_pos": True, "use_marker_ori": True, "m_estimate_shape": True, "m_shape_hidden_size": "256",
         "lr": 5e-4, "some_new_option": 1})
    assert (cfg.kind, cfg.sensors, cfg.bidirectional, cfg.hidden, cfg.shape_hidden) == ("birnn", "12", True, 256, 256)
    assert ignored == ["some_new_option"] and training["lr"] == 5e-4 and not notes
    cfg, _, _, notes = reference_model_config({"m_type": "resnet", "m_hidden_size": 1024, "m_num_layers": 5,
                                               "n_markers": 6, "use_marker_pos": True, "use_marker_ori": False})
    assert (cfg.kind, cfg.num_layers, cfg.use_orientations) == ("resnet", 5, False)
    assert any("does not estimate shape" in n for n in notes)


class RefBiRNN(nn.Module):
    def __init__(self, d, h):
        super().__init__()
        self.smpl = SmplLayer()
        self.rnn_layer = RefRNNLayer(d, h, 2)
        self.rnn_layer.rnn = nn.LSTM(d, h, 2, bidirectional=True)
        self.to_pose = nn.Linear(2 * h, 66)
        self.shape_net = nn.Sequential(nn.Linear(2 * h, 16), nn.PReLU(), nn.Linear(16, 16), nn.PReLU(),
                                       nn.Linear(16, 16), nn.PReLU(), nn.Linear(16, 16), nn.PReLU(),
                                       nn.Linear(16, 16), nn.PReLU(), nn.Linear(16, 10))


def test_birnn_mapped_by_structure(tmp_path, batch):
    ref = _randomise(RefBiRNN(72, 16))
    (tmp_path / "m").mkdir()
    torch.save(ref.state_dict(), tmp_path / "m" / "model.pth")
    (tmp_path / "m" / "config.json").write_text(json.dumps(
        {"m_type": "rnn", "m_bidirectional": True, "m_hidden_size": 16, "m_num_layers": 2, "n_markers": 6,
         "use_marker_pos": True, "use_marker_ori": True, "m_estimate_shape": True, "m_shape_hidden_size": 16,
         "m_average_shape": True}))
    est, report, _ = load_reference(tmp_path / "m")
    x = est.prepare(batch)["x"]
    h = ref.rnn_layer(x)
    out = est(batch)
    assert torch.allclose(out["theta"], ref.to_pose(h), atol=1e-5)
    shape = ref.shape_net(h).mean(1, keepdim=True).expand(-1, x.shape[1], -1)
    assert torch.allclose(out["beta"], shape, atol=1e-5)


def test_cli_writes_a_loadable_checkpoint(tmp_path, capsys, batch):
    write_reference(tmp_path / "1615631737-IEF")
    assert main(["import-reference", str(tmp_path / "1615631737-IEF")]) == 0
    out = capsys.readouterr().out
    assert "lgd_rnn, 6 sensors" in out and "169 placeholder parameters" in out
    default = tmp_path / "1615631737-IEF-empose"
    est, info = load_checkpoint(default)
    assert est.cfg.kind == "lgd_rnn"
    # an existing output folder needs --force
    assert main(["import-reference", str(tmp_path / "1615631737-IEF")]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["import-reference", str(tmp_path / "1615631737-IEF"), "--force", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["dropped_parameters"] == 169


class RefResNet(nn.Module):
    def __init__(self, d, h, blocks, estimate_shape=True):
        super().__init__()
        self.smpl = SmplLayer()
        self.from_input = nn.Linear(d, h)
        self.res_blocks = nn.ModuleList([nn.Sequential(nn.Linear(h, h)) for _ in range(blocks)])
        self.to_output = nn.Linear(h, 66)
        if estimate_shape:
            self.shape_net = nn.Sequential(nn.Linear(h, 8), nn.PReLU(), *[m for _ in range(4) for m in
                                                                         (nn.Linear(8, 8), nn.PReLU())],
                                           nn.Linear(8, 10))

    def features(self, x):
        h = self.from_input(x)
        for b in self.res_blocks:
            h = torch.relu(b(h) + h)
        return h


@pytest.mark.parametrize("estimate_shape", [True, False])
def test_resnet_mapped_by_structure(tmp_path, batch, estimate_shape):
    ref = _randomise(RefResNet(72, 32, 3, estimate_shape))
    (tmp_path / "m").mkdir()
    torch.save(ref.state_dict(), tmp_path / "m" / "model.pth")
    (tmp_path / "m" / "config.json").write_text(json.dumps(
        {"m_type": "resnet", "m_hidden_size": 32, "m_num_layers": 3, "n_markers": 6, "use_marker_pos": True,
         "use_marker_ori": True, "m_estimate_shape": estimate_shape, "m_shape_hidden_size": 8,
         "m_average_shape": True}))
    est, report, _ = load_reference(tmp_path / "m")
    x = est.prepare(batch)["x"]
    h = ref.features(x)
    out = est(batch)
    assert torch.allclose(out["theta"], ref.to_output(h), atol=1e-5)
    if estimate_shape:
        assert torch.allclose(out["beta"], ref.shape_net(h).mean(1, keepdim=True).expand(-1, x.shape[1], -1),
                              atol=1e-5)
    else:
        assert torch.equal(out["beta"], torch.zeros_like(out["beta"]))
        assert any("does not estimate shape" in n for n in report.notes)
