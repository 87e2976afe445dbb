from wmr_common.testing import rclpy_context, ros_domain  # noqa: F401
