"""Compatibility name: the supervisor lives in :mod:`wmr_bringup.supervisor`."""

from wmr_bringup.supervisor import Child, ros_args, Supervisor  # noqa: F401
