"""Training windows: shapes, seeding, normalisation consistency, file sources and errors."""
import numpy as np
import pytest
import torch

from empose_core.data.windows import (DataConfig, WindowSynthesizer, TrainingWindows, chunk_ranges,
                                      MotionClipData, make_loader)
from empose_core.errors import DataFileError, InputError
from empose_core.models.render import SensorRenderer


def _cfg(**kw):
    base = dict(window=16, batch_size=3, pool_clips=2, clip_seconds=3.0, offset_subjects=3,
                actions=("arms", "lunges"), noise="none")
    base.update(kw)
    return DataConfig(**base)


@pytest.mark.parametrize("norm", ["deploy", "paper"])
def test_batch_shapes_and_validity(norm):
    b = WindowSynthesizer(_cfg(normalisation=norm), seed=1).batch()
    assert b["positions"].shape == (3, 16, 12, 3)
    assert b["rotations"].shape == (3, 16, 12, 3, 3)
    assert b["mask"].shape == (3, 16, 12) and b["mask"].dtype == torch.bool
    assert b["pose"].shape == (3, 16, 66) and b["betas"].shape == (3, 10)
    assert b["joints"].shape == (3, 16, 22, 3)
    assert b["offset_t"].shape == (3, 12, 3) and b["offset_r"].shape == (3, 12, 3, 3)
    for k, v in b.items():
        if v.is_floating_point():
            assert torch.isfinite(v).all(), k
    # rotations stay rotations after normalisation
    r = b["rotations"][b["mask"]]
    assert torch.allclose(r.transpose(-1, -2) @ r, torch.eye(3).expand_as(r), atol=1e-4)


@pytest.mark.parametrize("norm", ["deploy", "paper"])
def test_rendering_targets_reproduces_noise_free_inputs(norm):
    """With no noise and mean offsets, rendering the target pose gives back the network inputs.

    This ties the data pipeline and the LGD renderer to the same normalisation."""
    cfg = _cfg(normalisation=norm, offset_draw="mean")
    synth = WindowSynthesizer(cfg, seed=3)
    b = synth.batch()
    rend = SensorRenderer(synth.body_model, "12", norm)
    n, w = b["pose"].shape[:2]
    t = b["offset_t"][:, None].expand(n, w, 12, 3).reshape(-1, 12, 3)
    r = b["offset_r"][:, None].expand(n, w, 12, 3, 3).reshape(-1, 12, 3, 3)
    beta = b["betas"][:, None].expand(n, w, 10).reshape(-1, 10)
    p, rot, j, pelvis = rend(b["pose"].reshape(-1, 66), beta, t, r)
    m = b["mask"].reshape(-1, 12)
    assert torch.allclose(p[m], b["positions"].reshape(-1, 12, 3)[m], atol=2e-4)
    assert torch.allclose(rot[m], b["rotations"].reshape(-1, 12, 3, 3)[m], atol=2e-4)
    assert torch.allclose(j, b["joints"].reshape(-1, 22, 3), atol=1e-5)
    if norm == "deploy":
        assert torch.allclose(pelvis, b["pelvis"].reshape(-1, 3), atol=2e-4)


def test_same_seed_same_batches_different_seed_differs():
    a = WindowSynthesizer(_cfg(noise="default"), seed=5).batch()
    b = WindowSynthesizer(_cfg(noise="default"), seed=5).batch()
    c = WindowSynthesizer(_cfg(noise="default"), seed=6).batch()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert not torch.equal(a["positions"], c["positions"])


def test_worker_streams_differ_and_loader_yields():
    cfg = _cfg(num_workers=0)
    it0 = iter(TrainingWindows(cfg, rank=0, num_batches=1))
    it1 = iter(TrainingWindows(cfg, rank=1, num_batches=1))
    assert not torch.equal(next(it0)["pose"], next(it1)["pose"])
    batches = list(make_loader(cfg, num_batches=2))
    assert len(batches) == 2


def test_offset_augmentation_changes_inputs_not_targets():
    mean = WindowSynthesizer(_cfg(offset_draw="mean"), seed=9).batch()
    aug = WindowSynthesizer(_cfg(offset_draw="sequence"), seed=9).batch()
    assert torch.equal(mean["pose"], aug["pose"])
    d = (mean["positions"] - aug["positions"]).norm(dim=-1)
    assert 1e-4 < float(d.mean()) < 0.05  # mm-to-cm scale augmentation
    # per sequence: the offset draw is constant within a window, so differences are smooth in time
    assert torch.equal(mean["offset_t"], aug["offset_t"])  # the model is told the mean


def test_file_source_and_short_sequences(tmp_path):
    clips = [MotionClipData(np.zeros((10, 66), np.float32), np.zeros((10, 3), np.float32),
                            np.zeros(10, np.float32), "short")]
    with pytest.raises(DataFileError, match="at least 16 frames"):
        WindowSynthesizer(_cfg(source=str(tmp_path)), seed=0, clips=clips)
    with pytest.raises(DataFileError):
        TrainingWindows(_cfg(source=str(tmp_path / "missing")))


def test_config_errors():
    with pytest.raises(InputError, match="normalisation"):
        DataConfig(normalisation="world")
    with pytest.raises(InputError, match="window"):
        DataConfig(window=2)
    with pytest.raises(InputError, match="unknown action"):
        WindowSynthesizer(_cfg(actions=("breakdance",)), seed=0)


def test_chunk_ranges_cover_sequence():
    assert chunk_ranges(600, 256) == [(0, 256), (256, 512), (512, 600)]
    assert chunk_ranges(0, 256) == []
    with pytest.raises(InputError):
        chunk_ranges(10, 0)
