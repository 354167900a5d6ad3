import math

import pytest
import torch

from empose_core.errors import InputError
from empose_core.rotations import axis_angle_to_matrix, geodesic_angle
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.sensors.noise import (
    Compose, DropBursts, DropFrames, DropSensorsForSeconds, DropSensorsHalfSequence,
    MagneticDistortion, NoiseModel, OrientationJitter, OutOfRange, PositionJitter, RangeJitter,
    WirelessFrameDrops, make_noise, noise_model_names, noise_model_parameters, noise_profile,
    noise_profile_names, to_spec)
from empose_core.sensors.sets import SENSOR_NAMES

NAMES = tuple(SENSOR_NAMES)


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def stream(lead=(), T=50, S=12, seed=1, scale=0.4, names=None) -> SensorMeasurements:
    """Random but valid measurements: positions in a +-scale box, random rotations, all valid."""
    g = gen(seed)
    p = (torch.rand(lead + (T, S, 3), generator=g) * 2 - 1) * scale
    R = axis_angle_to_matrix(torch.randn(lead + (T, S, 3), generator=g))
    m = torch.ones(lead + (T, S), dtype=torch.bool)
    names = names or (NAMES if S == 12 else tuple(f"s{i}" for i in range(S)))
    return SensorMeasurements(p, R, m, names)


def static_stream(positions, T=1, lead=(), names=None) -> SensorMeasurements:
    """Sensors resting at ``positions`` (S, 3) for T frames, identity rotations."""
    p = torch.as_tensor(positions, dtype=torch.float32)
    S = p.shape[0]
    p = p.expand(lead + (T, S, 3)).clone()
    R = torch.eye(3).expand(lead + (T, S, 3, 3)).clone()
    names = names or tuple(f"s{i}" for i in range(S))
    return SensorMeasurements(p, R, torch.ones(lead + (T, S), dtype=torch.bool), names)


def runs(mask_1d: torch.Tensor) -> list[tuple[int, int]]:
    """(start, length) of the runs of True in a 1-D bool tensor."""
    out, start = [], None
    for i, v in enumerate(mask_1d.tolist() + [False]):
        if v and start is None:
            start = i
        elif not v and start is not None:
            out.append((start, i - start))
            start = None
    return out


ALL_MODELS = [PositionJitter(), OrientationJitter(), RangeJitter(), DropFrames(p=0.2),
              DropBursts(rate_hz=1.0), DropSensorsHalfSequence(), DropSensorsForSeconds(),
              MagneticDistortion(), WirelessFrameDrops(p=0.2), OutOfRange(max_range_m=0.4),
              OutOfRange(max_range_m=0.4, mode="garbage")]


# ------------------------------------------------------------------ jitter statistics


def test_position_jitter_std_and_rotations_untouched():
    meas = stream(lead=(4,), T=200)
    out = PositionJitter(sigma_m=0.01)(meas, gen(), fps=60.0)
    d = out.positions - meas.positions
    assert abs(d.std().item() - 0.01) < 0.001
    assert abs(d.mean().item()) < 0.0005
    # independent axes, all of them perturbed
    assert torch.allclose(d.reshape(-1, 3).std(0), torch.full((3,), 0.01), rtol=0.1)
    assert torch.equal(out.rotations, meas.rotations)
    assert torch.equal(out.mask, meas.mask)


def test_orientation_jitter_rms_angle_and_orthonormal():
    meas = stream(lead=(4,), T=200)
    sigma = 0.05
    out = OrientationJitter(sigma_rad=sigma)(meas, gen(), fps=60.0)
    ang = geodesic_angle(meas.rotations, out.rotations)
    rms = ang.pow(2).mean().sqrt().item()
    assert abs(rms - sigma) < 0.1 * sigma
    R = out.rotations
    eye = torch.eye(3).expand(R.shape)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(R.shape[:-2]), atol=1e-5)
    assert torch.equal(out.positions, meas.positions)


