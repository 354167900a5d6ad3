"""Experiment configs, the training loop, logs, checkpoints, validation split and bit-exact resume."""
import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from empose_core.cli.main import main
from empose_core.errors import InputError
from empose_core.models import load_checkpoint
from empose_core.models.checkpoint import load_train_state
from empose_core.train.trainer import (CONFIG_DIR, LOG_COLUMNS, config_names, experiment_from_dict,
                                       load_experiment_config, total_steps, train, training_data, validation_data)

KINDS = ("lgd_rnn_6", "lgd_rnn_12", "lgd_6", "lgd_12", "birnn_6", "birnn_12", "resnet_6", "resnet_12")


def make_motion_dir(root, subjects=("s01", "s02", "s03"), frames=120, seed=0):
    """A tiny EM-POSE-format directory: smooth random motion (2 sequences per subject, 60 fps)."""
    from empose_core.data.empose_format import EmposeSequence, write_sequence

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None] / 60.0
    eye = torch.eye(3)
    for subj in subjects:
        for action in ("arms", "walking"):
            amp, freq, ph = rng.uniform(0, 0.4, 66), rng.uniform(0.2, 1.5, 66), rng.uniform(0, 6.3, 66)
            poses = torch.from_numpy((amp * np.sin(2 * np.pi * freq * t + ph)).astype(np.float32))
            trans = torch.from_numpy(np.concatenate([0.2 * np.sin(t), 0 * t, 0.1 * t], 1).astype(np.float32))
            seq = EmposeSequence(
                f"{subj}_{action}_M", subj, action, torch.zeros(frames, 12, 3), eye.expand(frames, 12, 3, 3).clone(),
                torch.ones(frames, 12, dtype=torch.bool), poses,
                torch.from_numpy(rng.normal(0, 0.5, 10).astype(np.float32)), trans, torch.zeros(12, 3),
                1e-6 * eye.expand(12, 3, 3).clone(), eye.expand(12, 3, 3).clone(), fps=60.0)
            write_sequence(root / f"{subj}_{action}_M_clean.npz", seq)
    return root


@pytest.fixture(scope="module")
def motion_dir(tmp_path_factory):
    return make_motion_dir(tmp_path_factory.mktemp("motion"))


def file_args(motion_dir):
    return ["--data", str(motion_dir), "--set", f"val.source={motion_dir}", "--set", "val.subjects=s03",
            "--set", "train.progress=false"]


