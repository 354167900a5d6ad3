"""An LGD model whose missing sensors a denoiser fills in (empose_core.models.denoised)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from empose_core.errors import InputError
from empose_core.models import save_checkpoint
from empose_core.models.denoised import DEFAULT_FILL_WEIGHT, DenoisedEstimator, parse_spec
from empose_core.models.lgd import reconstruction_loss

sys.path.insert(0, str(Path(__file__).parent))
from test_streaming import recording, tiny_estimator  # noqa: E402
from test_two_stage import tiny_two_stage  # noqa: E402


def _batch(frames: int = 12, missing=((3, 2), (4, 2), (5, 7), (9, 0))):
    """One window of 12-sensor readings (deploy-normalised by the estimator's caller: here raw, which is
    fine for comparing two runs) with the (frame, sensor) readings in ``missing`` dropped."""
    m = recording(frames, seed=1)
    mask = m.mask.clone()
    for f, s in missing:
        mask[f, s] = False
    return {"positions": m.positions[None], "rotations": m.rotations[None], "mask": mask[None]}


def _pair(weight=DEFAULT_FILL_WEIGHT, **kw):
    return DenoisedEstimator(tiny_estimator("12", seed=2, **kw), tiny_two_stage(seed=3), weight).eval()


def test_weight_zero_or_no_missing_sensor_is_the_primary_alone():
    d = _pair(0.0)
    batch = _batch()
    with torch.no_grad():
        ref = d.primary(batch)
        out = d(batch)
        torch.testing.assert_close(out["theta"], ref["theta"], rtol=0, atol=0)
        torch.testing.assert_close(out["beta"], ref["beta"], rtol=0, atol=0)
        full = _batch(missing=())
        d.weight = 0.7
        torch.testing.assert_close(d(full)["theta"], d.primary(full)["theta"], rtol=0, atol=0)


def test_missing_sensors_are_fitted_to_the_denoisers_virtual_readings_at_the_weight():
    d = _pair(0.5)
    batch = _batch()
    with torch.no_grad():
        den = d.denoiser(batch)
        inp = d.primary.prepare(batch)
        n, t = inp["mask"].shape[:2]
        off_t, off_r = d.primary._offsets_rows(inp, n, t)
        p, r, _, _ = d.primary.renderer(den["theta"].reshape(n * t, 66), den["beta"].reshape(n * t, 10), off_t, off_r)
        fill = {"positions": p.reshape(n, t, 12, 3), "rotations": r.reshape(n, t, 12, 3, 3), "weight": 0.5}
        pos, rot, w = d.primary._fitted_readings(inp, fill)
    sub = ~inp["mask"]
    assert int(sub.sum()) == 4
    torch.testing.assert_close(w, inp["mask"].float() + 0.5 * sub.float(), rtol=0, atol=0)
    torch.testing.assert_close(pos[sub], fill["positions"][sub], rtol=0, atol=0)
    torch.testing.assert_close(pos[~sub], inp["positions"][~sub], rtol=0, atol=0)
    torch.testing.assert_close(rot[sub], fill["rotations"][sub], rtol=0, atol=0)
    # the loss the LGD steps differentiate: measured sensors at weight 1, substitutes at 0.5
    pf, rf, wf = pos.reshape(-1, 12, 3), rot.reshape(-1, 12, 3, 3), w.reshape(-1, 12)
    zero = torch.zeros_like(pf)
    eye = torch.zeros_like(rf)
    one = reconstruction_loss(pf, rf, zero, eye, wf)
    split = reconstruction_loss(pf, rf, zero, eye, inp["mask"].reshape(-1, 12)) + \
        0.5 * reconstruction_loss(pf, rf, zero, eye, sub.reshape(-1, 12))
    torch.testing.assert_close(one, split)
    # the primary's network inputs are not changed, and the result differs from the primary's
    with torch.no_grad():
        out = d(batch)
        ref = d.primary(batch)
    torch.testing.assert_close(out["inputs"]["x"], ref["inputs"]["x"], rtol=0, atol=0)
    assert not torch.allclose(out["theta"], ref["theta"])
    assert torch.isfinite(out["theta"]).all() and set(out["denoiser"]) == {"theta", "beta"}


def test_state_is_carried_for_both_models_across_chunks():
    d = _pair()
    batch = _batch(frames=12)
    with torch.no_grad():
        whole = d(batch)["theta"]
        a = d({k: v[:, :6] for k, v in batch.items()})
        b = d({k: v[:, 6:] for k, v in batch.items()}, a["state"])
    # average_shape averages over each window, so compare a model without it
    d2 = _pair(average_shape=False)
    with torch.no_grad():
        whole2 = d2(batch)["theta"]
        a2 = d2({k: v[:, :6] for k, v in batch.items()})
        b2 = d2({k: v[:, 6:] for k, v in batch.items()}, a2["state"])
    torch.testing.assert_close(torch.cat([a2["theta"], b2["theta"]], 1), whole2, rtol=1e-4, atol=1e-4)
    assert whole.shape == torch.cat([a["theta"], b["theta"]], 1).shape


def test_bad_combinations_and_specs_are_refused():
    with pytest.raises(InputError, match="primary must be an LGD model"):
        DenoisedEstimator(tiny_two_stage(), tiny_two_stage())
    with pytest.raises(InputError, match="fill weight"):
        _pair(1.5)
    with pytest.raises(InputError, match="fill weight"):
        _pair(float("nan"))
    assert parse_spec("lgd_rnn_12") is None
    assert parse_spec("lgd_rnn_12+two_stage_12") == ("lgd_rnn_12", "two_stage_12", DEFAULT_FILL_WEIGHT)
    assert parse_spec("runs/a+runs/b@0.25") == ("runs/a", "runs/b", 0.25)
    with pytest.raises(InputError, match="PRIMARY\\+DENOISER"):
        parse_spec("+two_stage_12")
    with pytest.raises(InputError, match="must be a number"):
        parse_spec("lgd_rnn_12+two_stage_12@half")


def test_eval_takes_a_denoised_spec(tmp_path):
    from empose_core.cli.main import main
    from empose_core.evaluate.protocol import evaluate

    save_checkpoint(tmp_path / "lgd", tiny_estimator("12", seed=2))
    save_checkpoint(tmp_path / "ts", tiny_two_stage(seed=3))
    data = tmp_path / "data"
    assert main(["simulate", "--out", str(data), "--subjects", "1", "--seed", "3", "--actions", "walking",
                 "--minutes-per-action", "0.25", "--noise", "realistic_dropouts", "--quiet"]) == 0
    spec = f"{tmp_path / 'lgd'}+{tmp_path / 'ts'}@0.5"
    res = evaluate(data, [str(tmp_path / "lgd"), spec], protocol="deploy")
    alone, filled = res.values()
    assert filled.model["kind"] == "denoised" and np.isfinite(filled.pooled().mpjpe_mm).all()
    assert "fill weight 0.5" in filled.checkpoint
    # frames with a missing sensor exist and the fill-in changed them
    assert filled.pooled("miss").frames > 0
    assert not np.allclose(filled.pooled("miss").mpjpe_mm, alone.pooled("miss").mpjpe_mm)
    # batched chunks equal one sequence at a time
    one = next(iter(evaluate(data, [spec], protocol="deploy", batch=False).values()))
    np.testing.assert_allclose(one.pooled().mpjpe_mm, filled.pooled().mpjpe_mm, atol=1e-3)
    with pytest.raises(InputError, match="primary must be an LGD model"):
        evaluate(data, [f"{tmp_path / 'ts'}+{tmp_path / 'lgd'}"], protocol="deploy")