def test_orientation_jitter_is_right_multiplied():
    meas = stream(T=30)
    out = OrientationJitter(sigma_rad=0.1)(meas, gen(3), fps=60.0)
    local = meas.rotations.transpose(-1, -2) @ out.rotations  # R^T R' = dR
    world = out.rotations @ meas.rotations.transpose(-1, -2)
    # The same draw reproduced on identity rotations gives dR directly.
    ident = SensorMeasurements(meas.positions, torch.eye(3).expand(meas.rotations.shape).clone(),
                               meas.mask, meas.names)
    dR = OrientationJitter(sigma_rad=0.1)(ident, gen(3), fps=60.0).rotations
    assert torch.allclose(local, dR, atol=1e-5)
    assert not torch.allclose(world, dR, atol=1e-3)


def test_range_jitter_grows_with_distance():
    d = torch.tensor([0.25, 0.5, 1.0])
    pos = torch.stack([torch.zeros(3), d, torch.zeros(3)], dim=-1)  # along y
    meas = static_stream(pos, T=4000)
    out = RangeJitter(sigma_m=0.004, sigma_rad=0.02, source="origin")(meas, gen(), fps=60.0)
    std = (out.positions - meas.positions).std(dim=(0, 2))
    expected = 0.004 * d ** 2
    assert torch.allclose(std, expected, rtol=0.1)
    ang = geodesic_angle(meas.rotations, out.rotations).pow(2).mean(0).sqrt()
    assert torch.allclose(ang, 0.02 * d ** 2, rtol=0.1)


# ------------------------------------------------------------------ dropouts


def test_drop_frames_rate_and_values_zeroed():
    meas = stream(lead=(4,), T=500)
    out = DropFrames(p=0.1)(meas, gen(), fps=60.0)
    rate = (~out.mask).float().mean().item()
    assert abs(rate - 0.1) < 0.01
    assert torch.all(out.positions[~out.mask] == 0)
    assert torch.all(out.rotations[~out.mask] == 0)
    assert torch.equal(out.positions[out.mask], meas.positions[out.mask])


def test_drop_frames_zero_and_one():
    meas = stream(T=20)
    assert torch.equal(DropFrames(p=0.0)(meas, gen(), 60.0).mask, meas.mask)
    assert not DropFrames(p=1.0)(meas, gen(), 60.0).mask.any()


def test_drop_bursts_rate_and_durations():
    fps, T, B, S = 60.0, 6000, 4, 12
    model = DropBursts(rate_hz=0.05, min_s=0.2, max_s=0.6)
    meas = stream(lead=(B,), T=T, S=S)
    out = model(meas, gen(), fps=fps)
    lengths = []
    for b in range(B):
        for s in range(S):
            for start, n in runs(~out.mask[b, :, s]):
                if start + n < T:  # bursts cut by the end of the stream are shorter
                    lengths.append(n)
    lengths_t = torch.tensor(lengths, dtype=torch.float32)
    expected_count = 0.05 * (T / fps) * B * S  # 240
    assert 0.75 * expected_count < len(lengths) < 1.25 * expected_count
    assert abs(lengths_t.mean().item() - 0.4 * fps) < 0.1 * 0.4 * fps
    inside = ((lengths_t >= 0.2 * fps) & (lengths_t <= 0.6 * fps)).float().mean().item()
    assert inside > 0.95  # the rest are merged overlapping bursts
    assert lengths_t.min().item() >= 0.2 * fps


def test_drop_bursts_only_listed_sensors():
    meas = stream(lead=(2,), T=600)
    out = DropBursts(rate_hz=2.0, sensors=("head", "back"))(meas, gen(), fps=60.0)
    dropped = (~out.mask).any(dim=(0, 1))
    assert dropped.tolist() == [n in ("head", "back") for n in NAMES]


def test_drop_bursts_unknown_sensor_name():
    with pytest.raises(InputError, match="nose"):
        DropBursts(sensors=("nose",))(stream(T=5), gen(), fps=60.0)


