"""Checkpoints: bit-exact round trip, float16 export, clear errors, shipped names, resume state."""
import json

import pytest
import torch

from empose_core.cli.main import main
from empose_core.errors import ModelFileError
from empose_core.models import Estimator, ModelConfig, load_checkpoint, save_checkpoint
from empose_core.models import checkpoint as ckpt_mod
from empose_core.models.checkpoint import (export_checkpoint, load_train_state, save_train_state,
                                           shipped_checkpoints)

from test_models import fixed_batch

SMALL = dict(rnn_hidden=24, hidden=24, num_blocks=1)


@pytest.fixture(scope="module")
def batch():
    return fixed_batch()


def _trained_estimator(batch, **kw):
    torch.manual_seed(0)
    est = Estimator(ModelConfig(**{**SMALL, **kw}))
    est.train()
    est(batch)  # moves the BatchNorm running statistics away from their initial values
    return est.eval()


def test_round_trip_is_bit_exact(tmp_path, batch):
    est = _trained_estimator(batch)
    path = save_checkpoint(tmp_path / "ck", est, training={"step": 7})
    assert sorted(p.name for p in path.iterdir()) == ["config.json", "model.safetensors"]
    loaded, info = load_checkpoint(path)
    a, b = est.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
    assert torch.equal(est(batch)["theta"], loaded(batch)["theta"])
    assert not loaded.training
    meta = json.loads((path / "config.json").read_text())
    assert meta["format"] == "empose-checkpoint" and meta["parameter_count"] == est.num_parameters
    assert meta["model"]["rnn_hidden"] == 24 and meta["training"]["step"] == 7
    assert meta["weights"]["dtype"] == "float32" and len(meta["weights"]["sha256"]) == 64
    assert info["path"] == str(path)


def test_float16_export_is_smaller_and_close(tmp_path, batch):
    est = _trained_estimator(batch)
    full = save_checkpoint(tmp_path / "full", est)
    half = export_checkpoint(full, tmp_path / "half", dtype="float16")
    size = lambda p: (p / "model.safetensors").stat().st_size  # noqa: E731
    assert size(half) < 0.6 * size(full)
    loaded, info = load_checkpoint(half)
    assert info["weights"]["dtype"] == "float16"
    assert all(v.dtype == torch.float32 for v in loaded.state_dict().values() if v.is_floating_point())
    ref, out = est(batch), loaded(batch)
    err = float((ref["theta"] - out["theta"]).abs().max())
    assert 0 < err < 5e-3  # float16 rounding, not a different model
    assert float((ref["joints"] - out["joints"]).abs().max()) < 5e-3


