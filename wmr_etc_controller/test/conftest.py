from wmr_sim.testing import rclpy_context, ros_domain  # noqa: F401
