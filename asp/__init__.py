"""asp: asymmetric self-play for robot manipulation on MuJoCo, MuJoCo Warp and PyBullet."""

from asp import scene
from asp.backends import make_backend

__all__ = ["make_backend", "scene"]
__version__ = "0.1.0"
