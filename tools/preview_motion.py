#!/usr/bin/env python3
"""Quick visual check of the procedural motion generator: skeleton strips as PNG.

    python tools/preview_motion.py walking --seed 3 --frames 12 --out /tmp/walking.png

Draws ``--frames`` evenly spaced frames of one generated clip, front view (x-y, seen from the
front: +x, the subject's left, is on the image's right) above side view (z-y), with the ground line
y = 0 and the feet's lowest sole vertices. The subject is turned back to heading 0 for the picture.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from empose_core.bodymodel import SMPL_BODY_PARENTS, default_body_model  # noqa: E402
from empose_core.data.motion import ACTION_NAMES, generate_motion  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("action", choices=ACTION_NAMES)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--start", type=float, default=0.0, help="first second shown")
    p.add_argument("--end", type=float, default=None, help="last second shown")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clip = generate_motion(a.action, duration_s=a.duration, seed=a.seed, heading=0.0)
    bm = default_body_model()
    poses = torch.as_tensor(clip.poses)
    trans = torch.as_tensor(clip.trans)
    with torch.no_grad():
        out = bm.forward_joints(poses, torch.as_tensor(clip.betas), trans)
    joints = out.joints[:, :22].numpy()
    t0 = int(a.start * clip.fps)
    t1 = clip.num_frames - 1 if a.end is None else min(clip.num_frames - 1, int(a.end * clip.fps))
    idx = np.linspace(t0, t1, a.frames).round().astype(int)
    fig, axes = plt.subplots(2, len(idx), figsize=(2.2 * len(idx), 8.0), squeeze=False)
    for k, f in enumerate(idx):
        jt = joints[f]
        for row, (h, name) in enumerate(((0, "x"), (2, "z"))):
            ax = axes[row, k]
            c = jt[0, h]
            for j, par in enumerate(SMPL_BODY_PARENTS):
                if par < 0:
                    continue
                col = "tab:red" if "left" in _name(j) else "tab:blue" if "right" in _name(j) else "k"
                ax.plot([jt[par, h] - c, jt[j, h] - c], [jt[par, 1], jt[j, 1]], color=col, lw=1.5)
            ax.axhline(0.0, color="0.6", lw=0.8)
            ax.set_xlim(-0.9, 0.9)
            ax.set_ylim(-0.05, 2.0)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(f"{f / clip.fps:.1f}s", fontsize=8)
            if k == 0:
                ax.set_ylabel("front (x-y)" if h == 0 else "side (z-y)", fontsize=8)
    fig.suptitle(f"{clip.action} seed={clip.seed} T={clip.num_frames} mirrored={clip.mirrored} "
                 f"speed={clip.info['speed']:.2f} (red = left)", fontsize=9)
    fig.tight_layout()
    path = a.out or f"/tmp/preview_{a.action}_{a.seed}.png"
    fig.savefig(path, dpi=80)
    print(path)
    return 0


def _name(j: int) -> str:
    from empose_core.bodymodel import SMPL_BODY_JOINT_NAMES
    return SMPL_BODY_JOINT_NAMES[j]


if __name__ == "__main__":
    raise SystemExit(main())
