"""Regenerate the sample bags in ``bags/`` (described in ``bags/README.md``).

    python tools/make_sample_bags.py            # all of them (about 15 s)
    python tools/make_sample_bags.py demo_9001  # one

Each is :func:`empose_ros.bag.sample.simulate_bag` with the arguments in
:data:`empose_ros.bag.sample.SAMPLE_BAGS` (synthetic subjects, 12 sensors, 60 Hz, zstd chunks, ground
truth). The output is deterministic for a given torch/numpy build: the same command gives the same bytes.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv: list[str] | None = None) -> int:
    import torch

    from empose_ros.bag.sample import SAMPLE_BAGS, sample_bags_dir, simulate_bag

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("names", nargs="*", metavar="NAME", help=f"bags to make: {', '.join(sorted(SAMPLE_BAGS))} "
                   "(default all)")
    p.add_argument("--out", default=str(sample_bags_dir()), help="folder (default bags/)")
    args = p.parse_args(argv)
    unknown = sorted(set(args.names) - set(SAMPLE_BAGS))
    if unknown:
        p.error(f"unknown sample bag(s) {unknown}; choose from {sorted(SAMPLE_BAGS)}")
    torch.set_num_threads(1)
    for name in args.names or sorted(SAMPLE_BAGS):
        r = simulate_bag(Path(args.out) / name, force=True, **SAMPLE_BAGS[name])
        print(f"{r.path}: subject {r.subject}, {', '.join(r.actions)}, noise {r.noise}, {r.frames} frames, "
              f"{r.seconds:.0f} s, {r.bytes / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
