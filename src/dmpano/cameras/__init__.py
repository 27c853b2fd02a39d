"""The cameras stage: every frame's rotation and the one focal length, solved once (see
:mod:`dmpano.cameras.solve`)."""

from dmpano.cameras.solve import (
    CameraSolve,
    Correspondences,
    from_homography,
    from_similarities,
    solve_cameras,
)

__all__ = [
    "CameraSolve",
    "Correspondences",
    "from_homography",
    "from_similarities",
    "solve_cameras",
]
