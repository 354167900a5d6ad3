"""Convert a released EM-POSE model directory (``model.pth`` + ``config.json``) into an empose checkpoint.

Users who hold the released weights (reference-spec 5.4: ``<10-digit id>-<summary>/{config.json,
model.pth}``) get the paper's models in this runtime::

    from empose_core.models.reference_import import import_reference
    path, report = import_reference("1615631737-IEF-...", out="models/lgd_rnn_6_paper")
    est, info = load_checkpoint(path)

What happens:

1. ``config.json`` (the reference's command-line flags, reference-spec 8) is mapped to a
   :class:`~empose_core.models.config.ModelConfig` with ``normalisation='paper'``, no mask input
   and ``faithful_leaked_recon=True`` (as the ``paper_*`` configs). Architecture flags this runtime
   cannot represent (``m_skip_connections``, ``m_learn_init_state``, ``m_rnn_bidirectional``,
   ``use_marker_nor``), unknown ``m_*`` flags and derived sizes (``input_size``, ``input_iter_size``,
   ...) that disagree with the mapped architecture are errors. Training flags are kept in the
   checkpoint's ``config.reference_config``.
2. ``model.pth`` is read with ``torch.load(..., weights_only=True)``: only tensors and plain
   containers are unpickled; a pickle that asks for anything else (code, classes) is refused with
   :class:`~empose_core.errors.UnsafePickleError`. A bare state_dict or a dict holding one under
   ``model_state_dict``/``state_dict``/``model``/``net`` is accepted (the file's container is not
   documented, reference-spec 5.4 [VERIFY]); a ``module.`` prefix (DataParallel) is stripped.
3. The SMPL-H body model embedded in the reference's state_dict (its 169 placeholder parameters
   ``trans, root_orient, pose_body, pose_hand, betas`` and the buffers ``v_template, shapedirs,
   posedirs, J_regressor, weights, kintree_table, f``, reference-spec 2) is dropped: empose
   checkpoints never hold body-model data (reference-spec 10.13).
4. The network keys are mapped **by structure**, not by exact names below the part level:
   LGD parts are found by the spec's names (``rnn`` LSTM, ``pose_net_init``/``shape_net_init``
   Linear (LGD RNN) or MLP (LGD), ``pose_net_iter``/``shape_net_iter`` MLPs of Linear+BN+PReLU
   blocks); inside a part the modules are classified (LSTM, Linear, BatchNorm, PReLU) and
   matched in state_dict order, the input Linear by its input width and the output Linear by its
   output width. The baselines' part names are not in the spec: their LSTM, pose Linear (output 66),
   shape MLP (output 10) and ResNet blocks are found by structure alone [VERIFY with the released
   files]. Every shape is checked; keys left over on either side are reported and refused.

Frames/units of the converted model: those of the reference (``paper`` normalisation: first-frame
GT root frame, metres; theta axis-angle radians).
"""
from __future__ import annotations

import json
import os
import pickle
import re
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from empose_core.errors import EmposeError, InputError, ModelFileError, UnsafePickleError
from empose_core.models.config import ModelConfig
from empose_core.models.lgd import POSE_DIM, SHAPE_DIM

REFERENCE_WEIGHTS = "model.pth"
REFERENCE_CONFIG = "config.json"

