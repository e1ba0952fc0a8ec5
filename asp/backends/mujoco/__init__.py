"""CPU MuJoCo backend and the MjSpec model builder shared with the warp backend."""
