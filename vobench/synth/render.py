"""Scene radiance of one camera frame: exact ray casting of the box-and-plane city, procedural
textures of world coordinates, and physically motivated lighting (sun + sky + shadows by day,
street lamps, lit windows and headlights by night, wet-road reflections in rain).

Ray casting is done column by column for a *level* virtual camera (same centre, yaw of the
real camera, no pitch/roll): in a level camera every image column is a vertical plane of rays, so
one 2-D slab test per (column, box) decides which boxes a column meets, and a vectorised test
per (row, column, candidate box) picks the visible surface. The real camera's pitch and roll
(extrinsic tilt + suspension) are a pure rotation about the same centre, i.e. a homography
between the two images; the *surface identity* (which box face, ground or sky) is looked up
through it with nearest-neighbour sampling, and every real pixel is then intersected exactly
with its own surface plane. Textures are functions of the exact world point, band-limited by
the pixel footprint, so they are stable from frame to frame (what a feature tracker needs),
and silhouettes are exact to the level grid (~1 px).

Units: metres, radians; radiance in relative linear units (a white Lambertian surface under
the standard daylight sun is ~1). Frames: world z up; camera x right, y down, z forward.

Layout: :mod:`~vobench.synth.rig` (the cameras), :mod:`~vobench.synth.textures` (procedural
textures), :mod:`~vobench.synth.raycast` (:func:`trace`), :mod:`~vobench.synth.shading` (materials,
:func:`shadow_map`), :mod:`~vobench.synth.lighting` (:func:`radiance`); every name is re-exported here.
"""

from __future__ import annotations

from vobench.synth.lighting import radiance
from vobench.synth.raycast import SurfaceHits, trace
from vobench.synth.rig import CHANNELS, FIRE_OFFSETS_US, CameraModel, camera_rig
from vobench.synth.shading import shadow_map
from vobench.synth.textures import _hash, _value_noise, box_pulse, fbm  # noqa: F401 (_hash, _value_noise: old imports)

__all__ = [
    "CHANNELS",
    "FIRE_OFFSETS_US",
    "CameraModel",
    "camera_rig",
    "SurfaceHits",
    "trace",
    "fbm",
    "box_pulse",
    "shadow_map",
    "radiance",
]
