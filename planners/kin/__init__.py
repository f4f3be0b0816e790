"""Kinematics: joints, the planning model (Config), MJCF in and out, batched kinematics, collision queries."""