def test_half_sequence_drop_exactly_half():
    B, T = 40, 101
    meas = stream(lead=(B,), T=T)
    out = DropSensorsHalfSequence()(meas, gen(), fps=60.0)
    missing = ~out.mask  # (B, T, S)
    starts = set()
    for b in range(B):
        per_sensor = missing[b].sum(0)
        assert sorted(per_sensor.tolist()) == [0] * 11 + [T // 2]
        s = int(per_sensor.argmax())
        r = runs(missing[b, :, s])
        assert len(r) == 1 and r[0][1] == 50
        starts.add(r[0][0])
    assert len(starts) > 5  # the window position is random


def test_half_sequence_several_sensors_share_window_and_candidates():
    B, T = 30, 80
    cand = ("left_lower_leg", "right_lower_leg", "head")
    meas = stream(lead=(B,), T=T)
    out = DropSensorsHalfSequence(min_sensors=2, max_sensors=3, sensors=cand)(meas, gen(), fps=60.0)
    missing = ~out.mask
    counts = set()
    for b in range(B):
        cols = [s for s in range(12) if missing[b, :, s].any()]
        assert {NAMES[s] for s in cols} <= set(cand)
        counts.add(len(cols))
        for s in cols:
            assert torch.equal(missing[b, :, s], missing[b, :, cols[0]])
            assert int(missing[b, :, s].sum()) == T // 2
    assert counts == {2, 3}


def test_half_sequence_probability_zero_is_identity():
    meas = stream(lead=(3,), T=20)
    out = DropSensorsHalfSequence(probability=0.0)(meas, gen(), fps=60.0)
    assert torch.equal(out.mask, meas.mask)


def test_drop_sensors_for_seconds():
    B, T, fps = 60, 600, 30.0
    meas = stream(lead=(B,), T=T)
    out = DropSensorsForSeconds(min_sensors=1, max_sensors=2, min_s=2.0, max_s=5.0)(meas, gen(), fps=fps)
    counts, durations = set(), []
    for b in range(B):
        cols = [s for s in range(12) if (~out.mask[b, :, s]).any()]
        counts.add(len(cols))
        for s in cols:
            r = runs(~out.mask[b, :, s])
            assert len(r) == 1
            assert torch.equal(out.mask[b, :, s], out.mask[b, :, cols[0]])  # simultaneous
            durations.append(r[0][1] / fps)
    assert counts == {1, 2}
    assert min(durations) >= 2.0 - 1 / fps and max(durations) <= 5.0 + 1 / fps
    assert abs(sum(durations) / len(durations) - 3.5) < 0.35


def test_drop_sensors_for_seconds_longer_than_stream_clips():
    meas = stream(lead=(5,), T=20)
    out = DropSensorsForSeconds(min_sensors=1, max_sensors=1, min_s=10.0, max_s=10.0)(meas, gen(), 60.0)
    assert torch.equal((~out.mask).sum(dim=(1, 2)), torch.full((5,), 20))


def test_wireless_drops_remove_whole_frames():
    meas = stream(lead=(4,), T=2000)
    out = WirelessFrameDrops(p=0.05)(meas, gen(), fps=60.0)
    any_lost = (~out.mask).any(-1)
    all_lost = (~out.mask).all(-1)
    assert torch.equal(any_lost, all_lost)
    assert abs(all_lost.float().mean().item() - 0.05) < 0.01
    assert torch.all(out.positions[all_lost] == 0)


def test_wireless_drops_bursts():
    fps, T = 100.0, 5000
    meas = stream(lead=(4,), T=T, S=3)
    out = WirelessFrameDrops(p=0.002, min_burst_s=0.05, max_burst_s=0.15)(meas, gen(), fps=fps)
    lost = (~out.mask).all(-1)
    assert torch.equal(lost, (~out.mask).any(-1))
    lengths = [n for b in range(4) for st, n in runs(lost[b]) if st + n < T]
    assert len(lengths) > 20
    mean = sum(lengths) / len(lengths)
    assert abs(mean - 10.0) < 1.5
    assert min(lengths) >= 5


# ------------------------------------------------------------------ distortion and range


def test_magnetic_distortion_grows_with_distance():
    d = torch.tensor([0.25, 0.5, 1.0])
    pos = torch.stack([d, torch.zeros(3), torch.zeros(3)], dim=-1)
    meas = static_stream(pos, T=5, lead=(600,))
    model = MagneticDistortion(pos_gain=0.01, rot_gain=0.035, source="origin")
    out = model(meas, gen(), fps=60.0)
    bias = out.positions - meas.positions  # (B, T, S, 3)
    std = bias.pow(2).mean(dim=(0, 1, 3)).sqrt()
    assert torch.allclose(std, 0.01 * d ** 2, rtol=0.15)
    ang = geodesic_angle(meas.rotations, out.rotations)
    # |rotation vector| of 3 unit-variance components: RMS = sqrt(3) * rot_gain * d^2
    rms_ang = ang.pow(2).mean(dim=(0, 1)).sqrt()
    assert torch.allclose(rms_ang, math.sqrt(3) * 0.035 * d ** 2, rtol=0.15)
    assert 3.0 < (std[2] / std[1]).item() < 5.3


def test_magnetic_distortion_smooth_in_time_and_not_white():
    meas = static_stream([[0.0, 0.0, 1.0], [0.5, 0.5, 0.0]], T=600, lead=(8,))
    out = MagneticDistortion(source="origin")(meas, gen(), fps=60.0)
    bias = out.positions - meas.positions
    step = (bias[:, 1:] - bias[:, :-1]).pow(2).mean().sqrt()
    size = bias.pow(2).mean().sqrt()
    assert size > 1e-3
    assert step / size < 0.03
    # it does change over the 10 s (time-correlated, not a constant offset)
    drift = (bias[:, -1] - bias[:, 0]).pow(2).mean().sqrt()
    assert drift / size > 0.3
    Rs = out.rotations
    rot_step = geodesic_angle(Rs[:, 1:], Rs[:, :-1]).max()
    assert rot_step < 0.01
    assert torch.allclose(torch.linalg.det(Rs), torch.ones(Rs.shape[:-2]), atol=1e-5)


def test_magnetic_distortion_default_source_is_back_sensor():
    meas = stream(lead=(2,), T=40, scale=0.5)
    out = MagneticDistortion()(meas, gen(), fps=60.0)
    b = NAMES.index("back")
    assert torch.allclose(out.positions[..., b, :], meas.positions[..., b, :], atol=1e-7)
    assert (out.positions - meas.positions).abs().max() > 1e-4


def test_source_falls_back_to_last_valid_back_position():
    meas = stream(T=10, scale=0.5)
    mask = meas.mask.clone()
    mask[4:7, NAMES.index("back")] = False
    masked = SensorMeasurements(meas.positions, meas.rotations, mask, meas.names)
    model = OutOfRange(max_range_m=0.3)
    got = model(masked, gen(), 60.0).mask
    c = meas.positions[:, NAMES.index("back")].clone()
    c[4:7] = c[3]
    far = (meas.positions - c[:, None]).norm(dim=-1) > 0.3
    assert torch.equal(got, mask & ~far)


def test_missing_source_sensor_raises():
    meas = stream(T=5, S=3)
    with pytest.raises(InputError, match="'back'"):
        MagneticDistortion()(meas, gen(), 60.0)


def test_out_of_range_invalidates_far_sensors():
    pos = [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 1.2, 0.0], [2.0, 0.0, 0.5]]
    meas = static_stream(pos, T=3, names=("back", "a", "b", "c"))
    out = OutOfRange(max_range_m=1.0)(meas, gen(), 60.0)
    assert out.mask[0].tolist() == [True, True, False, False]
    assert torch.all(out.positions[:, 2:] == 0)
    assert torch.equal(out.positions[:, :2], meas.positions[:, :2])