def test_corrupted_weights_give_model_file_error(tmp_path, batch):
    path = save_checkpoint(tmp_path / "ck", _trained_estimator(batch))
    w = path / "model.safetensors"
    raw = bytearray(w.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    w.write_bytes(bytes(raw))
    with pytest.raises(ModelFileError, match="model.safetensors.*sha256.*corrupted"):
        load_checkpoint(path)
    # without the checksum the garbled/truncated file itself is reported
    meta = json.loads((path / "config.json").read_text())
    meta["weights"]["sha256"] = None
    (path / "config.json").write_text(json.dumps(meta))
    w.write_bytes(bytes(raw[:40]))
    with pytest.raises(ModelFileError, match="model.safetensors: not a readable safetensors file"):
        load_checkpoint(path)


def test_missing_or_bad_config(tmp_path, batch):
    path = save_checkpoint(tmp_path / "ck", _trained_estimator(batch))
    (path / "config.json").write_text("{not json")
    with pytest.raises(ModelFileError, match="config.json: not valid JSON"):
        load_checkpoint(path)
    (path / "config.json").unlink()
    with pytest.raises(ModelFileError, match="config.json: missing"):
        load_checkpoint(path)
    with pytest.raises(ModelFileError, match="no shipped checkpoint"):
        load_checkpoint("no_such_model_name")


def test_weights_of_another_architecture(tmp_path, batch):
    path = save_checkpoint(tmp_path / "ck", _trained_estimator(batch))
    meta = json.loads((path / "config.json").read_text())
    meta["model"]["hidden"] = 32
    meta["model"]["use_mask"] = False
    (path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError) as info:
        load_checkpoint(path)
    msg = str(info.value)
    assert "model.safetensors" in msg and "do not fit the architecture" in msg
    assert "net.pose_iter.net.0.weight (24, 230) in the file vs (32, 224) expected" in msg
    meta["model"]["kind"] = "birnn"
    (path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="missing keys .*unexpected keys"):
        load_checkpoint(path)


def test_cli_reports_bad_checkpoint_in_one_line(tmp_path, batch, capsys):
    path = save_checkpoint(tmp_path / "ck", _trained_estimator(batch))
    assert main(["model", "info", "--checkpoint", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["parameters"] == info["parts"]["rnn"] + info["parts"]["pose_init"] + info["parts"]["shape_init"] \
        + info["parts"]["pose_iter"] + info["parts"]["shape_iter"]
    (path / "model.safetensors").write_bytes(b"garbage")
    assert main(["model", "info", "--checkpoint", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("empose: error: ") and "model.safetensors" in err
    assert "Traceback" not in err and err.count("\n") == 1


def test_shipped_name_resolves_to_assets_folder(tmp_path, batch, monkeypatch):
    monkeypatch.setattr(ckpt_mod, "SHIPPED_MODELS_DIR", tmp_path / "models")
    est = _trained_estimator(batch)
    save_checkpoint(tmp_path / "models" / "tiny_lgd", est)
    assert shipped_checkpoints() == ["tiny_lgd"]
    loaded, info = load_checkpoint("tiny_lgd")
    assert info["path"] == str(tmp_path / "models" / "tiny_lgd")
    assert torch.equal(loaded(batch)["theta"], est(batch)["theta"])


def test_default_shipped_location_is_package_data():
    from pathlib import Path

    assert ckpt_mod.SHIPPED_MODELS_DIR == Path(ckpt_mod.__file__).resolve().parent.parent / "assets" / "models"
    setup = (Path(ckpt_mod.__file__).resolve().parents[2] / "setup.py").read_text()
    assert "assets/models/*/*" in setup and "configs/*.yaml" in setup


def test_train_state_round_trip(tmp_path, batch):
    est = _trained_estimator(batch)
    path = save_checkpoint(tmp_path / "ck", est)
    opt = torch.optim.Adam(est.parameters(), lr=1e-3)
    est.train()
    est(batch)["theta"].sum().backward()
    opt.step()
    state = {"step": 3, "optimizer": opt.state_dict(), "rng": torch.get_rng_state(),
             "python": (3, (1, 2, 3), None), "nested": [{"a": torch.arange(4)}, None, 1.5, "x"]}
    save_train_state(path, state)
    back = load_train_state(path)
    assert back["step"] == 3 and back["python"] == (3, (1, 2, 3), None)
    assert torch.equal(back["rng"], state["rng"]) and torch.equal(back["nested"][0]["a"], torch.arange(4))
    assert back["nested"][1:] == [None, 1.5, "x"]
    opt2 = torch.optim.Adam(est.parameters(), lr=1e-3)
    opt2.load_state_dict(back["optimizer"])
    s1, s2 = opt.state_dict()["state"], opt2.state_dict()["state"]
    assert s1.keys() == s2.keys()
    for k in s1:
        for name in s1[k]:
            assert torch.equal(s1[k][name], s2[k][name])
    (path / "train_state.json").unlink()
    with pytest.raises(ModelFileError, match="not a resumable checkpoint"):
        load_train_state(path)


def test_cli_export_float16(tmp_path, batch, capsys):
    src = save_checkpoint(tmp_path / "src", _trained_estimator(batch))
    assert main(["model", "export", "--checkpoint", str(src), "--out", str(tmp_path / "dst"), "--float16"]) == 0
    assert "wrote" in capsys.readouterr().out
    meta = json.loads((tmp_path / "dst" / "config.json").read_text())
    assert meta["weights"]["dtype"] == "float16" and not (tmp_path / "dst" / "train_state.json").exists()
