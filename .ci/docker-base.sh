#!/usr/bin/env bash
# Builds a local python:3.11-slim stand-in from Debian bookworm packages when no
# image of that name exists: CI's engine reaches Debian's and PyPI's registries
# but no container registry.  The stand-in has python3 (3.11), pip and venv with
# `python` / `pip` on PATH like the official image, and the host's CA bundle so
# pip inside a build reaches the registry the host reaches.  Run as root with
# debootstrap installed and dockerd running (.ci/run does both).
set -euo pipefail
image=${1:-python:3.11-slim}
if docker image inspect "$image" >/dev/null 2>&1; then
    echo "base image $image present"
    exit 0
fi
# the Debian mirror apt uses on this machine (deb822 sources first, then sources.list)
mirror=$(sed -n 's/^URIs:[[:space:]]*\([^[:space:]]*\).*/\1/p' /etc/apt/sources.list.d/*.sources 2>/dev/null | head -n1 || true)
if [ -z "$mirror" ] && [ -f /etc/apt/sources.list ]; then
    mirror=$(awk '$1 == "deb" {print $2; exit}' /etc/apt/sources.list)
fi
mirror=${mirror:-http://deb.debian.org/debian}
rootfs=$(mktemp -d)
trap 'rm -rf "$rootfs"' EXIT
echo "building the stand-in $image from bookworm ($mirror)"
debootstrap --variant=minbase --include=python3,python3-pip,python3-venv,ca-certificates \
    bookworm "$rootfs" "$mirror" >/dev/null
ln -sf /usr/bin/python3 "$rootfs/usr/local/bin/python"
ln -sf /usr/bin/pip3 "$rootfs/usr/local/bin/pip"
# the official images let pip install into the system interpreter too
rm -f "$rootfs"/usr/lib/python3*/EXTERNALLY-MANAGED
cp /etc/ssl/certs/ca-certificates.crt "$rootfs/etc/ssl/certs/ca-certificates.crt"
rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
tar -C "$rootfs" -c . | docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD ["python3"]' - "$image" >/dev/null
echo "base image $image built"
