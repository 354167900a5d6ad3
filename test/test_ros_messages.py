"""empose_msgs interfaces and the message layer of empose_ros (rosbags Jazzy typestore, cyclonedds).

No rclpy needed."""
from __future__ import annotations

import importlib.util
import shutil
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from empose_core.errors import DataFileError, InputError  # noqa: E402
from empose_ros.msgs import convert as cv  # noqa: E402
from empose_ros.msgs import typestore as tsm  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MSG_DIR = REPO / "msg_defs" / "msg"
GOLDEN = Path(__file__).resolve().parent / "golden"

# Pinned REP-2011 hashes. Custom types: recomputed from msg_defs/*.msg; a change means the wire type
# changed (regenerate the golden files and update here on purpose). Standard types: values published by
# ROS Jazzy (ros-conventions.md B4.3 and independent public sources).
PINNED_HASHES = {
    "empose_msgs/msg/TrackerArray": "RIHS01_87abb5c3dcce6be40d22f96d028b44d8757011355efc1188b7d0b41c01304255",
    "empose_msgs/msg/BodyEstimate": "RIHS01_fa887b00f830ec8f49ed81ba20951412e362b4585f34ca77274b88d0368131b7",
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "sensor_msgs/msg/JointState": "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "geometry_msgs/msg/PoseArray": "RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0",
    "visualization_msgs/msg/MarkerArray": "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
    "diagnostic_msgs/msg/DiagnosticArray": "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
}
# rosbags alone gets this one wrong (char fields); the value ROS Iron/Jazzy use (ros-conventions B4.3).
PARTICIPANT_ENTITIES_INFO = "RIHS01_91a0593bacdcc50ea9bdcf849a938b128412cc1ea821245c663bcd26f83c295e"

EXPECTED_FIELDS = {
    "empose_msgs/msg/TrackerArray": [
        ("header", "std_msgs/msg/Header"), ("frame", "uint64"), ("names", "string[]"),
        ("poses", "geometry_msgs/msg/PoseStamped[]"), ("valid", "bool[]"), ("quality", "float32[]")],
    "empose_msgs/msg/BodyEstimate": [
        ("header", "std_msgs/msg/Header"), ("model", "string"), ("betas", "float32[]"),
        ("root_orientation", "geometry_msgs/msg/Quaternion"), ("body_pose", "float32[]"),
        ("root_translation", "geometry_msgs/msg/Vector3"), ("joint_names", "string[]"),
        ("joint_positions", "geometry_msgs/msg/Point[]"), ("valid", "bool"), ("invalid_reason", "string"),
        ("confidence", "float32"), ("estimator", "string"), ("latency", "builtin_interfaces/msg/Duration"),
        ("frame", "uint64")],
}


