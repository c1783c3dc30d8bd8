"""Bit-identity check for refactors of the v2 renderer's condition-dependent half (light transport,
exposure, lens and weather): 3 routes (seed 0, 13 frames: routes 0 and 2 have rainy nights, route 1
a dry one) x day/rain/night x 6 cameras x 3 frames at 180x320. Saves or compares exactly the uint8
images of :func:`render_route_frame` (all three conditions at once, as the dataset renders them) and
of :func:`render_image` (one scene alone, CAM_FRONT), and the linear radiance arrays the pipeline
exposes (with the wet road's mirror view where it rains).

    git stash; python benchmarks/synth_v2_identity.py save /tmp/v2_ref.npz; git stash pop
    python benchmarks/synth_v2_identity.py compare /tmp/v2_ref.npz    # exit 1 on any difference
"""

import dataclasses
import sys

import cv2
import numpy as np

from vobench.synth import build_scene, scene_index
from vobench.synth.render import radiance, shadow_map
from vobench.synth.scene import _frame_geometry, _mirror_radiance, render_image, render_route_frame

CONDITIONS = ("day", "rain", "night")
ROUTES, FRAMES, SIZE = (0, 1, 2), 13, (180, 320)


def outputs() -> dict:
    cv2.setNumThreads(1)
    out = {}
    for route in ROUTES:
        scenes = [build_scene(0, scene_index(route, c, 3), CONDITIONS, FRAMES, SIZE) for c in range(3)]
        smaps = [shadow_map(sc.world, sc.lighting.sun_dir) if sc.lighting.sun > 0 else None for sc in scenes]
        for cam in scenes[0].rig:
            frames = scenes[0].camera_frame[cam.channel]
            for j in (0, len(frames) // 2, len(frames) - 1):
                t_us, frame = int(scenes[0].camera_us[cam.channel][j]), int(frames[j])
                key = f"r{route}_{cam.channel}_{frame}"
                for sc, img in zip(scenes, render_route_frame(scenes, cam, t_us, frame, smaps)):
                    out[f"{key}_{sc.condition}_img"] = img
                geo = _frame_geometry(scenes[0], cam, t_us, wet=True)
                for sc, sm in zip(scenes, smaps):
                    lighting = dataclasses.replace(sc.lighting, pixel_angle=1.0 / float(cam.K[0, 0]))
                    refl = _mirror_radiance(geo, lighting, cam.size) if lighting.wet > 0 else None
                    out[f"{key}_{sc.condition}_rad"] = radiance(geo.world, geo.hits, lighting, ego_pose=geo.T_we,
                                                                smap=sm, reflection=refl, shading=geo.shading)
                if cam.channel == "CAM_FRONT" and j == 0:
                    for sc, sm in zip(scenes, smaps):
                        out[f"{key}_{sc.condition}_single"] = render_image(sc, cam, t_us, frame, sm)
        out[f"r{route}_night_raining"] = np.array(scenes[2].lighting.raining)
    return out


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("save", "compare"):
        sys.exit(__doc__)
    res = outputs()
    if sys.argv[1] == "save":
        np.savez_compressed(sys.argv[2], **res)
        print(len(res), "arrays saved to", sys.argv[2])
    else:
        ref = np.load(sys.argv[2])
        missing = sorted(set(ref.files) ^ set(res))
        bad = [k for k in res
               if k in ref.files and not (res[k].dtype == ref[k].dtype and np.array_equal(res[k], ref[k]))]
        print(len(res), "arrays;", "differing:", bad or "none", "; missing:", missing or "none")
        sys.exit(1 if bad or missing else 0)
