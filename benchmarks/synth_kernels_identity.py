"""Same-rendering check for the geometry/material half of the renderer (``trace``, ``view_geometry``,
``materials``, ``fbm``): save their outputs for 3 conditions x 2 cameras x 3 frames at 180x320 (plus
the half-size mirror trace of the wet road) with one version of the code, compare another with them.

    PYTHONPATH=/tmp/base python benchmarks/synth_kernels_identity.py save /tmp/kernels_ref.npz   # old code
    python benchmarks/synth_kernels_identity.py compare /tmp/kernels_ref.npz                      # exit 1 if not

Tolerances (a reimplementation may round differently, it must not render differently): surface codes
equal on >= 99.9 % of pixels; where they are equal, depth, points and footprints within 1e-9 relative, albedo,
emission and glass within 1e-4 absolute; fbm within 1e-5.
"""

import dataclasses
import sys

import numpy as np

from vobench.synth.raycast import trace
from vobench.synth.scene import make_scene
from vobench.synth.shading import materials, view_geometry
from vobench.synth.textures import fbm


def outputs() -> dict:
    out = {}
    for i, cond in enumerate(("day", "rain", "night")):
        sc = make_scene(3, i, cond, 121, (180, 320))
        for cam in (sc.rig[0], sc.rig[4]):
            lighting = dataclasses.replace(sc.lighting, pixel_angle=1.0 / float(cam.K[0, 0]))
            for k in (0, 40, 110):
                t = int(sc.camera_us[cam.channel][min(k, len(sc.camera_us[cam.channel]) - 1)])
                T_wc = sc.ego_poses_us([t])[0] @ cam.T_ego_cam
                views = [("", trace(sc.world, T_wc, cam.K, cam.size))]
                if cond == "rain":  # the wet road's mirror view: no ground, half size
                    T = np.eye(4)
                    T[:3, :3] = np.diag([1.0, 1.0, -1.0]) @ T_wc[:3, :3] @ np.diag([1.0, -1.0, 1.0])
                    T[:3, 3] = T_wc[:3, 3] * np.array([1.0, 1.0, -1.0])
                    kk = cam.K * np.array([[0.5], [0.5], [1.0]])
                    kk[1, 2] = 89 - kk[1, 2]
                    views.append(("mirror_", trace(sc.world, T, kk, (90, 160), no_ground=True)))
                for tag, hits in views:
                    key = f"{cond}_{cam.channel}_{k}_{tag}"
                    dist, unit, cos_inc, fp = view_geometry(hits, lighting)
                    mat = materials(sc.world, hits, lighting, fp)
                    out.update({key + "surface": hits.surface, key + "depth": hits.depth, key + "points": hits.points,
                                key + "normals": hits.normals, key + "fp": fp, key + "albedo": mat.albedo,
                                key + "emission": mat.emission, key + "glass": mat.glass, key + "road": mat.road,
                                key + "kind": mat.kind})
    rng = np.random.default_rng(5)
    x, y = rng.uniform(-500, 500, (2, 20000))
    fp = rng.uniform(0.001, 3.0, 20000)
    out["fbm64"] = fbm(x, y, fp, 17, 4.0, 3)
    out["fbm32"] = fbm(x.astype(np.float32), y.astype(np.float32), fp.astype(np.float32), 99, 0.6, 4)
    return out


def compare(out: dict, ref) -> list:
    bad = []
    for key in sorted(k[: -len("surface")] for k in out if k.endswith("surface")):
        s, s_ref = out[key + "surface"], ref[key + "surface"]
        same = s == s_ref
        frac = same.mean()
        fin = same & np.isfinite(ref[key + "depth"])
        rel = lambda a, b: float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0), initial=0.0))  # noqa: E731
        err = {"depth": rel(out[key + "depth"][fin], ref[key + "depth"][fin]),
               "points": rel(out[key + "points"][same], ref[key + "points"][same]),
               "footprint": rel(out[key + "fp"][fin], ref[key + "fp"][fin])}
        for f in ("albedo", "emission", "glass", "normals"):
            err[f] = float(np.max(np.abs(out[key + f][same] - ref[key + f][same]), initial=0.0))
        err["road"] = float(np.mean(out[key + "road"][same] != ref[key + "road"][same]))
        ok = (frac >= 0.999 and max(err["depth"], err["points"], err["footprint"]) <= 1e-9 and err["road"] == 0
              and max(err["albedo"], err["emission"], err["glass"], err["normals"]) <= 1e-4)
        print(f"{key:<32} same surface {100 * frac:7.3f} %  " + "  ".join(f"{k} {v:.1e}" for k, v in err.items())
              + ("" if ok else "  <-- FAIL"))
        if not ok:
            bad.append(key)
    for k in ("fbm64", "fbm32"):
        e = float(np.max(np.abs(out[k] - ref[k])))
        print(f"{k:<32} max |diff| {e:.1e}")
        if e > 1e-5:
            bad.append(k)
    return bad


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("save", "compare"):
        sys.exit(__doc__)
    res = outputs()
    if sys.argv[1] == "save":
        np.savez(sys.argv[2], **res)
    else:
        failed = compare(res, np.load(sys.argv[2]))
        print(len(res), "arrays;", "failing:", failed or "none")
        sys.exit(1 if failed else 0)
