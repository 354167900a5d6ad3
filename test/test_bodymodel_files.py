"""Model files: npz / pkl loaders, the restricted unpickler, model-type detection, validation errors."""
import hashlib
import io
import os
import pickle
import subprocess

import numpy as np
import pytest
import torch
from synthetic_models import (Ch, Select, chumpy_pickle_bytes, make_model_arrays, write_npz, write_pkl, write_smpl_pkl,
                              write_smplh_npz, write_smplh_pkl, write_smplx_npz)

from empose_core.bodymodel import (SMPL_JOINT_NAMES, SMPL_PARENTS, SMPLH_JOINT_NAMES, SMPLH_PARENTS, SMPLX_PARENTS,
                                   BodyModel, body_model_data_from_arrays, detect_model_type, load_body_model_file)
from empose_core.bodymodel.unpickle import RestrictedUnpickler, restricted_load
from empose_core.errors import ModelFileError, UnsafePickleError

SMALL = 600  # vertices: fast, still several rings per tube


@pytest.fixture(scope="module")
def smplh_arrays():
    return make_model_arrays("smplh", num_vertices=SMALL)


def test_amass_smplh_npz(tmp_path):
    path = write_smplh_npz(tmp_path / "model.npz")
    d = load_body_model_file(path)
    assert (d.model_type, d.num_vertices, d.num_joints, d.num_betas) == ("smplh", 6890, 52, 16)
    assert d.v_template.dtype == np.float64 and d.posedirs.shape == (6890, 3, 459)
    assert d.faces.dtype == np.int64 and d.parents.dtype == np.int64
    assert d.parents[0] == -1 and d.parents.tolist() == list(SMPLH_PARENTS)  # from 4294967295
    assert d.joint_names == SMPLH_JOINT_NAMES and d.name == "model.npz"
    assert d.sha256 == hashlib.sha256(path.read_bytes()).hexdigest() and d.source == str(path.resolve())
    assert not d.v_template.flags.writeable  # shared read-only arrays


@pytest.mark.parametrize("sparse_module", ["scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse"])
def test_smpl_pkl_with_chumpy_and_sparse_regressor(tmp_path, sparse_module):
    arrays = make_model_arrays("smpl", num_vertices=SMALL, num_betas=10)
    path = write_smpl_pkl(tmp_path / "basicmodel.pkl", num_vertices=SMALL, sparse_module=sparse_module)
    assert f"c{sparse_module}\ncsc_matrix".encode() in path.read_bytes() and b"cchumpy.ch\nCh" in path.read_bytes()
    d = load_body_model_file(path)
    assert (d.model_type, d.num_joints, d.num_betas) == ("smpl", 24, 10)
    assert d.parents.tolist() == list(SMPL_PARENTS) and d.joint_names == SMPL_JOINT_NAMES
    np.testing.assert_array_equal(d.J_regressor, arrays["J_regressor"])  # sparse -> dense, exact
    np.testing.assert_array_equal(d.shapedirs, arrays["shapedirs"])      # chumpy 'x'


def test_python2_pickle_needs_latin1(tmp_path, smplh_arrays):
    path = write_pkl(tmp_path / "py2.pkl", smplh_arrays, python2=True)
    with pytest.raises(UnicodeDecodeError):  # Python-2 str array data: not readable as ASCII
        RestrictedUnpickler(io.BytesIO(path.read_bytes()), encoding="ASCII").load()
    d = load_body_model_file(path)
    np.testing.assert_array_equal(d.weights, smplh_arrays["weights"])
    p3 = write_pkl(tmp_path / "py3.pkl", smplh_arrays, python2=False)  # bytes via _codecs.encode
    assert b"c_codecs\nencode" in p3.read_bytes()
    np.testing.assert_array_equal(load_body_model_file(p3).posedirs, smplh_arrays["posedirs"])


