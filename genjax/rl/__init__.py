"""Reinforcement learning algorithms (on-device, JAX)."""
