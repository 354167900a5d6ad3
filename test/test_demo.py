"""``empose demo``: the offline demo writes the table, the speed, the output bag, report.json and the preview
(PNG + animated GIF), refuses to overwrite without --force; ``--live`` runs the sensor and estimator nodes
as two processes over loopback DDS and records them, with a live line of rate and latency."""
from __future__ import annotations

import json
import os

import pytest

pytest.importorskip("rosbags")

from empose_core.cli.main import main as cli  # noqa: E402


def test_demo_offline(tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "demo_out"
    assert cli(["demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for needle in ("empose demo:", "walking", "jumping_jacks", "all frames", "MPJPE", "x real time", "preview:",
                   "output bag:"):
        assert needle in text, needle
    report = json.loads((out / "report.json").read_text())
    assert report["bag"]["frames"] == 2400 and report["model"] == "lgd_rnn_12"
    assert report["mpjpe_mm"]["mean"] < 40  # the shipped pilot checkpoint with the subject's calibration
    assert report["bag"]["calibration"].endswith("9001_offsets.npz")
    png = Image.open(out / "demo.png")
    assert png.size[0] > 2 * png.size[1] > 300
    gif = Image.open(out / "demo.gif")
    assert gif.format == "GIF" and gif.n_frames >= 40 and gif.info.get("loop") == 0
    assert (out / "demo_9001_estimate" / "metadata.yaml").is_file()
    assert cli(["demo", "--out", str(out), "--no-gif"]) == 2
    assert "--force" in capsys.readouterr().err


def test_demo_help_names_the_outputs(capsys):
    with pytest.raises(SystemExit):
        cli(["demo", "--help"])
    text = capsys.readouterr().out
    for needle in ("--live", "--force", "demo_out", "demo.png", "demo.gif", "lgd_rnn_12"):
        assert needle in text


def test_demo_live(tmp_path, capsys, monkeypatch):
    pytest.importorskip("cyclonedds")
    from empose_ros.bag.reader import bag_info
    from empose_ros.dds_runtime import loopback_config

    monkeypatch.setenv("CYCLONEDDS_URI", loopback_config(lease_duration_s=1.0))
    domain = 52 + os.getpid() % 6
    out = tmp_path / "live_out"
    assert cli(["demo", "--live", "--duration", "3", "--out", str(out), "--domain-id", str(domain)]) == 0
    text = capsys.readouterr().out
    assert "trackers" in text and "estimates" in text and "latency p50" in text
    info = bag_info(out / "live")
    assert info["topics"]["/trackers"]["messages"] > 60
    assert info["topics"]["/body_estimate"]["messages"] > 30
    assert info["topics"]["/tf_static"]["messages"] == 1


def test_missing_optional_dependencies_give_one_line(monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "mcap_ros2" else real(name, *a))
    assert cli(["demo", "--out", "/nonexistent/x"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("empose: error: empose demo needs mcap-ros2-support") and "[ros]" in err and "\n" not in err
