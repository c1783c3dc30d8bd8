"""One camera tuple: every module that names the rig's cameras takes them from vobench.cameras."""

from vobench.cameras import NUSCENES_CAMERAS


def test_the_readers_and_mcfusion_share_the_one_tuple():
    from vobench.data import nuscenes
    from vobench.mcfusion import config

    assert nuscenes.CAMERA_CHANNELS is NUSCENES_CAMERAS and config.NUSCENES_CAMERAS is NUSCENES_CAMERAS
    assert config.McFusionConfig().cameras == NUSCENES_CAMERAS
    assert len(set(NUSCENES_CAMERAS)) == 6 and NUSCENES_CAMERAS[0] == "CAM_FRONT"


def test_the_renderer_draws_the_same_rig():
    from vobench.synth import render, rig

    assert render.CHANNELS is NUSCENES_CAMERAS and rig.CHANNELS is NUSCENES_CAMERAS
    assert [c.channel for c in rig.camera_rig((96, 288))] == list(NUSCENES_CAMERAS)
