"""wmr_etc_controller: the adaptive event-triggered optimal controller of eq. (3)-(29)."""
