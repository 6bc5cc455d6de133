"""Peer baselines of hdagap, run by the same benchmark on the same seeds (pure, no rclpy).

* :mod:`hdagap_baselines.orca`: ORCA through RVO2 (``pyrvo``), the robot as an ORCA agent among
  the tracked agents.

The static-gap planner is the planner's own ``sgap`` mode, and SSA alone is the safety layer's
filter on a straight line to the goal (:mod:`hdagap_bringup.peers` composes both peers).
"""
