#!/usr/bin/env bash
# mount|umount the bind mounts a chroot needs: /proc, /dev, /dev/pts, /sys (idempotent).
# Usage: tools/window/mounts.sh mount|umount ROOT
set -euo pipefail
what="$1"; ROOT="$2"
case "$what" in
mount)
    for d in proc dev dev/pts sys; do
        mkdir -p "$ROOT/$d"
        mountpoint -q "$ROOT/$d" || mount --bind "/$d" "$ROOT/$d"
    done ;;
umount)
    for d in sys dev/pts dev proc; do
        if [ -d "$ROOT/$d" ] && mountpoint -q "$ROOT/$d"; then
            umount "$ROOT/$d" || umount -l "$ROOT/$d"
        fi
    done ;;
*) echo "usage: $0 mount|umount ROOT" >&2; exit 2 ;;
esac
