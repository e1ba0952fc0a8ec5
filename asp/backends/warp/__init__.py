"""MuJoCo Warp backend: the mujoco backend's MjModel batched on a GPU (or warp's CPU device)."""