def _load_golden_tool():
    path = REPO / "tools" / "make_golden_messages.py"
    spec = importlib.util.spec_from_file_location("make_golden_messages", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


GOLDEN_TOOL = _load_golden_tool()


def _type_str(desc) -> str:
    from rosbags.typesys.base import Nodetype
    kind, rest = desc
    if kind == Nodetype.NAME:
        return rest
    if kind == Nodetype.BASE:
        return rest[0]
    return _type_str(rest[0]) + ("[]" if kind == Nodetype.SEQUENCE else f"[{rest[1]}]")


# --------------------------------------------------------------------------------------------------------
# definitions, lookup, hashes


def test_msg_files_parse_and_register_from_text():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for typename in tsm.CUSTOM_TYPES:
        text = (MSG_DIR / (typename.rsplit("/", 1)[1] + ".msg")).read_text()
        types.update(get_types_from_msg(text, typename))
    store.register(types)
    for typename, fields in EXPECTED_FIELDS.items():
        got = [(n, _type_str(d)) for n, d in store.fielddefs[typename][1]]
        assert got == fields, typename
    on_disk = sorted(p.stem for p in MSG_DIR.glob("*.msg"))
    assert on_disk == sorted(t.rsplit("/", 1)[1] for t in tsm.CUSTOM_TYPES)


def test_package_typestore_uses_msg_defs():
    store = tsm.get_typestore()
    assert tsm.msg_dir().resolve() == MSG_DIR.resolve()
    for typename, fields in EXPECTED_FIELDS.items():
        assert [(n, _type_str(d)) for n, d in store.fielddefs[typename][1]] == fields
    for typename in tsm.PUBLISHED_TYPES:
        assert typename in store.types


def test_msg_dir_env_var_and_errors(tmp_path, monkeypatch):
    alt = tmp_path / "msgs"
    shutil.copytree(MSG_DIR, alt)
    monkeypatch.setenv(tsm.MSG_DIR_ENV, str(alt))
    assert tsm.msg_dir() == alt
    assert set(tsm.load_msg_definitions()) == set(tsm.CUSTOM_TYPES)
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv(tsm.MSG_DIR_ENV, str(empty))
    with pytest.raises(DataFileError, match="EMPOSE_MSG_DIR"):
        tsm.msg_dir()
    (alt / "BodyEstimate.msg").unlink()
    with pytest.raises(DataFileError, match="BodyEstimate.msg"):
        tsm.load_msg_definitions(alt)
    bad = tmp_path / "bad"
    shutil.copytree(MSG_DIR, bad)
    (bad / "TrackerArray.msg").write_text("not_a_type header\n")
    with pytest.raises(DataFileError, match="TrackerArray"):
        tsm.get_typestore(bad)


def test_msg_dir_installed_layout(tmp_path, monkeypatch):
    monkeypatch.delenv(tsm.MSG_DIR_ENV, raising=False)
    prefix = tmp_path / "install" / "empose_ros"
    share = prefix / "share" / "empose_ros" / "msg_defs"
    share.mkdir(parents=True)
    for p in MSG_DIR.glob("*.msg"):
        shutil.copy(p, share)
    fake_module = prefix / "lib" / "python3.12" / "site-packages" / "empose_ros" / "msgs" / "typestore.py"
    assert tsm.msg_dir(fake_module) == share.resolve()


def test_setup_and_cmake_install_every_msg_file():
    setup = (REPO / "setup.py").read_text()
    assert "'share/' + package_name + '/msg_defs', 'msg_defs/msg/*.msg'" in setup
    cmake = (REPO / "msg_defs" / "CMakeLists.txt").read_text()
    for p in MSG_DIR.glob("*.msg"):
        assert f'"msg/{p.name}"' in cmake
    assert "DEPENDENCIES builtin_interfaces std_msgs geometry_msgs" in cmake
    root = ET.parse(REPO / "msg_defs" / "package.xml").getroot()
    assert root.get("format") == "3" and root.findtext("name") == "empose_msgs"
    assert root.findtext("member_of_group") == "rosidl_interface_packages"
    assert {e.text for e in root.findall("buildtool_depend")} == {"ament_cmake", "rosidl_default_generators"}
    assert {e.text for e in root.findall("depend")} == {"builtin_interfaces", "std_msgs", "geometry_msgs"}
    assert [e.text for e in root.findall("exec_depend")] == ["rosidl_default_runtime"]


@pytest.mark.parametrize("typename", sorted(PINNED_HASHES))
def test_type_hashes_pinned(typename):
    assert tsm.type_hash(typename) == PINNED_HASHES[typename]


def test_type_hash_char_fields_follow_rosidl():
    store = tsm.get_typestore()
    assert store.hash_rihs01("rmw_dds_common/msg/ParticipantEntitiesInfo") != PARTICIPANT_ENTITIES_INFO
    assert tsm.type_hash("rmw_dds_common/msg/ParticipantEntitiesInfo") == PARTICIPANT_ENTITIES_INFO


def test_type_hash_ignores_comments_but_not_fields(tmp_path):
    alt = tmp_path / "m"
    shutil.copytree(MSG_DIR, alt)
    p = alt / "TrackerArray.msg"
    p.write_text("# an extra comment\n" + p.read_text())
    store = tsm.get_typestore(alt)
    assert tsm.type_hash(tsm.TRACKER_ARRAY, store) == PINNED_HASHES[tsm.TRACKER_ARRAY]
    alt2 = tmp_path / "m2"
    shutil.copytree(MSG_DIR, alt2)
    p2 = alt2 / "TrackerArray.msg"
    p2.write_text(p2.read_text().replace("uint64 frame", "uint32 frame"))
    assert tsm.type_hash(tsm.TRACKER_ARRAY, tsm.get_typestore(alt2)) != PINNED_HASHES[tsm.TRACKER_ARRAY]


def test_dds_typename_and_errors():
    assert tsm.dds_typename("empose_msgs/msg/TrackerArray") == "empose_msgs::msg::dds_::TrackerArray_"
    with pytest.raises(InputError, match="pkg/msg/Name"):
        tsm.dds_typename("TrackerArray")
    with pytest.raises(InputError, match="not in the typestore"):
        tsm.type_hash("empose_msgs/msg/Nope")


# --------------------------------------------------------------------------------------------------------
# samples of every published type

def _rot(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _samples():
    rng = np.random.default_rng(7)
    stamp = 1_712_345_678_987_654_321
    s = [
        GOLDEN_TOOL.sample_tracker_frame(),
        cv.TrackerFrame(stamp_ns=stamp, frame_id="em", frame=2 ** 64 - 1,
                        names=tuple(f"capteur_é{i}" for i in range(12)), positions=rng.normal(size=(12, 3)), quaternions=_rot(rng, 12),
                        valid=rng.random(12) > 0.3),
        cv.TrackerFrame(stamp_ns=0, frame_id="", frame=0, names=(), positions=np.zeros((0, 3)),
                        quaternions=np.zeros((0, 4)), valid=np.zeros(0, bool)),
        GOLDEN_TOOL.sample_body_estimate(),
        cv.BodyEstimateMsgData(stamp_ns=stamp, frame_id="w", frame=3, valid=False, model="smplh",
                               invalid_reason="4 of 6 sensors invalid", estimator="two_stage",
                               latency_ns=-5),
        cv.JointStateData(stamp_ns=stamp, names=("a_x", "a_y", "b"), position=rng.normal(size=3),
                          velocity=rng.normal(size=3)),
        cv.TFMessageData(()),
        cv.transforms_from_arrays(stamp, "world", ("pelvis", "head", "l_wrist"), rng.normal(size=(3, 3)),
                                  _rot(rng, 3)),
        cv.StampedPose(stamp, "robot_base_link", rng.normal(size=3), _rot(rng, 1)[0]),
        cv.PoseArrayData(stamp, "em", rng.normal(size=(6, 3)), _rot(rng, 6)),
        cv.MarkerArrayData((
            cv.sphere_list_marker(stamp, "world", "joints", 0, rng.normal(size=(22, 3)), 0.05,
                                  (1, 0.5, 0, 1)),
            cv.line_list_marker(stamp, "world", "bones", 1, rng.normal(size=(21, 3)),
                                rng.normal(size=(21, 3)), 0.01, (0.2, 0.2, 1.0, 0.8)),
            cv.MarkerData(ns="text", id=-4, type=cv.MARKER_TEXT, text="lgd_rnn 120 Hz", lifetime_ns=10 ** 8,
                          points=rng.normal(size=(2, 3)), colors=rng.random((2, 4)), frame_locked=True),
            cv.MarkerData(ns="", id=0, type=0, action=cv.MARKER_DELETEALL))),
        cv.DiagnosticArrayData(stamp, (
            cv.DiagnosticStatusData(cv.DIAG_OK, "empose: rate", "120.0 Hz", "em0",
                                    {"rate_hz": 120.0, "drops": 0}),
            cv.DiagnosticStatusData(cv.DIAG_ERROR, "empose: sensors", "l_wrist lost"))),
        '<?xml version="1.0"?><robot name="body_0"><link name="pelvis"/></robot>',
        "",
    ]
    return s


SAMPLES = _samples()
IDS = [f"{i}-{cv.msg_typename(s).rsplit('/', 1)[1]}" for i, s in enumerate(SAMPLES)]


def test_samples_cover_every_published_type():
    assert {cv.msg_typename(s) for s in SAMPLES} == set(tsm.PUBLISHED_TYPES)


@pytest.mark.parametrize("data", SAMPLES, ids=IDS)
def test_roundtrip_conversion_cdr_exact(data):
    msg = cv.to_msg(data)
    typename = cv.msg_typename(data)
    assert msg.__msgtype__ == typename
    raw = cv.serialize(msg)
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR_LE encapsulation, options 0
    back = cv.from_msg(cv.deserialize(raw, typename))
    assert back == data
    assert cv.serialize(cv.to_msg(back)) == raw


@pytest.mark.parametrize("data", SAMPLES, ids=IDS)
def test_cyclonedds_bytes_equal_rosbags(data):
    dds = pytest.importorskip("empose_ros.msgs.dds_types")
    msg = cv.to_msg(data)
    typename = cv.msg_typename(data)
    raw = cv.serialize(msg)
    assert dds.dds_serialize(msg) == raw
    assert cv.from_msg(dds.dds_deserialize(raw, typename)) == data
    padded = raw + b"\x00" * (-len(raw) % 4)  # what a DDS writer sends
    assert cv.from_msg(cv.deserialize(padded, typename)) == data


def test_dds_classes_are_final_rmw_named():
    dds = pytest.importorskip("empose_ros.msgs.dds_types")
    cls = dds.dds_type(tsm.TRACKER_ARRAY)
    assert cls.__idl_typename__ == "empose_msgs::msg::dds_::TrackerArray_"
    assert dds.dds_type("std_msgs/msg/Header").__idl_typename__ == "std_msgs::msg::dds_::Header_"
    assert "extensibility" not in cls.__idl_annotations__
    assert cls is dds.empose_msgs__msg__TrackerArray
    default = cls()
    assert default.names == [] and default.header.stamp.sec == 0
    assert default.serialize()[:4] == b"\x00\x01\x00\x00"


# --------------------------------------------------------------------------------------------------------
# wire format


@pytest.mark.parametrize("name", ["tracker_array.bin", "body_estimate.bin"])
def test_golden_bytes(name):
    typename, raw = GOLDEN_TOOL.golden_messages()[name]
    golden = (GOLDEN / name).read_bytes()
    assert raw == golden
    dds = pytest.importorskip("empose_ros.msgs.dds_types")
    assert dds.dds_serialize(cv.deserialize(golden, typename)) == golden
    sample = (GOLDEN_TOOL.sample_tracker_frame() if name.startswith("tracker")
              else GOLDEN_TOOL.sample_body_estimate())
    assert cv.from_msg(cv.deserialize(golden, typename)) == sample


def test_little_endian_layout_by_hand():
    assert cv.serialize(cv.string_msg("abc")) == bytes.fromhex("00010000 04000000 61626300")
    raw = (GOLDEN / "tracker_array.bin").read_bytes()
    f = GOLDEN_TOOL.sample_tracker_frame()
    sec, nsec, flen = struct.unpack_from("<iII", raw, 4)
    assert sec * 10 ** 9 + nsec == f.stamp_ns
    assert raw[16:16 + flen] == b"em_source\x00"
    off = 16 + flen
    off += -(off - 4) % 8  # uint64 aligned to 8 relative to the end of the 4-byte header
    assert struct.unpack_from("<Q", raw, off)[0] == 4242


def test_big_endian_input_accepted():
    msg = cv.to_msg(GOLDEN_TOOL.sample_tracker_frame())
    be = bytes(tsm.get_typestore().serialize_cdr(msg, tsm.TRACKER_ARRAY, little_endian=False))
    assert be[:2] == b"\x00\x00"
    assert cv.from_msg(cv.deserialize(be, tsm.TRACKER_ARRAY)) == GOLDEN_TOOL.sample_tracker_frame()


# --------------------------------------------------------------------------------------------------------
# conventions and errors


def test_stamps_split_and_durations():
    t = cv.time_msg(1_500_000_001)
    assert (t.sec, t.nanosec) == (1, 500_000_001)
    d = cv.duration_msg(-1)
    assert (d.sec, d.nanosec) == (-1, 999_999_999) and cv.duration_to_ns(d) == -1
    with pytest.raises(InputError, match="stamp_ns"):
        cv.time_msg(-1)
    with pytest.raises(InputError, match="stamp_ns"):
        cv.time_msg(2 ** 31 * 10 ** 9)
    with pytest.raises(InputError, match="integer"):
        cv.time_msg(1.5)


def test_tracker_frame_canonicalises_invalid_sensors_to_nan():
    f = cv.TrackerFrame(stamp_ns=5, frame_id="em", frame=1, names=("a", "b"),
                        positions=[[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]],
                        quaternions=[[0, 0, 0, 1], [0, 0, 0, 1]],
                        valid=np.array([True, False]))
    assert np.array_equal(f.positions[0], [1.0, 2.0, 3.0])
    assert np.isnan(f.positions[1]).all() and np.isnan(f.quaternions[1]).all()
    assert f.sensor_stamps_ns.tolist() == [5, 5] and f.quality is None
    msg = cv.to_msg(f)
    assert all(p.header.frame_id == "em" for p in msg.poses)
    assert len(msg.quality) == 0


def _frame(**kw):
    args = dict(stamp_ns=1, frame_id="em", frame=1, names=("a", "b"), positions=np.zeros((2, 3)),
                quaternions=[[0, 0, 0, 1], [0, 0, 0, 1]], valid=np.array([True, True]))
    args.update(kw)
    return cv.TrackerFrame(**args)


@pytest.mark.parametrize("kw, match", [
    (dict(positions=np.zeros((3, 3))), "positions: shape"),
    (dict(positions=[[0, 0, np.nan], [0, 0, 0]]), "positions: NaN"),
    (dict(quaternions=[[0, 0, 0, 2], [0, 0, 0, 1]]), "unit quaternion"),
    (dict(valid=np.array([1, 1])), "valid: dtype"),
    (dict(names=("a", "a")), "duplicate"),
    (dict(quality=[0.5, 1.5]), "quality"),
    (dict(frame=-1), "frame"),
    (dict(sensor_stamps_ns=np.array([1.0, 2.0])), "sensor_stamps_ns"),
])
def test_tracker_frame_rejects(kw, match):
    with pytest.raises(InputError, match=match):
        _frame(**kw)


def test_tracker_frame_from_msg_rejects_inconsistent_messages():
    msg = cv.to_msg(_frame())
    msg.poses[1].header.frame_id = "elsewhere"
    with pytest.raises(InputError, match=r"poses\[1\].header.frame_id 'elsewhere'"):
        cv.from_msg(msg)
    msg = cv.to_msg(_frame())
    msg.valid = np.array([True])
    with pytest.raises(InputError, match="expected equal lengths"):
        cv.from_msg(msg)
    msg = cv.to_msg(_frame())
    msg.poses[0].header.frame_id = ""  # empty = the header's frame
    assert cv.from_msg(msg) == _frame()


def test_body_estimate_rules():
    ok = GOLDEN_TOOL.sample_body_estimate()
    assert ok.body_pose.shape == (21, 3) and ok.body_pose.dtype == np.float32
    msg = cv.to_msg(ok)
    assert len(msg.body_pose) == 63 and msg.body_pose[3] == ok.body_pose[1, 0]  # joint-major
    assert cv.BodyEstimateMsgData(stamp_ns=0, frame_id="", frame=0, valid=True, root_orientation=[0, 0, 0, 1],
                                  body_pose=np.zeros(63), root_translation=[0, 0, 0],
                                  confidence=0.1).confidence == float(np.float32(0.1))
    base = dict(stamp_ns=0, frame_id="", frame=0, valid=True, root_orientation=[0, 0, 0, 1],
                body_pose=np.zeros((21, 3)), root_translation=[0, 0, 0])
    for kw, match in [(dict(invalid_reason="x"), "invalid_reason"),
                      (dict(body_pose=np.zeros((20, 3))), "body_pose"),
                      (dict(root_translation=[0, np.nan, 0]), "root_translation"),
                      (dict(root_orientation=[0, 0, 0, 0]), "unit quaternion"),
                      (dict(confidence=1.5), "confidence"), (dict(confidence=np.nan), "confidence"),
                      (dict(joint_names=("a",)), "joint_positions: shape"),
                      (dict(valid=False), "invalid_reason: empty")]:
        with pytest.raises(InputError, match=match):
            cv.BodyEstimateMsgData(**{**base, **kw})
    bad = cv.to_msg(ok)
    bad.body_pose = bad.body_pose[:62].copy()
    with pytest.raises(InputError, match="BodyEstimate frame 4242: body_pose has 62 values"):
        cv.from_msg(bad)
    invalid = cv.to_msg(SAMPLES[4])
    assert np.isnan([invalid.root_translation.x, invalid.root_orientation.w]).all()
    assert len(invalid.body_pose) == 0 and not invalid.valid


def test_serialize_refuses_wrong_dtypes_rosbags_would_corrupt():
    msg = cv.to_msg(cv.JointStateData(stamp_ns=1, names=("a", "b"), position=[1.0, 2.0]))
    msg.position = np.array([1, 2])  # int64: rosbags alone writes these 16 bytes as two garbage doubles
    with pytest.raises(InputError,
                       match=r"JointState.position: expected a 1-D numpy float64 array, got int64"):
        cv.serialize(msg)
    msg.position = [1.0, 2.0]
    with pytest.raises(InputError, match="got list"):
        cv.serialize(msg)
    ta = cv.to_msg(_frame())
    ta.poses[0].header = cv.time_msg(0)
    with pytest.raises(InputError, match=r"TrackerArray.poses\[0\].header: is a builtin_interfaces/msg/Time"):
        cv.serialize(ta)
    with pytest.raises(InputError, match="unknown message type"):
        cv.serialize(msg, "nope/msg/Nope")


def test_deserialize_rejects_bad_bytes():
    raw = (GOLDEN / "tracker_array.bin").read_bytes()
    with pytest.raises(InputError, match="not a valid message"):
        cv.deserialize(raw[:-10], tsm.TRACKER_ARRAY)
    with pytest.raises(InputError, match="encapsulation header"):
        cv.deserialize(b"\x00\x07\x00\x00" + raw[4:], tsm.TRACKER_ARRAY)
    with pytest.raises(InputError, match="not a valid message"):
        cv.deserialize(raw + b"\x00" * 8, tsm.TRACKER_ARRAY)


def test_dispatch_errors():
    with pytest.raises(InputError, match="no ROS message for int"):
        cv.to_msg(3)
    with pytest.raises(InputError, match="no converter"):
        cv.from_msg(cv.time_msg(0))
    with pytest.raises(InputError, match="frame names"):
        cv.StampedTransform(0, "world", "world", np.zeros(3), [0, 0, 0, 1])


def test_layering_no_ros_in_core_no_cyclonedds_in_convert():
    core = REPO / "empose_core"
    for path in core.rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        for banned in ("import empose_ros", "from empose_ros", "import rosbags", "from rosbags",
                       "import cyclonedds", "from cyclonedds", "import rclpy", "from rclpy"):
            assert banned not in text, f"{path.relative_to(REPO)} contains {banned!r}"
    code = ("import sys, empose_ros.msgs.convert as c; c.serialize(c.string_msg('x')); "
            "print('cyclonedds' in sys.modules, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
