"""The control-barrier safety filter: the core (``safety``) and ``safety_filter_node``."""
