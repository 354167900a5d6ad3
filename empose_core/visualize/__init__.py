"""Pictures of bodies and sensors (matplotlib, headless Agg; imported only when used).

    from empose_core.visualize import preview_strip
    preview_strip(sequences, default_body_model(10), "preview.png", frames_per_action=6)

See :mod:`empose_core.visualize.skeleton` for the projection (SMPL y-up shown as up) and colours.
"""
from empose_core.visualize.skeleton import (NUM_BODY_JOINTS, VIEWS, SkeletonFrames, draw_skeleton,
                                            heading, preview_strip, project, skeleton_frames)

__all__ = ["NUM_BODY_JOINTS", "VIEWS", "SkeletonFrames", "draw_skeleton", "heading", "preview_strip",
           "project", "skeleton_frames"]