def test_out_of_range_garbage_stays_valid_with_absurd_values():
    pos = [[0.1, 0.0, 0.0], [0.5, 0.0, 0.0], [2.0, 0.0, 0.0]]
    meas = static_stream(pos, T=4, names=("back", "a", "b"))
    out = OutOfRange(max_range_m=1.0, mode="garbage", garbage_distance_m=100.0)(meas, gen(), 60.0)
    assert out.mask.all()
    dist = (out.positions[:, 2] - meas.positions[:, 0]).norm(dim=-1)
    assert torch.allclose(dist, torch.full((4,), 100.0), rtol=1e-4)
    R = out.rotations[:, 2]
    assert not torch.allclose(R.transpose(-1, -2) @ R, torch.eye(3).expand(R.shape), atol=0.1)
    assert torch.equal(out.positions[:, :2], meas.positions[:, :2])
    assert torch.equal(out.rotations[:, :2], meas.rotations[:, :2])


# ------------------------------------------------------------------ purity, masks, batching


@pytest.mark.parametrize("model", ALL_MODELS, ids=lambda m: type(m).__name__)
def test_inputs_unmodified_and_masked_values_zero(model):
    meas = stream(lead=(2,), T=60)
    mask = meas.mask.clone()
    mask[:, 5:9, 3] = False  # masked entries hold non-zero junk on purpose
    meas = SensorMeasurements(meas.positions.clone(), meas.rotations.clone(), mask, meas.names)
    before = (meas.positions.clone(), meas.rotations.clone(), meas.mask.clone())
    out = model(meas, gen(), fps=60.0)
    assert torch.equal(meas.positions, before[0])
    assert torch.equal(meas.rotations, before[1])
    assert torch.equal(meas.mask, before[2])
    assert out.positions.shape == meas.positions.shape and out.names == meas.names
    assert not out.mask[:, 5:9, 3].any()  # a missing reading never comes back
    assert torch.all(out.positions[~out.mask] == 0)
    assert torch.all(out.rotations[~out.mask] == 0)
    assert torch.isfinite(out.positions).all() and torch.isfinite(out.rotations).all()