def read_log(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# -- configs ----------------------------------------------------------------------------------------

def test_every_shipped_config_loads_with_its_table_values():
    names = config_names()
    for k in KINDS:
        assert {k, f"paper_{k}", f"{k}_smoke"} <= set(names)
    for name in names:
        cfg = load_experiment_config(name)
        assert cfg.data.normalisation == cfg.model.normalisation
        if name.startswith("paper_"):
            assert (cfg.model.normalisation, cfg.model.use_mask, cfg.data.noise) == ("paper", False, "paper")
            assert cfg.model.faithful_leaked_recon == cfg.model.is_lgd
        elif name.startswith("two_stage_"):  # the denoiser's stages (docs/two-stage.md)
            if "_mapper" in name:
                assert (cfg.model.kind, cfg.model.causal, cfg.data.noise) == ("joint_mapper", True, "joint_mapper")
            else:
                assert (cfg.model.kind, cfg.data.noise, cfg.data.ik_inputs) == ("lgd_ik", "none", True)
            assert cfg.model.normalisation == "deploy"
        else:
            assert (cfg.model.normalisation, cfg.model.use_mask, cfg.data.noise) == \
                ("deploy", True, "realistic_dropouts")
            assert not cfg.model.faithful_leaked_recon
    r6, r12 = load_experiment_config("lgd_rnn_6"), load_experiment_config("lgd_rnn_12")
    assert (r6.data.batch_size, r6.data.window, r6.train.lr, r6.model.num_iterations) == (12, 32, 5e-4, 2)
    assert (r6.loss.pose_weight, r6.loss.shape_weight, r6.loss.fk_weight, r6.loss.recon_weight) == (10, 1, 0.1, 0.01)
    assert (r12.train.lr, r12.model.num_iterations, r12.model.input_dropout, r12.model.mlp_dropout) == \
        (1e-4, 4, 0.2, 0.2)
    assert (r12.loss.pose_weight, r12.loss.fk_weight) == (1.0, 1.0)
    b = load_experiment_config("birnn_12")
    assert (b.model.kind, b.model.hidden, b.model.num_layers, b.model.sensors) == ("birnn", 256, 2, "12")
    rn = load_experiment_config("resnet_6")
    assert (rn.model.hidden, rn.model.num_layers, rn.data.batch_size, rn.data.window, rn.loss.fk_weight) == \
        (1024, 5, 16, 128, 10.0)
    smoke = load_experiment_config("lgd_rnn_6_smoke")
    assert (smoke.model.hidden, smoke.data.window, smoke.data.batch_size, smoke.train.steps) == (32, 8, 2, 3)


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(InputError, match="model.hiden"):
        load_experiment_config("lgd_rnn_6", {"model": {"hiden": 3}})
    with pytest.raises(InputError, match="data.normalisation"):
        load_experiment_config("lgd_rnn_6", {"data": {"normalisation": "paper"}})
    with pytest.raises(InputError, match="not a .yaml file and not a shipped config"):
        load_experiment_config("lgd_rnn_7")
    f = tmp_path / "mine.yaml"
    f.write_text(f"extends: {CONFIG_DIR / 'lgd_rnn_6.yaml'}\ntrain:\n  lr: 0.002\n")
    cfg = load_experiment_config(str(f))
    assert cfg.train.lr == 0.002 and cfg.loss.pose_weight == 10.0
    loop = tmp_path / "loop.yaml"
    loop.write_text("extends: loop.yaml\n")
    with pytest.raises(InputError, match="loops"):
        load_experiment_config(str(loop))
    with pytest.raises(InputError, match="val.subjects"):
        load_experiment_config("lgd_rnn_6", {"val": {"source": str(tmp_path)}})


def test_validation_is_held_out(motion_dir):
    cfg = load_experiment_config("lgd_rnn_6_smoke", {"data": {"source": str(motion_dir)},
                                                     "val": {"source": str(motion_dir), "subjects": ["s03"]}})
    d, clips, gb = training_data(cfg, world_size=1)
    assert {c.subject for c in clips} == {"s01", "s02"} and gb == 2
    vcfg, vclips = validation_data(cfg, d)
    assert {c.subject for c in vclips} == {"s03"}
    gen = load_experiment_config("lgd_rnn_6_smoke")
    d, clips, _ = training_data(gen, 1)
    vcfg, _ = validation_data(gen, d)
    assert vcfg.seed != d.seed and vcfg.offsets == "random"
    train_ids = set(range(d.offset_subject_base, d.offset_subject_base + d.offset_subjects))
    val_ids = set(range(vcfg.offset_subject_base, vcfg.offset_subject_base + vcfg.offset_subjects))
    assert not train_ids & val_ids


def test_steps_from_epochs(motion_dir):
    cfg = load_experiment_config("lgd_rnn_6_smoke", {"train": {"steps": 0, "epochs": 2}})
    assert total_steps(cfg, None, 2) == (2000, 1000)
    d, clips, gb = training_data(experiment_from_dict({"data": {"source": str(motion_dir), "window": 8,
                                                                "batch_size": 2}}), 1)
    frames = sum(c.num_frames for c in clips)  # 6 sequences x 120 frames
    assert total_steps(cfg, clips, gb)[1] == frames // (8 * 2)


# -- the loop ---------------------------------------------------------------------------------------

def test_generated_stream_state_restores_exactly():
    """WindowSynthesizer.state_dict() (generators + motion-pool recipes) continues the same stream,
    including clips replaced by the pool refresh after the state was taken."""
    from empose_core.data.windows import DataConfig, WindowSynthesizer

    cfg = DataConfig(window=8, batch_size=2, pool_clips=2, clip_seconds=8.0, refresh_every=1,
                     offset_subjects=2, noise="default")
    a = WindowSynthesizer(cfg, seed=11)
    a.batch()
    state = a.state_dict()
    want = [a.batch() for _ in range(2)]
    b = WindowSynthesizer(cfg, seed=999, state=state)  # the seed is overridden by the state
    got = [b.batch() for _ in range(2)]
    for w, g in zip(want, got):
        for k in w:
            assert torch.equal(w[k], g[k]), k


def test_cli_train_end_to_end_then_resume(tmp_path):
    """The generated-motion smoke config through the real CLI, then --resume continues it."""
    out = tmp_path / "run"
    assert main(["train", "--config", "lgd_rnn_6_smoke", "--out", str(out), "--set", "train.progress=false"]) == 0
    rows = read_log(out / "log.csv")
    assert list(rows[0]) == list(LOG_COLUMNS)
    train_rows = [r for r in rows if r["split"] == "train"]
    assert [int(r["step"]) for r in train_rows] == [1, 2, 3]
    assert all(np.isfinite(float(r["loss"])) and float(r["loss"]) > 0 for r in train_rows)
    assert [int(r["step"]) for r in rows if r["split"] == "val"] == [2, 3]
    assert float(train_rows[0]["frames_per_s"]) > 0
    for sub in ("last", "best"):
        assert (out / "checkpoints" / sub / "model.safetensors").is_file()
    est, info = load_checkpoint(out / "checkpoints" / "last")
    assert info["training"]["step"] == 3 and est.cfg.hidden == 32
    assert (out / "config.yaml").is_file()
    assert main(["train", "--resume", str(out), "--steps", "5", "--set", "train.progress=false"]) == 0
    rows = read_log(out / "log.csv")
    assert [int(r["step"]) for r in rows if r["split"] == "train"] == [1, 2, 3, 4, 5]
    _, info = load_checkpoint(out)  # a run directory resolves to its best checkpoint
    _, info = load_checkpoint(out / "checkpoints" / "last")
    assert info["training"]["step"] == 5
    # a learning rate given on resume is used (the saved optimizer state must not override it)
    assert {float(r["lr"]) for r in rows if r["split"] == "train"} == {5e-4}
    assert main(["train", "--resume", str(out), "--steps", "7", "--set", "train.lr=0.0001",
                 "--set", "train.progress=false"]) == 0
    rows = read_log(out / "log.csv")
    assert [float(r["lr"]) for r in rows if r["split"] == "train"][-2:] == [1e-4, 1e-4]
    assert load_train_state(out / "checkpoints" / "last")["optimizer"]["param_groups"][0]["lr"] == 1e-4


@pytest.mark.parametrize("config,workers", [("lgd_rnn_12_smoke", 0), ("birnn_6_smoke", 2)])
def test_resume_is_bit_exact(tmp_path, motion_dir, config, workers):
    """5 steps in one go == 2 steps + resume to 5 (weights, optimizer-driven, dropout RNG, data streams)."""
    extra = file_args(motion_dir) + ["--set", f"data.num_workers={workers}", "--set", "train.checkpoint_every=100"]
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["train", "--config", config, "--out", str(a), "--steps", "5"] + extra) == 0
    assert main(["train", "--config", config, "--out", str(b), "--steps", "2"] + extra) == 0
    assert main(["train", "--resume", str(b), "--steps", "5", "--set", "train.progress=false"]) == 0
    wa = load_file(a / "checkpoints" / "last" / "model.safetensors")
    wb = load_file(b / "checkpoints" / "last" / "model.safetensors")
    assert wa.keys() == wb.keys()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    la = [(r["step"], r["split"], r["loss"]) for r in read_log(a / "log.csv")]
    lb = [(r["step"], r["split"], r["loss"]) for r in read_log(b / "log.csv")]
    assert la == lb
    # and the run really trained: the weights moved from step 2 to step 5
    c = tmp_path / "c"
    assert main(["train", "--config", config, "--out", str(c), "--steps", "2"] + extra) == 0
    wc = load_file(c / "checkpoints" / "last" / "model.safetensors")
    assert any(not torch.equal(wa[k], wc[k]) for k in wa)


