"""Body models: SMPL / SMPL-H / SMPL-X files, the embedded default, and torch skinning.

Frames and units: SMPL frame (metres, y up, facing +z, +x = the subject's left), radians.

    data = load_body_model_file("neutral/model.npz")   # or load_default_body_model_data()
    bm = BodyModel(data, num_betas=10, dtype=torch.float32)
    out = bm(pose, betas, trans)    # vertices (B, V, 3), joints (B, J, 3), joint_rotations (B, J, 3, 3)
    sub = bm.vertex_subset(ids)     # cheap evaluation of a few vertices (tracker sites)
"""
from empose_core.bodymodel.default import (DEFAULT_BODY_MODEL_PATH, default_body_model, load_body_model_data,
                                           load_default_body_model_data)
from empose_core.bodymodel.files import (BodyModelData, body_model_data_from_arrays, detect_model_type,
                                         file_sha256, load_body_model_file)
from empose_core.bodymodel.model import BodyModel, BodyOutput, VertexSubset
from empose_core.bodymodel.skeleton import (SMPL_BODY_JOINT_NAMES, SMPL_BODY_PARENTS, SMPL_JOINT_NAMES,
                                            SMPL_PARENTS, SMPLH_JOINT_NAMES, SMPLH_PARENTS, SMPLX_JOINT_NAMES,
                                            SMPLX_PARENTS)

__all__ = [
    "BodyModel", "BodyModelData", "BodyOutput", "VertexSubset", "DEFAULT_BODY_MODEL_PATH",
    "body_model_data_from_arrays", "default_body_model", "detect_model_type", "file_sha256",
    "load_body_model_data", "load_body_model_file", "load_default_body_model_data",
    "SMPL_BODY_JOINT_NAMES", "SMPL_BODY_PARENTS", "SMPL_JOINT_NAMES", "SMPL_PARENTS",
    "SMPLH_JOINT_NAMES", "SMPLH_PARENTS", "SMPLX_JOINT_NAMES", "SMPLX_PARENTS",
]
