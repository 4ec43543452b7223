#!/usr/bin/env bash
# Make (once) the Debian 13 chroot that holds a real Blender window: Blender 4.3.2 from Debian,
# Xvfb, xdotool, ImageMagick and Mesa's software GL. Idempotent: a chroot whose stamp matches
# the package list below is reused as it is; anything else is rebuilt from scratch.
# Usage: tools/window/make_chroot.sh [ROOT]   (ROOT default: $ELASTIC_ANIM_CHROOT or
#        /var/cache/elastic_anim/trixie; never inside the repository). Needs root.
# Fails loudly (exit != 0, one line on stderr) when the chroot cannot be made.
set -euo pipefail
ROOT="${1:-${ELASTIC_ANIM_CHROOT:-/var/cache/elastic_anim/trixie}}"
MIRROR="${ELASTIC_ANIM_MIRROR:-http://deb.debian.org/debian}"
PACKAGES="blender xvfb xdotool imagemagick python3-numpy libgl1-mesa-dri"
STAMP_TEXT="trixie minbase; $PACKAGES"
STAMP="$ROOT/.elastic_anim_stamp"

die() { echo "make_chroot: error: $*" >&2; exit 1; }
[ "$(id -u)" = 0 ] || die "needs root (debootstrap, chroot, mount); run as root"
# one maker at a time per ROOT (a second run waits, then finds the chroot up to date)
mkdir -p "$(dirname "$ROOT")"
exec 9>"$ROOT.lock"
flock 9 || die "cannot lock $ROOT.lock"

if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$STAMP_TEXT" ] && [ -x "$ROOT/usr/bin/blender" ]; then
    echo "make_chroot: $ROOT is up to date"
    exit 0
fi

start=$SECONDS
if ! command -v debootstrap >/dev/null 2>&1; then
    apt-get update -q || die "apt-get update failed"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends debootstrap \
        || die "cannot install debootstrap"
fi
# a stale or half-made chroot: unmount what a runner may have left, then remove it
"$(dirname "$0")/mounts.sh" umount "$ROOT" || true
if [ -e "$ROOT" ]; then
    if grep -q " $ROOT/" /proc/mounts; then die "$ROOT still has mounts; unmount them first"; fi
    rm -rf --one-file-system "$ROOT"
fi
mkdir -p "$(dirname "$ROOT")"
debootstrap --variant=minbase --include=ca-certificates trixie "$ROOT" "$MIRROR" \
    || die "debootstrap trixie into $ROOT failed"
cp /etc/resolv.conf "$ROOT/etc/resolv.conf"
"$(dirname "$0")/mounts.sh" mount "$ROOT"
trap '"$(dirname "$0")/mounts.sh" umount "$ROOT"' EXIT
chroot "$ROOT" /usr/bin/env DEBIAN_FRONTEND=noninteractive apt-get update -q \
    || die "apt-get update in the chroot failed"
# shellcheck disable=SC2086
chroot "$ROOT" /usr/bin/env DEBIAN_FRONTEND=noninteractive \
    apt-get install -y -q --no-install-recommends $PACKAGES \
    || die "apt-get install $PACKAGES in the chroot failed"
chroot "$ROOT" apt-get clean
chroot "$ROOT" blender --version | head -1 || die "blender does not start in the chroot"
echo "$STAMP_TEXT" > "$STAMP"
echo "make_chroot: $ROOT made in $((SECONDS - start)) s"
