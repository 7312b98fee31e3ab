#!/bin/sh
# A local Python 3.11 base image from Debian bookworm's own packages, for machines that cannot
# pull python:3.11-slim-bookworm (no registry): mmdebstrap (apt-get install mmdebstrap) builds
# the root file system from this machine's apt sources, `docker import` makes it an image.
#   docker/base-image.sh [TAG]        (default local/python:3.11; does nothing if TAG exists)
set -eu
TAG=${1:-local/python:3.11}
if docker image inspect "$TAG" >/dev/null 2>&1; then
    echo "$TAG: exists"
    exit 0
fi
mmdebstrap --quiet --variant=minbase --include=python3,python3-venv,ca-certificates bookworm - \
    | docker import --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' - "$TAG"
echo "$TAG: imported"
