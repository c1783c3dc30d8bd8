"""Bit-identity check for refactors of the renderer: render 3 conditions (day, rain, night) x 2
cameras x 2 frames at 96x160 (final uint8 images and the linear radiance arrays), then save them or
compare them exactly with a saved run.

    git stash; python benchmarks/synth_render_identity.py save /tmp/render_ref.npz; git stash pop
    python benchmarks/synth_render_identity.py compare /tmp/render_ref.npz    # exit 1 on any difference
"""

import sys

import numpy as np

from vobench.synth.render import radiance, shadow_map, trace
from vobench.synth.scene import make_scene, render_image

out = {}
for i, cond in enumerate(("day", "rain", "night")):
    sc = make_scene(7, i, cond, 12, (96, 160))
    smap = shadow_map(sc.world, sc.lighting.sun_dir) if getattr(sc.lighting, "sun_dir", None) is not None else None
    for cam in (sc.rig[0], sc.rig[3]):
        for k in (0, 7):
            t = int(sc.camera_us[cam.channel][min(k, len(sc.camera_us[cam.channel]) - 1)])
            out[f"{cond}_{cam.channel}_{k}_img"] = render_image(sc, cam, t, k, smap=smap)
            T_wc = sc.ego_poses_us([t])[0] @ cam.T_ego_cam
            hits = trace(sc.world, T_wc, cam.K, cam.size)
            out[f"{cond}_{cam.channel}_{k}_rad"] = radiance(sc.world, hits, sc.lighting,
                                                            ego_pose=sc.ego_poses_us([t])[0], smap=smap)
if len(sys.argv) != 3 or sys.argv[1] not in ("save", "compare"):
    sys.exit(__doc__)
if sys.argv[1] == "save":
    np.savez(sys.argv[2], **out)
else:
    ref = np.load(sys.argv[2])
    bad = [k for k in out if not np.array_equal(out[k], ref[k])]
    print(len(out), "arrays;", "differing:", bad or "none")
    sys.exit(1 if bad else 0)