@pytest.mark.parametrize("name", ["default", "realistic_dropouts", "harsh"])
def test_profiles_run_unbatched_and_batched(name):
    model = noise_profile(name)
    for lead in [(), (3,)]:
        meas = stream(lead=lead, T=90)
        out = model(meas, gen(), fps=60.0)
        assert out.mask.shape == meas.mask.shape
        assert not torch.equal(out.positions, meas.positions)


def test_batch_items_get_independent_noise():
    meas = stream(lead=(2,), T=30)
    meas = SensorMeasurements(meas.positions[:1].expand(2, -1, -1, -1).clone(),
                              meas.rotations[:1].expand(2, -1, -1, -1, -1).clone(),
                              meas.mask, meas.names)
    out = make_noise("default")(meas, gen(), fps=60.0)
    assert not torch.allclose(out.positions[0], out.positions[1])


def test_nan_input_rejected_and_bad_arguments():
    meas = stream(T=5)
    p = meas.positions.clone()
    p[2, 1, 0] = float("nan")
    bad = SensorMeasurements(p, meas.rotations, meas.mask, meas.names)
    with pytest.raises(InputError, match="NaN"):
        PositionJitter()(bad, gen(), 60.0)
    # NaN under a False mask is fine and gets zero-filled
    m = meas.mask.clone()
    m[2, 1] = False
    ok = PositionJitter()(SensorMeasurements(p, meas.rotations, m, meas.names), gen(), 60.0)
    assert ok.positions[2, 1].eq(0).all()
    with pytest.raises(InputError, match="fps"):
        PositionJitter()(meas, gen(), 0.0)
    with pytest.raises(InputError, match="generator"):
        PositionJitter()(meas, 0, 60.0)  # type: ignore[arg-type]


# ------------------------------------------------------------------ composition and seeds


def test_compose_applies_in_order_with_one_generator():
    meas = stream(lead=(2,), T=40)
    a, b = MagneticDistortion(), DropFrames(p=0.3)
    got = Compose((a, b))(meas, gen(7), 60.0)
    g = gen(7)
    want = b(a(meas, g, 60.0), g, 60.0)
    assert torch.equal(got.positions, want.positions) and torch.equal(got.mask, want.mask)
    # order matters: range check after vs before a large distortion
    far = OutOfRange(max_range_m=0.3, mode="garbage")
    x1 = Compose((far, PositionJitter(0.01)))(meas, gen(7), 60.0)
    x2 = Compose((PositionJitter(0.01), far))(meas, gen(7), 60.0)
    assert not torch.allclose(x1.positions, x2.positions)


def test_seed_determinism_and_global_rng_untouched():
    meas = stream(lead=(2,), T=120)
    model = make_noise("harsh")
    torch.manual_seed(123)
    expected_next = torch.rand(3)
    torch.manual_seed(123)
    o1 = model(meas, gen(5), 60.0)
    assert torch.equal(torch.rand(3), expected_next)  # no draw from the global RNG
    o2 = model(meas, gen(5), 60.0)
    o3 = model(meas, gen(6), 60.0)
    assert torch.equal(o1.positions, o2.positions)
    assert torch.equal(o1.rotations, o2.rotations)
    assert torch.equal(o1.mask, o2.mask)
    assert not torch.equal(o1.positions, o3.positions)


