#!/bin/sh
# Check what the setup needs before it starts; name the Debian packages for what is missing.
# Usage: tools/check_tools.sh PYTHON
python=$1
missing=""
hint=""
if [ -z "$python" ]; then
  echo "setup: no Python 3.10, 3.11 or 3.12 found (python3, python3.12, python3.11, python3.10)." >&2
  echo "setup: install one, e.g.  sudo apt install python3 python3-venv python3-dev" >&2
  echo "setup: or name one:  make PYTHON=/path/to/python3.11 ..." >&2
  exit 1
fi
if ! "$python" -c 'import sys' >/dev/null 2>&1; then
  echo "setup: the Python interpreter '$python' does not run." >&2
  exit 1
fi
command -v cmake >/dev/null 2>&1 || { missing="$missing cmake"; hint="$hint cmake"; }
command -v make >/dev/null 2>&1 || { missing="$missing make"; hint="$hint make"; }
command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || \
  { missing="$missing C-compiler"; hint="$hint build-essential"; }
command -v c++ >/dev/null 2>&1 || command -v g++ >/dev/null 2>&1 || \
  { missing="$missing C++-compiler"; hint="$hint build-essential"; }
"$python" -c 'import venv, ensurepip' 2>/dev/null || \
  { missing="$missing python-venv"; hint="$hint python3-venv"; }
"$python" -c 'import os, sysconfig, sys; sys.exit(0 if os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")) else 1)' 2>/dev/null || \
  { missing="$missing Python.h"; hint="$hint python3-dev"; }
if [ -n "$missing" ]; then
  echo "setup: missing:$missing" >&2
  echo "setup: on Debian or Ubuntu install them with:  sudo apt install$(echo "$hint" | tr ' ' '\n' | sort -u | tr '\n' ' ' | sed 's/ $//')" >&2
  exit 1
fi
echo "setup: using $("$python" --version 2>&1) at $python, $(cmake --version | head -n 1)"
