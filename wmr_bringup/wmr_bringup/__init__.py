"""The composition layer: closed loop, scenario runner and sweeps.

It may import every other WMR package; nothing imports it.
"""
