#!/usr/bin/env python3
"""Regenerate the shipped pose prior ``empose_core/assets/models/pose_prior/`` (the optimisation baseline's
stand-in for VPoser; see ``empose_core/models/prior.py`` and ``docs/optimisation-baseline.md``).

    python tools/fit_pose_prior.py                 # K in {4, 8, 16} by held-out likelihood; seeds 0..15
    python tools/fit_pose_prior.py --components 8  # one fixed K

Fits a Gaussian mixture by EM to the 63 body-pose axis-angle values of generated motion
(``empose_core.data.motion``, all actions at their default lengths, one virtual subject per seed),
reports the mean held-out log-likelihood on other seeds, and writes ``prior.safetensors`` + ``config.json``.
Deterministic for given arguments.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch  # noqa: E402

from empose_core.models.prior import DEFAULT_PRIOR_DIR, DEFAULT_VAR_FLOOR, fit_gmm, motion_poses  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=16, help="training seeds 0..N-1 (default 16)")
    ap.add_argument("--holdout-seeds", type=int, default=3,
                    help="held-out seeds (1000..1000+N-1) for the log-likelihood report / choice of K (default 3)")
    ap.add_argument("--stride", type=int, default=4, help="use every n-th frame (default 4, i.e. 15 fps)")
    ap.add_argument("--components", type=int, nargs="+", default=[4, 8, 16],
                    help="mixture size K; several values: the best held-out log-likelihood wins (default 4 8 16)")
    ap.add_argument("--var-floor", type=float, default=DEFAULT_VAR_FLOOR, help="covariance floor in rad^2 (0.05^2)")
    ap.add_argument("--iterations", type=int, default=200, help="maximum EM iterations")
    ap.add_argument("--out", type=Path, default=DEFAULT_PRIOR_DIR,
                    help=f"output directory (default {DEFAULT_PRIOR_DIR})")
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, min(2, torch.get_num_threads())))

    def prog(label):
        def f(i, n):
            print(f"\r{label}: {i}/{n} clips", end="" if i < n else "\n", file=sys.stderr, flush=True)
        return f

    t0 = time.time()
    train = motion_poses(seeds=range(args.seeds), stride=args.stride, progress=prog("training motion"))
    held = motion_poses(seeds=range(1000, 1000 + args.holdout_seeds), stride=args.stride,
                        progress=prog("held-out motion")) if args.holdout_seeds > 0 else None
    print(f"{train.shape[0]} training frames, {0 if held is None else held.shape[0]} held-out frames "
          f"({time.time() - t0:.0f} s)")
    best = None
    for k in args.components:
        meta = {"source": "empose_core.data.motion (all actions, default durations)", "seeds": [0, args.seeds - 1],
                "stride": args.stride, "fps": 60.0, "tool": "tools/fit_pose_prior.py"}
        prior = fit_gmm(train, num_components=k, iterations=args.iterations, var_floor=args.var_floor, meta=meta)
        held_ll = float(-prior.nll(held).mean()) if held is not None else float("nan")
        prior.meta["heldout_mean_log_likelihood"] = held_ll
        prior.meta["heldout_seeds"] = [1000, 1000 + args.holdout_seeds - 1]
        print(f"K={k:3d}: train mean log-lik {prior.meta['mean_log_likelihood']:.2f}, held-out {held_ll:.2f} "
              f"({prior.meta['em_iterations']} EM iterations)")
        if best is None or held_ll > best.meta["heldout_mean_log_likelihood"]:
            best = prior
    best.meta["compared_components"] = list(args.components)
    best.save(args.out)
    print(f"wrote {args.out} (K={best.num_components})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
