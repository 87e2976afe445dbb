"""Perception for the planner: circle obstacles tracked from 2-D scans (obstacle_tracker)."""
