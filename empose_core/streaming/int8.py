"""Weight-only int8 matrices for the per-frame path (``weights='int8'`` of the streaming estimator).

At batch 1 a frame of lgd_rnn_12 reads about 54 MB of float32 weights (the LSTM once, the two LGD
iteration MLPs N = 4 times), which costs more than all of its arithmetic. Stored as int8 with one
scale per output column the same matrices are a quarter of the bytes. The product is
``torch._weight_int8pack_mm`` (the ATen CPU kernel that torchao's int8 weight-only mode calls;
torchao itself is not needed for one operation): bf16 activations times int8 weights, each output
column scaled. The result differs from float32 by the weight rounding (symmetric, per column:
about 0.7-0.9 % relative error per layer for these networks) and the bf16 rounding of the layer
inputs; ``docs/streaming.md`` gives the measured effect on the pose.

Two facts of the kernel (torch 2.13, measured): it computes wrong values (inf, NaN, garbage) when the
inner dimension K is not a multiple of 32, so K is zero-padded here; and it runs on the CPU only.
Every matrix is checked against its float product when it is built, so a kernel that misbehaves on
some machine fails loudly at start-up instead of publishing wrong poses.
"""
from __future__ import annotations

import torch

from empose_core.errors import InputError

#: The weight formats of the per-frame path.
WEIGHT_FORMATS = ("float32", "int8")
#: Matrices smaller than this stay float (their reads cost little; fewer rounding steps).
INT8_MIN_ELEMENTS = 64 * 1024
_K_MULTIPLE = 32
_CHECK_TOLERANCE = 0.05  # relative error of the build-time check (expected ~0.01)


def check_weight_format(weights: str, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> str:
    """Validate a ``weights`` setting; returns it. int8 needs the CPU, float32 activations, and a torch
    with the kernel."""
    if weights not in WEIGHT_FORMATS:
        raise InputError(f"weights must be one of {list(WEIGHT_FORMATS)}, got {weights!r}")
    if weights == "int8":
        if torch.device(device).type != "cpu":
            raise InputError(f"weights='int8' runs on the CPU only, not on {device}")
        if dtype != torch.float32:
            raise InputError(f"weights='int8' needs dtype float32, got {dtype}")
        if not hasattr(torch, "_weight_int8pack_mm"):
            raise InputError(f"weights='int8': this torch ({torch.__version__}) has no _weight_int8pack_mm kernel")
    return weights


class Int8Matrix:
    """A right-multiplied weight ``W (K, N)`` stored as int8 ``(N, K')`` (K zero-padded to K') with a bf16
    scale per output column: ``W ~ q^T diag(s)``. :meth:`mm` ``(B, K) -> (B, N)`` in ``out_dtype``."""

    def __init__(self, w: torch.Tensor, out_dtype: torch.dtype = torch.float32):
        if w.dim() != 2:
            raise InputError(f"Int8Matrix: a 2-D weight is needed, got shape {tuple(w.shape)}")
        k, n = w.shape
        wt = w.detach().t().double()
        # the kernel takes bf16 scales: round them up (never below max|w| / 127, so nothing clips) and
        # round the weights against the stored scale
        scale = ((wt.abs().amax(1) / 127.0).clamp_min(1e-30) * (1 + 2.0 ** -8)).to(torch.bfloat16)
        q = torch.round(wt / scale.double()[:, None]).clamp(-127, 127).to(torch.int8)
        self.k, self.n = k, n
        self.pad = -k % _K_MULTIPLE
        if self.pad:
            q = torch.cat([q, torch.zeros(n, self.pad, dtype=torch.int8)], 1)
        self.q = q.contiguous().to(w.device)
        self.scale = scale.to(w.device)
        self.out_dtype = out_dtype
        self._check(w.detach())

    @property
    def nbytes(self) -> int:
        return self.q.numel() + 2 * self.scale.numel()

    def mm(self, a: torch.Tensor) -> torch.Tensor:
        """``a @ W`` for ``a (B, K)``."""
        if self.pad:
            a = torch.nn.functional.pad(a, (0, self.pad))
        return torch._weight_int8pack_mm(a.to(torch.bfloat16), self.q, self.scale).to(self.out_dtype)

    def addmm(self, bias: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """``bias + a @ W``."""
        return self.mm(a) + bias

    def dequantized(self) -> torch.Tensor:
        """The stored weight as float ``(K, N)`` (what the kernel multiplies with, before bf16 inputs)."""
        return (self.q[:, :self.k].double() * self.scale.double()[:, None]).t().to(self.out_dtype)

    def _check(self, w: torch.Tensor) -> None:
        g = torch.Generator().manual_seed(0)
        a = torch.randn(2, self.k, generator=g, dtype=torch.float64)
        ref = a @ w.double().cpu()
        got = self.mm(a.to(self.out_dtype).to(w.device)).double().cpu()
        err = float((got - ref).norm() / ref.norm().clamp_min(1e-30))
        if not err < _CHECK_TOLERANCE:
            raise InputError(f"weights='int8': the int8 kernel is wrong on this machine for a {self.k}x{self.n} "
                             f"matrix (relative error {err:.3g}); use weights='float32'")


def maybe_int8(w: torch.Tensor, weights: str) -> torch.Tensor | Int8Matrix:
    """``w (K, N)`` as an :class:`Int8Matrix` when ``weights == 'int8'`` and it is large enough, else as is."""
    if weights == "int8" and w.numel() >= INT8_MIN_ELEMENTS:
        return Int8Matrix(w, w.dtype)
    return w


def addmm(bias: torch.Tensor, a: torch.Tensor, w: torch.Tensor | Int8Matrix) -> torch.Tensor:
    """``bias + a @ w`` for a float or :class:`Int8Matrix` weight."""
    if isinstance(w, Int8Matrix):
        return w.addmm(bias, a)
    return torch.addmm(bias, a, w)
