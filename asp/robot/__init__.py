"""The UR16e-class arm and parallel gripper: kinematics, TCP control, gripper PID."""