#: The reference's defaults (reference-spec 8), used for flags missing from a config.json.
REFERENCE_DEFAULTS: dict[str, Any] = {
    "m_type": "rnn", "m_estimate_shape": False, "m_shape_hidden_size": 256, "m_fk_loss": 0.0, "m_dropout": 0.0,
    "m_hidden_size": 1024, "m_num_layers": 2, "m_learn_init_state": False, "m_bidirectional": False,
    "m_num_iterations": 4, "m_dropout_hidden": 0.0, "m_step_size": 0.1, "m_reprojection_loss_weight": 0.01,
    "m_shape_loss_weight": 1.0, "m_pose_loss_weight": 1.0, "m_average_shape": False, "m_use_gradient": False,
    "m_skip_connections": False, "m_no_batch_norm": False, "m_rnn_init": False, "m_rnn_denoiser": False,
    "m_rnn_bidirectional": False, "m_rnn_hidden_size": 512, "m_rnn_num_layers": 2,
    "use_marker_pos": False, "use_marker_ori": False, "use_marker_nor": False, "use_real_offsets": False,
    "offset_noise_level": 0, "n_markers": 12,
}
#: Non-architecture keys of a reference config.json (general, inputs, augmentation, learning, derived).
REFERENCE_OTHER_KEYS: frozenset[str] = frozenset({
    "experiment_id", "seed", "data_workers", "print_every", "eval_every", "tag", "test",
    "use_real_offsets", "offset_noise_level", "noise_num_markers", "spherical_noise_strength",
    "spherical_noise_length", "suppression_noise_length", "suppression_noise_value", "lr", "n_epochs",
    "bs_train", "bs_eval", "eval_window_size", "window_size", "load", "input_size", "output_size", "pose_size",
    "shape_size", "input_iter_size",
})
#: Flags that only affect training (kept in the checkpoint, unused at inference).
TRAINING_ONLY_FLAGS = frozenset({"m_fk_loss", "m_reprojection_loss_weight", "m_shape_loss_weight",
                                 "m_pose_loss_weight", "m_rnn_denoiser"})
_ARCH_FLAGS = frozenset(k for k in REFERENCE_DEFAULTS if k.startswith("m_")) | {
    "use_marker_pos", "use_marker_ori", "use_marker_nor", "n_markers"}

#: Leaf names of the SMPL-H body model the reference embeds in every state_dict (dropped).
SMPL_LEAVES = frozenset({
    "trans", "root_orient", "pose_body", "pose_hand", "pose_jaw", "pose_eye", "betas", "expression", "dmpls",
    "v_template", "shapedirs", "posedirs", "exprdirs", "dmpldirs", "J_regressor", "weights", "kintree_table",
    "f", "faces", "vert_ids", "init_trans", "init_root_orient", "init_pose_body", "init_pose_hand", "init_betas",
})
#: The 169 placeholder parameters among them (reference-spec 2).
SMPL_PLACEHOLDERS = frozenset({"trans", "root_orient", "pose_body", "pose_hand", "betas"})
_LSTM_LEAF = re.compile(r"^(weight|bias)_(ih|hh)_l\d+(_reverse)?$")
_STATE_CONTAINER_KEYS = ("model_state_dict", "state_dict", "model", "net", "network")


@dataclass
class ImportReport:
    """What a conversion did; ``lines()`` is the human-readable summary the CLI prints."""

    source: str
    kind: str
    sensors: str
    model: dict[str, Any]
    parameter_count: int = 0
    mapping: list[tuple[str, str, tuple[int, ...]]] = field(default_factory=list)   # (reference key, ours, shape)
    dropped: list[str] = field(default_factory=list)            # body-model keys not converted
    dropped_parameters: int = 0                                  # numel of the SMPL placeholder parameters
    dropped_buffer_bytes: int = 0
    training_flags: dict[str, Any] = field(default_factory=dict)  # recorded, unused at inference
    ignored_keys: list[str] = field(default_factory=list)       # unknown non-architecture config keys
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["mapping"] = [[a, b, list(s)] for a, b, s in self.mapping]
        return d

    def lines(self) -> list[str]:
        out = [f"reference model {self.source}: {self.kind}, {self.sensors} sensors, "
               f"{self.parameter_count:,} network parameters in {len(self.mapping)} tensors"]
        if self.dropped:
            out.append(f"dropped the embedded body model: {len(self.dropped)} tensors "
                       f"({self.dropped_parameters} placeholder parameters, {self.dropped_buffer_bytes / 1e6:.1f} MB "
                       f"of buffers); empose checkpoints never store body-model data")
        if self.ignored_keys:
            out.append(f"unknown config.json keys ignored: {', '.join(self.ignored_keys)}")
        out += [f"note: {n}" for n in self.notes]
        return out


# ------------------------------------------------------------------------------------------------
# config.json


