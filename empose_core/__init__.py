"""empose core: ROS-free library for full-body pose and shape from sparse EM trackers.

Layers (each imports only the ones below it): ``rotations``/``geometry`` -> ``bodymodel`` ->
``sensors`` -> ``data`` -> ``models`` -> ``train``/``evaluate``/``streaming``/``bench`` -> ``cli``.
Run-time dependencies of the library layers are torch and numpy only.

Conventions: metres, radians, seconds; SMPL y-up frame (facing +z, +x = subject's left) inside the
core; quaternions are (x, y, z, w) everywhere (like ROS and roma); shapes are written
``(B, T, S, 3)`` = batch, time, sensor, xyz.
"""

__version__ = "0.1.0"
