"""The message contract of hdagap: typed, rclpy-free views of what flows between the nodes.

Everything here is pure Python + numpy so that the algorithm packages, the in-process benchmark
and the ROS nodes share one vocabulary. Codecs onto standard ROS messages live in
:mod:`hdagap_msgs_py.codecs` (the only module of this package that touches ROS types).
"""