# ------------------------------------------------------------------ registry and profiles


def test_profile_none_and_paper_are_identity():
    meas = stream(lead=(2,), T=30)
    for name in ("none", "paper"):
        out = make_noise(name)(meas, gen(), 60.0)
        assert torch.equal(out.positions, meas.positions)
        assert torch.equal(out.rotations, meas.rotations)
        assert torch.equal(out.mask, meas.mask)
    assert set(noise_profile_names()) == {"none", "paper", "default", "realistic_dropouts", "harsh", "joint_mapper"}


def test_realistic_dropouts_extends_default():
    d, r = noise_profile("default"), noise_profile("realistic_dropouts")
    assert r.models[:len(d.models)] == d.models
    assert isinstance(r.models[-1], DropSensorsForSeconds)
    assert (r.models[-1].min_sensors, r.models[-1].max_sensors) == (1, 2)


def test_make_noise_forms():
    assert make_noise("position_jitter") == PositionJitter()
    assert make_noise({"name": "drop_frames", "p": 0.2}) == DropFrames(p=0.2)
    comp = make_noise(["orientation_jitter", {"name": "out_of_range", "mode": "garbage"}])
    assert comp == Compose((OrientationJitter(), OutOfRange(mode="garbage")))
    assert make_noise({"name": "drop_bursts", "sensors": ["head"]}).sensors == ("head",)
    assert make_noise({"name": "magnetic_distortion", "source": [0, 1, 0]}).source == (0.0, 1.0, 0.0)
    assert make_noise(None) == Compose(())
    m = PositionJitter(0.1)
    assert make_noise(m) is m
    assert isinstance(make_noise("default"), NoiseModel)


@pytest.mark.parametrize("name", ["none", "paper", "default", "realistic_dropouts", "harsh", "joint_mapper"])
def test_to_spec_round_trip(name):
    model = noise_profile(name)
    spec = to_spec(model)
    assert make_noise(spec) == model
    import json
    assert make_noise(json.loads(json.dumps(spec))) == model


def test_registry_errors_name_the_problem():
    with pytest.raises(InputError, match="gaussian_blur") as e:
        make_noise("gaussian_blur")
    assert "position_jitter" in str(e.value) and "realistic_dropouts" in str(e.value)
    with pytest.raises(InputError, match="sigma") as e:
        make_noise({"name": "position_jitter", "sigma": 0.1})
    assert "sigma_m" in str(e.value)
    with pytest.raises(InputError, match="unknown noise 'nope'"):
        make_noise([{"name": "drop_frames"}, {"name": "nope"}])
    with pytest.raises(InputError, match="'name'"):
        make_noise({"p": 0.1})
    with pytest.raises(InputError, match="takes no parameters"):
        make_noise({"name": "default", "p": 0.1})
    with pytest.raises(InputError, match="'p'"):
        DropFrames(p=1.5)
    with pytest.raises(InputError, match="'sigma_m'"):
        PositionJitter(sigma_m=-0.1)
    with pytest.raises(InputError, match="'min_s'"):
        DropBursts(min_s=2.0, max_s=1.0)
    with pytest.raises(InputError, match="'mode'"):
        OutOfRange(mode="flip")
    with pytest.raises(InputError, match="'source'"):
        MagneticDistortion(source=(1.0, 2.0))
    with pytest.raises(InputError, match="rate_hz"):
        DropBursts(rate_hz=100.0)(stream(T=5), gen(), fps=30.0)


def test_model_names_and_parameters():
    names = noise_model_names()
    for n in ["position_jitter", "orientation_jitter", "drop_frames", "drop_bursts",
              "drop_sensors_half_sequence", "drop_sensors_for_seconds", "magnetic_distortion",
              "wireless_frame_drops", "out_of_range"]:
        assert n in names
        assert isinstance(make_noise(n), NoiseModel)
    assert noise_model_parameters("position_jitter") == {"sigma_m": 0.005}
    with pytest.raises(InputError, match="nope"):
        noise_model_parameters("nope")