def test_pkl_and_npz_give_identical_outputs(tmp_path):
    a = load_body_model_file(write_smplh_npz(tmp_path / "m.npz", num_vertices=SMALL))
    b = load_body_model_file(write_smplh_pkl(tmp_path / "m.pkl", num_vertices=SMALL))
    for key in ("v_template", "faces", "J_regressor", "weights", "posedirs", "shapedirs", "parents"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    g = torch.Generator().manual_seed(0)
    pose, betas = 0.4 * torch.randn(3, 52, 3, generator=g), torch.randn(3, 16, generator=g)
    oa = BodyModel(a, num_betas=16)(pose, betas)
    ob = BodyModel(b, num_betas=16)(pose, betas)
    assert torch.equal(oa.vertices, ob.vertices) and torch.equal(oa.joints, ob.joints)


def test_smplx_npz_keeps_shape_and_expression_apart(tmp_path):
    d = load_body_model_file(write_smplx_npz(tmp_path / "SMPLX_NEUTRAL.npz", num_vertices=1000))
    assert (d.model_type, d.num_joints, d.num_betas) == ("smplx", 55, 10)
    assert d.expression_dirs.shape == (1000, 3, 10) and d.parents.tolist() == list(SMPLX_PARENTS)
    arrays = make_model_arrays("smplx", num_vertices=1000, num_betas=300, num_expression=100)
    d = load_body_model_file(write_npz(tmp_path / "v11.npz", arrays))
    assert d.num_betas == 300 and d.expression_dirs.shape == (1000, 3, 100)
    np.testing.assert_array_equal(d.expression_dirs, arrays["shapedirs"][:, :, 300:])
    out = BodyModel(d, num_betas=10)(torch.zeros(1, 55, 3))
    assert out.vertices.shape == (1, 1000, 3)


def test_model_type_detection():
    assert [detect_model_type(p, j) for p, j in ((207, 24), (459, 52), (486, 55))] == ["smpl", "smplh", "smplx"]
    assert [detect_model_type(0, j) for j in (24, 52, 55)] == ["smpl", "smplh", "smplx"]
    with pytest.raises(ModelFileError, match="459 pose components .* 24 joints"):
        detect_model_type(459, 24, "x.npz")
    with pytest.raises(ModelFileError, match="30 joints"):
        detect_model_type(0, 30)


def test_zero_sized_posedirs_and_missing_kintree(smplh_arrays):
    arrays = dict(smplh_arrays, posedirs=np.zeros((SMALL, 3, 0)))
    del arrays["kintree_table"]
    d = body_model_data_from_arrays(arrays, label="m.npz")
    assert d.model_type == "smplh" and not d.has_posedirs and d.parents.tolist() == list(SMPLH_PARENTS)
    out = BodyModel(d)(torch.full((2, 22, 3), 0.2))
    assert torch.isfinite(out.vertices).all()


def _bad(arrays, **changes):
    out = dict(arrays)
    for k, v in changes.items():
        if v is None:
            del out[k]
        else:
            out[k] = v
    return out


@pytest.mark.parametrize("change, match", [
    (dict(weights=None), r"missing key\(s\) 'weights'"),
    (dict(weights=np.full((SMALL - 1, 52), 1 / 52)), r"'weights' has shape \(599, 52\), expected \(600, 52\)"),
    (dict(J_regressor=np.zeros((52, 10))), r"'J_regressor' has shape \(52, 10\), expected \(J, 600\)"),
    (dict(shapedirs=np.zeros((SMALL, 2, 16))), r"'shapedirs' has shape \(600, 2, 16\)"),
    (dict(posedirs=np.zeros((SMALL, 3, 207))), "207 pose components .* 52 joints"),
    (dict(posedirs=np.zeros((SMALL, 3, 100))), "100 pose components"),
    (dict(f=np.array([[0, 1, SMALL]])), r"'f' has vertex indices in \[0, 600\]"),
    (dict(f=np.array([[0, 1, 2, 3]])), r"'f' has shape \(1, 4\)"),
    (dict(v_template="abc"), "'v_template' is not a numeric array"),
    (dict(kintree_table=np.stack([np.r_[-1, np.arange(51) + 1], np.arange(52)])), "joint 1 has parent 1"),
    (dict(kintree_table=np.zeros((2, 24))), r"'kintree_table' has shape \(2, 24\)"),
    (dict(weights=np.full((SMALL, 52), 0.5)), "'weights' rows must sum to 1"),
])
def test_bad_model_files_name_key_and_problem(smplh_arrays, change, match):
    with pytest.raises(ModelFileError, match=match) as exc:
        body_model_data_from_arrays(_bad(smplh_arrays, **change), label="bad.npz")
    assert str(exc.value).startswith("bad.npz: ")


def test_non_finite_values_name_the_key(tmp_path, smplh_arrays):
    sd = smplh_arrays["shapedirs"].copy()
    sd[3, 1, 2] = np.nan
    path = write_npz(tmp_path / "nan.npz", dict(smplh_arrays, shapedirs=sd))
    with pytest.raises(ModelFileError, match=r"nan.npz: key 'shapedirs' contains 1 non-finite"):
        load_body_model_file(path)


def test_unreadable_files(tmp_path, smplh_arrays):
    with pytest.raises(ModelFileError, match="missing.npz: body-model file not found"):
        load_body_model_file(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    with pytest.raises(ModelFileError, match="junk.npz: not a readable .npz"):
        load_body_model_file(tmp_path / "junk.npz")
    (tmp_path / "model.obj").write_text("v 0 0 0\n")
    with pytest.raises(ModelFileError, match="unknown body-model file type '.obj'"):
        load_body_model_file(tmp_path / "model.obj")
    np.savez(tmp_path / "objects.npz", **dict(smplh_arrays, weights=np.array([{"a": 1}], dtype=object)))
    with pytest.raises(ModelFileError, match="key 'weights' cannot be read without pickle"):
        load_body_model_file(tmp_path / "objects.npz")
    good = write_smplh_pkl(tmp_path / "good.pkl", num_vertices=SMALL).read_bytes()
    (tmp_path / "cut.pkl").write_bytes(good[: len(good) // 2])
    with pytest.raises(ModelFileError, match="cut.pkl: not a readable pickle"):
        load_body_model_file(tmp_path / "cut.pkl")
    (tmp_path / "list.pkl").write_bytes(pickle.dumps([1, 2], protocol=2))
    with pytest.raises(ModelFileError, match="list.pkl: the pickle holds a list"):
        load_body_model_file(tmp_path / "list.pkl")


class _Evil:
    def __init__(self, func, arg):
        self.func, self.arg = func, arg

    def __reduce__(self):
        return (self.func, (self.arg,))


@pytest.mark.parametrize("make", [
    lambda m: (os.system, f"touch {m}"),
    lambda m: (eval, f"open({str(m)!r}, 'w').close()"),
    lambda m: (subprocess.call, ["touch", str(m)]),
])
def test_restricted_unpickler_refuses_code(tmp_path, smplh_arrays, make):
    marker = tmp_path / "ran"
    func, arg = make(marker)
    payload = dict(smplh_arrays, weights=_Evil(func, arg))  # hidden among valid arrays
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps(payload, protocol=2))
    with pytest.raises(UnsafePickleError, match=rf"evil.pkl: .*global '\w+\.{func.__name__}'"):
        load_body_model_file(path)
    with pytest.raises(UnsafePickleError):
        restricted_load(pickle.dumps(_Evil(func, arg), protocol=4))
    assert not marker.exists()


def test_chumpy_stand_ins():
    a = np.arange(12.0).reshape(3, 4)
    expr = Ch(a)  # a chumpy expression: no 'x' array in its state
    del expr.x
    expr.a = 1
    data = chumpy_pickle_bytes({"sel": Select(Ch(a), np.array([5, 0, 11]), (3, 1)), "plain": Ch(a)})
    assert b"cchumpy.reordering\nSelect" in data
    out = restricted_load(data)
    np.testing.assert_array_equal(out["plain"], a)
    np.testing.assert_array_equal(out["sel"], np.array([[5.0], [0.0], [11.0]]))
    with pytest.raises(ModelFileError, match=r"x.pkl: key 'posedirs': holds a chumpy expression \(chumpy.ch.Ch\)"):
        restricted_load(chumpy_pickle_bytes({"posedirs": expr}), "x.pkl")
    # protocol 0 (old Python 2 default): objects come through copy_reg._reconstructor
    data0 = chumpy_pickle_bytes({"plain": Ch(a)}, python2=False, protocol=0)
    assert b"ccopy_reg\n_reconstructor" in data0
    np.testing.assert_array_equal(restricted_load(data0)["plain"], a)
    with pytest.raises(UnsafePickleError, match="_reconstructor with 'ndarray'"):  # only for the stand-ins
        restricted_load(b"ccopy_reg\n_reconstructor\n(cnumpy\nndarray\nc__builtin__\nobject\nNtR.")


def test_unused_chumpy_expression_and_protocol5_pickles(tmp_path, smplh_arrays):
    expr = Ch(np.zeros(3))  # e.g. a derived 'J' expression: ignored, so it must not fail the load
    del expr.x
    expr.a = 1
    path = tmp_path / "expr.pkl"
    path.write_bytes(chumpy_pickle_bytes(dict(smplh_arrays, J=expr)))
    np.testing.assert_array_equal(load_body_model_file(path).v_template, smplh_arrays["v_template"])
    p5 = tmp_path / "p5.pkl"
    p5.write_bytes(pickle.dumps(smplh_arrays, protocol=5))
    assert b"_frombuffer" in p5.read_bytes()
    np.testing.assert_array_equal(load_body_model_file(p5).weights, smplh_arrays["weights"])
