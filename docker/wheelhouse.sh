#!/bin/sh
# Fill docker/wheels with the wheels of nashnet's dependencies (and of setuptools, which builds
# nashnet itself inside the image), downloaded here, so that
#   docker build --build-arg OFFLINE=1 ...
# needs no network. Wheels already there are reused. The image runs Python 3.11 on this
# machine's architecture, so run this with a Python 3.11 (PYTHON=..., default python3.11).
set -eu
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if ! "$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    echo "docker/wheelhouse.sh: $PY is not Python 3.11 (the image's): set PYTHON=python3.11" >&2
    exit 2
fi
"$PY" -m pip wheel -q --disable-pip-version-check --find-links docker/wheels -w docker/wheels . "setuptools>=68" wheel
rm -f docker/wheels/nashnet-*.whl  # built in the image from the source, so it is never stale
ls docker/wheels/*.whl | wc -l | xargs printf 'docker/wheels: %s wheels\n'