def _flag_bool(flags: dict[str, Any], key: str, f: Path) -> bool:
    v = flags[key]
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)) and v in (0, 1):
        return bool(v)
    if isinstance(v, str) and v.lower() in ("true", "false"):
        return v.lower() == "true"
    raise ModelFileError(f"{f}: flag {key!r} must be true or false, got {v!r}")


def _flag_number(flags: dict[str, Any], key: str, f: Path, typ=float):
    v = flags[key]
    try:
        if isinstance(v, bool):
            raise ValueError
        x = typ(float(v)) if typ is int else float(v)
        if typ is int and float(v) != x:
            raise ValueError
        return x
    except (TypeError, ValueError):
        raise ModelFileError(f"{f}: flag {key!r} must be {'an integer' if typ is int else 'a number'}, "
                             f"got {v!r}") from None


def read_reference_config(model_dir: str | os.PathLike) -> dict[str, Any]:
    """The flags of ``MODEL_DIR/config.json`` (ModelFileError if missing or not a JSON object)."""
    d = Path(model_dir)
    if not d.is_dir():
        raise ModelFileError(f"{d}: not a directory; pass a released EM-POSE model folder "
                             f"(<id>-<summary>/ with {REFERENCE_CONFIG} and {REFERENCE_WEIGHTS})")
    f = d / REFERENCE_CONFIG
    if not f.is_file():
        raise ModelFileError(f"{f}: missing; a released EM-POSE model folder holds {REFERENCE_CONFIG} "
                             f"(the training flags) next to {REFERENCE_WEIGHTS}")
    try:
        flags = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{f}: not valid JSON ({exc})") from None
    if not isinstance(flags, dict):
        raise ModelFileError(f"{f}: expected a JSON object of flags, got {type(flags).__name__}")
    return flags


