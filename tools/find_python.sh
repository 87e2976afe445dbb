#!/bin/sh
# Print the first Python 3.10-3.12 interpreter found (the ROS 2 Jazzy wheels' range), or
# nothing. PYTHON in the environment wins when it is set.
for candidate in "${PYTHON:-}" python3 python3.12 python3.11 python3.10; do
  [ -n "$candidate" ] || continue
  command -v "$candidate" >/dev/null 2>&1 || continue
  if "$candidate" -c 'import sys; sys.exit(0 if (3, 10) <= sys.version_info[:2] <= (3, 12) else 1)' \
      2>/dev/null; then
    command -v "$candidate"
    exit 0
  fi
done
exit 1
