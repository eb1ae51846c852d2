#!/usr/bin/env bash
# Print the path of a Python 3.12 or 3.13 interpreter, or fail with one line saying what to do.
# Order: $PYTHON, python3.12/python3.13 on PATH, pyenv's versions folder.
set -u
ok() { "$1" -c 'import sys; sys.exit(0 if (3, 12) <= sys.version_info[:2] < (3, 14) else 1)' 2>/dev/null; }
for c in "${PYTHON:-}" python3.12 python3.13 python3; do
  [ -n "$c" ] || continue
  p=$(command -v "$c" 2>/dev/null) || continue
  if ok "$p"; then echo "$p"; exit 0; fi
done
for p in "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.1[23]*/bin/python3; do
  if [ -x "$p" ] && ok "$p"; then echo "$p"; exit 0; fi
done
echo "activetouch needs Python 3.12 or 3.13 (jax >= 0.11); none found. Set PYTHON=/path/to/python3.12" >&2
exit 1