def reference_model_config(flags: dict[str, Any], source: str | os.PathLike = REFERENCE_CONFIG,
                           body_model: str = "default") -> tuple[ModelConfig, dict[str, Any], list[str], list[str]]:
    """Map reference flags (reference-spec 8) to a ModelConfig.

    Returns:
        ``(cfg, training_flags, ignored_keys, notes)``: the config (``normalisation='paper'``,
        ``use_mask=False``), the flags that only matter for training, unknown non-architecture keys
        (ignored) and notes for the report.
    Raises:
        ModelFileError: unknown ``m_*`` flags, unsupported or invalid values, or derived sizes
            (``input_size``, ``input_iter_size``, ``output_size``/``pose_size``, ``shape_size``) that
            disagree with the mapped architecture; the message names ``source`` and the flag.
    """
    f = Path(source)
    unknown_arch = sorted(k for k in flags if k.startswith("m_") and k not in _ARCH_FLAGS)
    if unknown_arch:
        raise ModelFileError(f"{f}: unknown architecture flag(s) {unknown_arch}: this importer knows the flags of "
                             "reference-spec 8 only and cannot tell what the network looks like")
    ignored = sorted(k for k in flags if k not in _ARCH_FLAGS and k not in REFERENCE_OTHER_KEYS)
    fl = {**REFERENCE_DEFAULTS, **flags}
    notes: list[str] = []
    m_type = str(fl["m_type"]).lower()
    if m_type not in ("rnn", "resnet", "ief", "lgd"):
        raise ModelFileError(f"{f}: flag 'm_type' = {fl['m_type']!r} is unknown; expected one of "
                             "['rnn', 'resnet', 'ief', 'lgd']")
    n_markers = _flag_number(fl, "n_markers", f, int)
    if n_markers not in (6, 12):
        raise ModelFileError(f"{f}: flag 'n_markers' = {fl['n_markers']!r}; the reference allows only 6 or 12")
    b = {k: _flag_bool(fl, k, f) for k in ("use_marker_pos", "use_marker_ori", "use_marker_nor", "m_estimate_shape",
                                           "m_learn_init_state", "m_bidirectional", "m_average_shape",
                                           "m_use_gradient", "m_skip_connections", "m_no_batch_norm", "m_rnn_init",
                                           "m_rnn_bidirectional", "m_rnn_denoiser")}
    for key, why in (("use_marker_nor", "sensor normals are not a network input (the reference rejects it too)"),
                     ("m_skip_connections", "the MLPs here have no skip connections"),
                     ("m_learn_init_state", "learned initial LSTM states are not supported (and swapped in the "
                                            "reference, reference-spec 5.1)")):
        if b[key]:
            raise ModelFileError(f"{f}: flag {key!r} = true is not supported: {why}")
    if not (b["use_marker_pos"] or b["use_marker_ori"]):
        raise ModelFileError(f"{f}: flags 'use_marker_pos' and 'use_marker_ori' are both false: the model has no input")
    is_lgd = m_type in ("ief", "lgd")
    if is_lgd and b["m_rnn_init"] and b["m_rnn_bidirectional"]:
        raise ModelFileError(f"{f}: flag 'm_rnn_bidirectional' = true: the reference's bidirectional LGD RNN init "
                             "is broken (1024-wide input to 512-wide heads, reference-spec 5.2) and not supported")
    common = dict(sensors=str(n_markers), normalisation="paper", use_mask=False, use_positions=b["use_marker_pos"],
                  use_orientations=b["use_marker_ori"], body_model=body_model, faithful_leaked_recon=True,
                  average_shape=b["m_average_shape"])
    try:
        if is_lgd:
            cfg = ModelConfig(kind="lgd_rnn" if b["m_rnn_init"] else "lgd",
                              rnn_hidden=_flag_number(fl, "m_rnn_hidden_size", f, int),
                              rnn_layers=_flag_number(fl, "m_rnn_num_layers", f, int),
                              hidden=_flag_number(fl, "m_hidden_size", f, int),
                              num_blocks=_flag_number(fl, "m_num_layers", f, int),
                              num_iterations=_flag_number(fl, "m_num_iterations", f, int),
                              step_size=_flag_number(fl, "m_step_size", f),
                              input_dropout=_flag_number(fl, "m_dropout", f),
                              mlp_dropout=_flag_number(fl, "m_dropout_hidden", f),
                              batch_norm=not b["m_no_batch_norm"], use_gradient=b["m_use_gradient"], **common)
        else:
            cfg = ModelConfig(kind="resnet" if m_type == "resnet" else "birnn",
                              hidden=_flag_number(fl, "m_hidden_size", f, int),
                              num_layers=_flag_number(fl, "m_num_layers", f, int),
                              bidirectional=b["m_bidirectional"], causal=False,
                              input_dropout=_flag_number(fl, "m_dropout", f),
                              shape_hidden=_flag_number(fl, "m_shape_hidden_size", f, int),
                              shape_dropout=_flag_number(fl, "m_dropout_hidden", f), **common)
            if not b["m_estimate_shape"]:
                notes.append("the reference model does not estimate shape (m_estimate_shape false; its evaluation "
                             "used the GT shape): the converted shape head outputs zeros (the mean shape)")
    except InputError as exc:
        raise ModelFileError(f"{f}: {exc}") from None
    if is_lgd and b["m_no_batch_norm"]:
        notes.append("m_no_batch_norm: the MLPs have no BatchNorm")
    if b["m_rnn_denoiser"]:
        notes.append("m_rnn_denoiser is set but unused by the reference code; ignored")
    _check_derived(cfg, fl, flags, f)
    derived = ("input_size", "output_size", "pose_size", "shape_size", "input_iter_size")
    training = {k: flags[k] for k in sorted(flags)
                if k in TRAINING_ONLY_FLAGS or (k in REFERENCE_OTHER_KEYS and k not in derived)}
    return cfg, training, ignored, notes


def _check_derived(cfg: ModelConfig, fl: dict[str, Any], given: dict[str, Any], f: Path) -> None:
    from empose_core.models.features import input_size

    d = input_size(cfg.num_sensors, cfg.use_positions, cfg.use_orientations, False)
    want = {"input_size": d, "output_size": POSE_DIM, "pose_size": POSE_DIM, "shape_size": SHAPE_DIM}
    if cfg.is_lgd:
        want["input_iter_size"] = d + (POSE_DIM + SHAPE_DIM) * (2 if cfg.use_gradient else 1)
    for key, value in want.items():
        if key in given:
            got = _flag_number(fl, key, f, int)
            if got != value:
                raise ModelFileError(f"{f}: {key} = {got} but the flags describe a {cfg.kind} with {cfg.sensors} "
                                     f"sensors whose {key} is {value}: config.json and the architecture disagree")