def test_seed_is_applied(tmp_path, motion_dir):
    def run(seed, name):
        cfg = load_experiment_config("resnet_6_smoke", {
            "data": {"source": str(motion_dir)}, "val": {"source": "none"},
            "train": {"steps": 2, "seed": seed, "progress": False}})
        return train(cfg, tmp_path / name)["weights_sha256"]

    assert run(1, "a") == run(1, "b")
    assert run(1, "c") != run(2, "d")
    assert not (tmp_path / "a" / "checkpoints" / "best").exists()  # no validation, no best


def test_train_help_has_examples(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = capsys.readouterr().out
    assert "--resume" in text and "empose train --config lgd_rnn_6_smoke" in text and "torchrun" in text


def test_train_cli_errors(tmp_path, capsys):
    assert main(["train", "--out", str(tmp_path)]) == 2
    assert "--config" in capsys.readouterr().err
    assert main(["train", "--config", "lgd_rnn_6_smoke", "--set", "train.lr=-1", "--out", str(tmp_path)]) == 2
    assert "train.lr" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path / "nothing")]) == 2
    assert "nothing" in capsys.readouterr().err


def test_model_info_json(capsys):
    assert main(["model", "info", "--config", "paper_lgd_rnn_6", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["parameters"] == 5_721_250 and d["input_dim"] == 72 and d["kind"] == "lgd_rnn"
    assert main(["model", "info", "--config", "lgd_rnn_12", "--set", "model.use_mask=false"]) == 0
    assert "5,942,434" in capsys.readouterr().out


def test_sigterm_stops_training_and_saves_the_last_checkpoint(tmp_path):
    """A background job (SIGINT ignored) or a scheduler stops a run with SIGTERM: it must be resumable."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "empose_core.cli.main", "train", "--config", "lgd_rnn_6_smoke", "--out", str(out),
           "--steps", "100000", "--set", "train.checkpoint_every=100000", "--set", "train.val_every=100000"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
    deadline = time.monotonic() + 120
    log = out / "log.csv"
    while time.monotonic() < deadline and not (log.is_file() and len(log.read_text().splitlines()) > 2):
        time.sleep(0.2)
    assert log.is_file(), "training did not start"
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=120)[1]
    assert proc.returncode != 0 and "interrupted at step" in err, err[-2000:]
    step = json.loads((out / "checkpoints" / "last" / "config.json").read_text())["training"]["step"]
    assert 0 < step < 100000
