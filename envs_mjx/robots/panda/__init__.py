"""Franka Panda: model loading, JAX kinematics, IK and the task-space impedance controller."""
