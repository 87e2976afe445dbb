"""Shared model and ROS helpers of the WMR packages.

The unicycle model (eq. 1), trajectory, obstacle and limit types, message conversions, the
node parameter helper and test isolation.
"""
