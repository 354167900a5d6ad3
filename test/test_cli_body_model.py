"""`empose body-model info` and `empose bench lbs` (structure only: timings are never asserted)."""
import hashlib
import json
import pickle

import numpy as np
import pytest
from synthetic_models import make_model_arrays, write_smplh_npz, write_smplh_pkl

from empose_core.bench.lbs import format_table, run_lbs_bench, site_vertex_ids
from empose_core.sensors import SENSOR_NAMES, SENSOR_SEGMENT_JOINT
from empose_core.bodymodel import load_body_model_file
from empose_core.cli.bench import SUITES
from empose_core.cli.main import main


@pytest.fixture(scope="module")
def tiny_npz(tmp_path_factory):
    return write_smplh_npz(tmp_path_factory.mktemp("cli") / "tiny.npz", num_vertices=400)


def test_info_json_reports_the_file(tiny_npz, capsys):
    assert main(["body-model", "info", "--model", str(tiny_npz), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    y = make_model_arrays("smplh", num_vertices=400)["v_template"][:, 1]
    assert info["model_type"] == "smplh" and info["path"] == str(tiny_npz.resolve())
    assert (info["vertices"], info["joints"], info["betas"], info["posedirs"]) == (400, 52, 16, "nonzero")
    assert info["height_m"] == pytest.approx(y.max() - y.min(), abs=1e-4) and 1.7 < info["height_m"] < 1.9
    assert info["sha256"] == hashlib.sha256(tiny_npz.read_bytes()).hexdigest()


def test_info_text_for_a_pkl_and_the_default(tmp_path, capsys):
    path = write_smplh_pkl(tmp_path / "m.pkl", num_vertices=400)
    assert main(["body-model", "info", "--model", str(path)]) == 0
    out = capsys.readouterr().out
    lines = dict(line.split(":", 1) for line in out.splitlines())
    assert lines["model_type"].strip() == "smplh" and lines["joints"].strip() == "52"
    assert lines["sha256"].strip() == hashlib.sha256(path.read_bytes()).hexdigest()
    assert main(["body-model", "info", "--json"]) == 0  # the embedded default
    info = json.loads(capsys.readouterr().out)
    assert (info["model_type"], info["joints"], info["betas"], info["posedirs"]) == ("smplh", 52, 16, "zero")
    assert 1.4 < info["height_m"] < 2.1


def test_info_errors_are_one_line_exit_2(tmp_path, capsys):
    assert main(["body-model", "info", "--model", str(tmp_path / "nope.npz")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope.npz: body-model file not found" in err

    class Evil:
        def __reduce__(self):
            import os
            return (os.system, ("echo pwned",))
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps({"v_template": Evil()}, protocol=2))
    assert main(["body-model", "info", "--model", str(tmp_path / "evil.pkl")]) == 2
    captured = capsys.readouterr()
    assert "refuses" in captured.err and "system" in captured.err and "pwned" not in captured.out


def test_help_teaches(capsys):
    for argv in (["body-model", "info", "--help"], ["bench", "--help"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0
        out = capsys.readouterr().out
        assert "examples:" in out and "--model" in out
    assert "lbs" in SUITES


def test_bench_sites_land_on_their_segments(tiny_npz):
    data = load_body_model_file(tiny_npz)
    ids = site_vertex_ids(data)
    assert len(set(ids)) == 12
    for sensor, vid in zip(SENSOR_NAMES, ids):
        assert data.joint_names[int(np.argmax(data.weights[vid]))] == SENSOR_SEGMENT_JOINT[sensor]


def test_bench_lbs_json_structure(tiny_npz, capsys):
    assert main(["bench", "lbs", "--model", str(tiny_npz), "--repeat", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["suite"] == "lbs" and res["model"]["vertices"] == 400 and res["repeat"] == 1
    keys = {(r["case"], r["mode"], r["batch"], r["threads"]) for r in res["rows"]}
    assert keys == {(c, m, b, t) for c in ("full", "joints", "subset12") for m in ("forward", "forward+backward")
                    for b in (1, 256) for t in (1, 2)}
    assert all(r["median_ms"] > 0 for r in res["rows"])
    t = {(r["case"], r["threads"]): r["median_ms"] for r in res["rows"] if r["batch"] == 256 and r["mode"] == "forward"}
    ratios = res["ratios"]["full_over_subset12_forward"]
    assert ratios["1"] == pytest.approx(t[("full", 1)] / t[("subset12", 1)], rel=1e-2)
    assert len(res["subset_vertex_ids"]) == 12


def test_bench_table_and_bad_repeat(tiny_npz, capsys):
    res = run_lbs_bench(load_body_model_file(tiny_npz), repeat=1, warmup=0, batch_sizes=(2,), threads=(1,))
    table = format_table(res)
    assert "subset12" in table and "full / subset12 forward at B=2" in table and len(res["rows"]) == 6
    with pytest.raises(SystemExit) as exc:
        main(["bench", "lbs", "--repeat", "0"])
    assert exc.value.code == 2
    assert "positive integer" in capsys.readouterr().err
