"""A test rig of distorting cameras with off-centre principal points and fx != fy, shared by
the calibration-format tests and the aniposelib round trip."""

from __future__ import annotations

import numpy as np

from batbench.cameras import Camera, CameraRig

SIZE = (1280, 800)


def make_rig(n=3, dist=None) -> CameraRig:
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        c = Camera.look_at(f"hs{i + 1}", SIZE, 1400.0 + 50 * i,
                           (2.5 * np.cos(a), 2.5 * np.sin(a), 0.6), (0, 0, 0.1))
        K = c.K.copy()
        K[0, 2] += 7.0 * i - 5       # principal points off centre, fx != fy
        K[1, 1] *= 1.01
        d = np.zeros(5) if dist is None else np.asarray(dist) * (1 + 0.1 * i)
        cams.append(Camera(c.name, SIZE, K, d, c.R, c.t))
    return CameraRig(cams)
