"""vobench: classical vs learned visual odometry on multi-camera driving data.

Core modules (pure, notebook-friendly): :mod:`vobench.geometry` (SE(3)/SO(3)),
:mod:`vobench.trajectory` (the trajectory type, association, alignment), :mod:`vobench.formats`
(TUM/KITTI/EuRoC files), :mod:`vobench.evaluate` (RPE/APE/KITTI metrics). The CLI
(:mod:`vobench.cli`) is a thin layer over them.
"""

__version__ = "0.1.0"