# ------------------------------------------------------------------------------------------------
# model.pth


def read_reference_state(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The tensors of a reference ``model.pth``, loaded with ``weights_only=True``.

    Raises:
        UnsafePickleError: the pickle asks for anything but tensors and plain containers (never executed).
        ModelFileError: missing, unreadable, or no state_dict inside.
    """
    f = Path(path)
    if not f.is_file():
        raise ModelFileError(f"{f}: missing; a released EM-POSE model folder holds {REFERENCE_WEIGHTS} "
                             f"(the weights) next to {REFERENCE_CONFIG}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obj = torch.load(f, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        why = next((ln for ln in lines if "global" in ln.lower()), None)
        if why is None:  # a broken byte stream, not a request for code
            why = next((ln for ln in lines if "nsupported" in ln), lines[-1] if lines else "")
            raise ModelFileError(f"{f}: not a readable PyTorch file ({why})") from None
        raise UnsafePickleError(f"{f}: refused: the pickle asks for more than tensors and plain containers "
                                f"({why}); empose reads model files with weights_only=True and never runs "
                                "code from them") from None
    except Exception as exc:  # not a torch file, truncated zip, ...
        raise ModelFileError(f"{f}: not a readable PyTorch file ({type(exc).__name__}: {exc})") from None
    state = _find_state_dict(obj)
    if state is None:
        top = sorted(map(str, obj))[:8] if isinstance(obj, dict) else type(obj).__name__
        raise ModelFileError(f"{f}: no state_dict found (a mapping of names to tensors, bare or under one of "
                             f"{list(_STATE_CONTAINER_KEYS)}); top level: {top}")
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    return state


def _is_state(obj: Any) -> bool:
    return isinstance(obj, dict) and bool(obj) and all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                                       for k, v in obj.items())


def _find_state_dict(obj: Any) -> dict[str, torch.Tensor] | None:
    if _is_state(obj):
        return dict(obj)
    if isinstance(obj, dict):
        for key in _STATE_CONTAINER_KEYS:
            if _is_state(obj.get(key)):
                return dict(obj[key])
    return None


# ------------------------------------------------------------------------------------------------
# structural key mapping


@dataclass
class _Module:
    path: str
    leaves: dict[str, torch.Tensor]

    @property
    def role(self) -> str:
        names = set(self.leaves)
        if names and all(_LSTM_LEAF.match(n) for n in names):
            return "lstm"
        if "running_mean" in names:
            return "bn"
        w = self.leaves.get("weight")
        if w is not None and w.dim() == 2 and names <= {"weight", "bias"}:
            return "linear"
        if w is not None and w.dim() == 1 and names == {"weight"}:
            return "prelu"
        return "unknown"


def _modules(state: dict[str, torch.Tensor], prefix: str = "") -> list[_Module]:
    """Keys under ``prefix`` grouped by module path (the key without its last component), in order."""
    out: dict[str, _Module] = {}
    for key, value in state.items():
        if prefix and not key.startswith(prefix):
            continue
        path, _, leaf = key.rpartition(".")
        out.setdefault(path, _Module(path, {})).leaves[leaf] = value
    return list(out.values())


class _Mapper:
    def __init__(self, src: dict[str, torch.Tensor], dst: dict[str, torch.Tensor], f: Path):
        self.src, self.dst, self.f = src, dst, f
        self.out: dict[str, torch.Tensor] = {}
        self.used: set[str] = set()
        self.mapping: list[tuple[str, str, tuple[int, ...]]] = []

    def fail(self, msg: str):
        raise ModelFileError(f"{self.f}: {msg}")

    def pair(self, s: _Module, d: _Module, part: str) -> None:
        sl, dl = set(s.leaves), set(d.leaves)
        if "num_batches_tracked" in dl and "num_batches_tracked" not in sl:
            sl.add("num_batches_tracked")  # older BatchNorm files lack the counter
            s.leaves["num_batches_tracked"] = torch.zeros((), dtype=torch.long)
        if sl != dl:
            self.fail(f"{part}: module {s.path!r} has tensors {sorted(sl)} but {d.path!r} needs {sorted(dl)}")
        for leaf in sorted(dl):
            sk = f"{s.path}.{leaf}" if s.path else leaf
            dk = f"{d.path}.{leaf}"
            sv, dv = s.leaves[leaf], d.leaves[leaf]
            if tuple(sv.shape) != tuple(dv.shape):
                self.fail(f"{part}: key {sk!r} has shape {tuple(sv.shape)}, expected {tuple(dv.shape)} "
                          f"(for {dk}): the weights do not fit the architecture in config.json")
            self.out[dk] = sv.detach().to(dv.dtype).clone()
            self.used.add(sk)
            self.mapping.append((sk, dk, tuple(sv.shape)))

    def by_role(self, src_mods: list[_Module], dst_mods: list[_Module], part: str, mlp: bool) -> None:
        """Match modules role by role in order (Linear, BN, PReLU, LSTM); MLP input/output Linears by width."""
        unknown = [m.path for m in src_mods if m.role == "unknown"]
        if unknown:
            self.fail(f"{part}: unrecognised module(s) {unknown} (neither LSTM, Linear, BatchNorm nor PReLU)")
        for role in ("lstm", "linear", "bn", "prelu"):
            s = [m for m in src_mods if m.role == role]
            d = [m for m in dst_mods if m.role == role]
            if len(s) != len(d):
                self.fail(f"{part}: {len(s)} {role} module(s) in the file, the architecture in config.json "
                          f"has {len(d)}")
            if role == "linear" and mlp and len(s) >= 2:
                s = self._order_linears(s, d)
            for a, b in zip(s, d):
                self.pair(a, b, part)

    @staticmethod
    def _order_linears(s: list[_Module], d: list[_Module]) -> list[_Module]:
        n_in = d[0].leaves["weight"].shape[1]
        n_out = d[-1].leaves["weight"].shape[0]
        first = [m for m in s if m.leaves["weight"].shape[1] == n_in]
        last = [m for m in s if m.leaves["weight"].shape[0] == n_out]
        if len(first) == 1 and len(last) == 1 and first[0] is not last[0]:
            mid = [m for m in s if m is not first[0] and m is not last[0]]
            return [first[0]] + mid + [last[0]]
        return s

    def part(self, src_prefix: str, dst_prefix: str, mlp: bool = False) -> None:
        src_mods = _modules(self.src, src_prefix + ".")
        if not src_mods:
            self.fail(f"no keys under {src_prefix!r}: expected that part of the reference network")
        self.by_role(src_mods, _modules(self.dst, dst_prefix + "."), src_prefix, mlp)

    def finish(self, what: str) -> dict[str, torch.Tensor]:
        left_src = [k for k in self.src if k not in self.used]
        left_dst = [k for k in self.dst if k not in self.out]
        if left_src or left_dst:
            parts = []
            if left_src:
                parts.append(f"unmapped keys in the file: {_short(left_src)}")
            if left_dst:
                parts.append(f"missing keys for {what}: {_short(left_dst)}")
            self.fail("; ".join(parts))
        return self.out


def _short(keys: list[str], n: int = 8) -> str:
    return ", ".join(keys[:n]) + (f" (+{len(keys) - n} more)" if len(keys) > n else "")


def split_body_model(state: dict[str, torch.Tensor], network_prefixes: tuple[str, ...] = ()
                     ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """``(network, body_model)``: the keys whose last component is an SMPL(-H) name (and which are not
    under a known network part) are the embedded body model."""
    net, body = {}, {}
    for k, v in state.items():
        top, leaf = k.split(".", 1)[0], k.rsplit(".", 1)[-1]
        (body if leaf in SMPL_LEAVES and top not in network_prefixes else net)[k] = v
    return net, body


_LGD_PARTS = ("rnn", "pose_net_init", "shape_net_init", "pose_net_iter", "shape_net_iter")


def convert_reference_state(state: dict[str, torch.Tensor], estimator, source: str | os.PathLike = REFERENCE_WEIGHTS
                            ) -> tuple[dict[str, torch.Tensor], ImportReport]:
    """Map a reference state_dict onto ``estimator.state_dict()`` (keys ``net.*``); see the module docstring.

    Returns:
        ``(state, report)``: a complete state_dict for ``estimator`` and the report (mapping, dropped keys).
    Raises:
        ModelFileError: missing parts, module counts or shapes that do not fit, keys left over.
    """
    f = Path(source)
    cfg = estimator.cfg
    net_state, body = split_body_model(state, _LGD_PARTS if cfg.is_lgd else ())
    dst = estimator.state_dict()
    m = _Mapper(net_state, dst, f)
    if cfg.is_lgd:
        if cfg.kind == "lgd_rnn":
            m.part("rnn", "net.rnn")
            m.part("pose_net_init", "net.pose_init")
            m.part("shape_net_init", "net.shape_init")
        else:
            m.part("pose_net_init", "net.pose_init", mlp=True)
            m.part("shape_net_init", "net.shape_init", mlp=True)
        m.part("pose_net_iter", "net.pose_iter", mlp=True)
        m.part("shape_net_iter", "net.shape_iter", mlp=True)
    else:
        _map_baseline(m, cfg)
    out = m.finish(f"a {cfg.kind} with {cfg.sensors} sensors")
    report = ImportReport(source=str(f.parent), kind=cfg.kind, sensors=cfg.sensors, model={},
                          parameter_count=estimator.num_parameters, mapping=m.mapping, dropped=list(body))
    report.dropped_parameters = sum(v.numel() for k, v in body.items() if k.rsplit(".", 1)[-1] in SMPL_PLACEHOLDERS)
    report.dropped_buffer_bytes = sum(v.numel() * v.element_size() for k, v in body.items()
                                      if k.rsplit(".", 1)[-1] not in SMPL_PLACEHOLDERS)
    return out, report


def _map_baseline(m: _Mapper, cfg: ModelConfig) -> None:
    """Baselines: parts found by structure (their names are not in the spec)."""
    mods = _modules(m.src)
    tops: dict[str, list[_Module]] = {}
    for mod in mods:
        tops.setdefault(mod.path.split(".", 1)[0], []).append(mod)
    # the shape head: a top-level part of Linear/PReLU modules whose last Linear outputs SHAPE_DIM
    shape_top = [t for t, ms in tops.items() if len([x for x in ms if x.role == "linear"]) > 1
                 and all(x.role in ("linear", "prelu") for x in ms)
                 and [x for x in ms if x.role == "linear"][-1].leaves["weight"].shape[0] == SHAPE_DIM]
    if len(shape_top) > 1:
        m.fail(f"several parts look like a shape head: {shape_top}")
    if shape_top:
        m.by_role(tops.pop(shape_top[0]), _modules(m.dst, "net.shape."), shape_top[0], mlp=True)
    else:  # the reference model did not estimate shape: a head that outputs exactly zero
        for k, v in m.dst.items():
            if k.startswith("net.shape."):
                m.out[k] = torch.full_like(v, 0.25) if v.dim() == 1 and v.numel() == 1 else torch.zeros_like(v)
    rest = [x for ms in tops.values() for x in ms]
    lin = [x for x in rest if x.role == "linear"]
    pose = [x for x in lin if x.leaves["weight"].shape[0] == POSE_DIM]
    if len(pose) != 1:
        m.fail(f"expected one Linear layer with {POSE_DIM} outputs (the pose head), found "
               f"{[x.path for x in pose] or 'none'}")
    m.pair(pose[0], _modules(m.dst, "net.pose.")[0], pose[0].path)
    others = [x for x in rest if x is not pose[0]]
    if cfg.kind == "birnn":
        m.by_role(others, _modules(m.dst, "net.rnn."), "rnn", mlp=False)
    else:
        d_in = _modules(m.dst, "net.inp.")[0]
        width = d_in.leaves["weight"].shape[1]
        first = [x for x in others if x.role == "linear" and x.leaves["weight"].shape[1] == width
                 and width != cfg.hidden]
        if len(first) != 1:
            m.fail(f"expected one input Linear layer with {d_in.leaves['weight'].shape[1]} inputs, found "
                   f"{[x.path for x in first] or 'none'}")
        m.pair(first[0], d_in, first[0].path)
        m.by_role([x for x in others if x is not first[0]], _modules(m.dst, "net.blocks."), "residual blocks",
                  mlp=False)


# ------------------------------------------------------------------------------------------------
# entry points


def load_reference(model_dir: str | os.PathLike, body_model: str = "default", body_model_obj=None):
    """Convert in memory: ``(estimator, report, reference_flags)``, the estimator float32 in eval mode.

    Args:
        model_dir: the released folder (``config.json`` + ``model.pth``).
        body_model: the ``model.body_model`` spec to record and render with ('default' or a model file;
            the reference used the neutral SMPL-H model, which gives the faithful LGD gradients).
        body_model_obj: a BodyModel to use instead of loading ``body_model``.
    """
    from empose_core.models.estimator import Estimator

    d = Path(model_dir)
    flags = read_reference_config(d)
    cfg, training, ignored, notes = reference_model_config(flags, d / REFERENCE_CONFIG, body_model)
    state = read_reference_state(d / REFERENCE_WEIGHTS)
    est = Estimator(cfg, body_model=body_model_obj)
    mapped, report = convert_reference_state(state, est, d / REFERENCE_WEIGHTS)
    est.load_state_dict(mapped, strict=True)
    est.eval()
    from empose_core.config import to_dict

    report.model = to_dict(cfg)
    report.training_flags = training
    report.ignored_keys = ignored
    report.notes = notes + report.notes
    return est, report, flags


def default_output_dir(model_dir: str | os.PathLike) -> Path:
    """``<MODEL_DIR>-empose`` next to the released folder."""
    d = Path(model_dir).expanduser().resolve()
    return d.with_name(d.name + "-empose")


def import_reference(model_dir: str | os.PathLike, out: str | os.PathLike | None = None, body_model: str = "default",
                     overwrite: bool = False, body_model_obj=None) -> tuple[Path, ImportReport]:
    """Convert a released EM-POSE model folder into an empose checkpoint directory.

    Args:
        model_dir: the released folder (``config.json`` + ``model.pth``).
        out: the checkpoint directory to write (default :func:`default_output_dir`).
        body_model: see :func:`load_reference`.
        overwrite: replace an existing ``out``.
    Returns:
        ``(checkpoint directory, report)``; ``load_checkpoint(directory)`` gives the model.
    Raises:
        ModelFileError / UnsafePickleError: see :func:`reference_model_config`, :func:`read_reference_state`,
            :func:`convert_reference_state`; InputError: ``out`` exists and ``overwrite`` is false.
    """
    from empose_core.models.checkpoint import save_checkpoint

    target = default_output_dir(model_dir) if out is None else Path(out).expanduser()
    if target.resolve() == Path(model_dir).expanduser().resolve():
        raise InputError(f"--out {target}: is the reference folder itself; choose another directory")
    if target.exists() and not overwrite:
        raise InputError(f"--out {target}: already exists; pass --force to replace it")
    est, report, flags = load_reference(model_dir, body_model, body_model_obj)
    training = {"source": "EM-POSE reference model (empose import-reference)", "reference_dir": str(Path(model_dir)),
                "experiment_id": flags.get("experiment_id"), "reference_parameter_count":
                report.parameter_count + report.dropped_parameters}
    try:
        save_checkpoint(target, est, config={"reference_config": flags, "import_report": report.to_dict()},
                        training=training)
    except OSError as exc:
        raise EmposeError(f"--out {target}: cannot write the checkpoint ({exc})") from None
    return target, report
