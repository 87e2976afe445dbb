"""Deprecated location of ``safety_filter_node``: it moved to ``wmr_safety`` (kept one release).

``python -m wmr_etc_controller.safety_filter_node`` still starts the node; use
``python -m wmr_safety.safety_filter_node`` (or the ``safety_filter_node`` executable of
``wmr_safety``) instead.
"""

import sys

from wmr_safety.safety_filter_node import main, SafetyFilterNode

__all__ = ['main', 'SafetyFilterNode']

if __name__ == '__main__':
    sys.exit(main())
