"""Crowd simulator: scenarios, agent world, robot dynamics and lidar ray casting (pure)."""
