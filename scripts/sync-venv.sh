#!/usr/bin/env sh
# Installs the locked dependencies (uv.lock) into .venv with the uv given as $1. The first time
# it says so and lets uv show its progress (open3d alone is hundreds of MB); afterwards it is
# silent when .venv already matches the lock, and shows uv's progress again when it does not.
set -eu
uv="$1"
if [ ! -x .venv/bin/python ]; then
    echo "installing the locked dependencies into .venv (first time: several hundred MB, a few minutes)" >&2
    exec "$uv" sync --locked
fi
if "$uv" sync --locked --check --quiet >/dev/null 2>&1; then
    exit 0
fi
echo "updating .venv to match uv.lock" >&2
exec "$uv" sync --locked
