"""Image motion of a traced frame (:func:`image_flow`): where every pixel's scene point is seen at
two instants around the exposure, exact from depth, traffic points moving with their car. One
compiled pass over the pixels, equal bit for bit to the numpy formula it replaced (:func:`project`
of the shifted points at each pose, differenced and divided by the interval).

numpy computes ``points @ R.T`` with OpenBLAS's dgemm, whose kernels accumulate each 3-term dot
product as a chain of fused multiply-adds in term order, ``fma(p2, r2, fma(p1, r1, p0 * r0))``;
:func:`_fma` gives the kernel the same instruction, so it reproduces those products exactly.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

from vobench import geometry

__all__ = ["project", "image_flow"]


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (float64): LLVM's ``llvm.fma``, a single instruction on x86-64 with FMA."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


def project(points, T_world_cam, K) -> np.ndarray:
    """Pixel coordinates ``(N, 2)`` of world ``points`` ``(N, 3)`` in a camera at ``T_world_cam``
    (4, 4) with intrinsics ``K``; depths are floored at 1 mm (numpy; the reference of :func:`image_flow`)."""
    T_cw = geometry.inverse(T_world_cam)
    pc = points @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = np.maximum(pc[:, 2], 1e-3)
    return np.column_stack([K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]])


@njit(cache=True, error_model="numpy", inline="always")
def _project_one(x, y, z, r, t, k):
    """Pixel ``(u, v)`` of world point ``x, y, z`` in the camera ``r, t`` (camera <- world), as
    :func:`project` rounds it (the dot products as dgemm's FMA chains, then ``+ t``)."""
    cx = _fma(z, r[0, 2], _fma(y, r[0, 1], x * r[0, 0])) + t[0]
    cy = _fma(z, r[1, 2], _fma(y, r[1, 1], x * r[1, 0])) + t[1]
    cz = _fma(z, r[2, 2], _fma(y, r[2, 1], x * r[2, 0])) + t[2]
    cz = cz if (cz >= 1e-3 or cz != cz) else 1e-3  # np.maximum(z, 1e-3): NaN stays NaN
    return k[0, 0] * cx / cz + k[0, 2], k[1, 1] * cy / cz + k[1, 2]


@njit(cache=True, error_model="numpy")
def _flow_kernel(points, surface, velocity, half_s, r0, t0, r1, t1, k, interval, out):
    """``out[i] = float32((pixel at pose 1 of point + shift - pixel at pose 0 of point - shift) / interval)``
    per pixel, ``shift = velocity[box] * half_s`` on a box's pixels (x and y; 0 elsewhere and when
    ``velocity`` has no rows), in float64 in numpy's operation order."""
    moving = velocity.shape[0] > 0
    for i in range(points.shape[0]):
        sx, sy = 0.0, 0.0
        if moving and surface[i] > 0:
            b = (surface[i] - 1) // 3
            sx, sy = velocity[b, 0] * half_s, velocity[b, 1] * half_s
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        u1, v1 = _project_one(px + sx, py + sy, pz + 0.0, r1, t1, k)
        u0, v0 = _project_one(px - sx, py - sy, pz - 0.0, r0, t0, k)
        out[i, 0] = np.float32((u1 - u0) / interval)
        out[i, 1] = np.float32((v1 - v0) / interval)


def image_flow(points, surface, velocity, half_s: float, poses, K) -> np.ndarray:
    """Image motion per second ``(N, 2)`` float32 (px/s) of the scene points ``points`` ``(N, 3)``
    (world, m) between the camera poses ``poses[0]`` and ``poses[1]`` (``T_world_cam``, 4 x 4),
    ``half_s`` seconds either side of the frame: each point is moved by its box's ``velocity``
    (m/s, ``(boxes, 2)`` in x, y; None: nothing moves) times ``half_s`` (``surface`` as in
    :class:`~vobench.synth.raycast.SurfaceHits`), projected with ``K`` at both poses, and the
    difference divided by ``2 half_s``. Equal bit for bit to ::

        shift = zeros; shift[box pixels, :2] = velocity[box] * half_s
        ((project(points + shift, poses[1], K) - project(points - shift, poses[0], K)) / (2 * half_s)).astype(float32)
    """
    cams = [geometry.inverse(p) for p in poses]
    vel = np.zeros((0, 2)) if velocity is None else np.ascontiguousarray(velocity, dtype=np.float64)
    out = np.empty((points.shape[0], 2), np.float32)
    _flow_kernel(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(surface), vel, float(half_s),
                 np.ascontiguousarray(cams[0][:3, :3]), np.ascontiguousarray(cams[0][:3, 3]),
                 np.ascontiguousarray(cams[1][:3, :3]), np.ascontiguousarray(cams[1][:3, 3]),
                 np.ascontiguousarray(K, dtype=np.float64), 2 * half_s, out)
    return out
