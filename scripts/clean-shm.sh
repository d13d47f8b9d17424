#!/bin/sh
# Remove what dead safeswarm runs of this user left.
#
# Every run of `orchestrator up` has the iceoryx2 prefix `ss<pid>x<nonce>_`
# and the root <base>/ss<pid>x<nonce>/, where <base> is
# $XDG_RUNTIME_DIR/safeswarm (if that directory is usable), else
# /dev/shm/safeswarm-<uid>, else /tmp/safeswarm-<uid>. The orchestrator holds flock on <root>/owner.lock for
# the whole run. A run removes its own files when it ends, and the next run
# removes those of runs whose lock is free (e.g. after a SIGKILL). This
# script does the same by hand with flock(1): it removes a root and the
# run's /dev/shm files only while it holds that root's lock itself.
#
# usage: scripts/clean-shm.sh [--all] [--dry-run] [BASE]
#   --all      also remove runs whose lock is held (only when no run is going on!)
#   --dry-run  only list what would be removed
#   BASE       the base directory (default: as above)
set -eu

all=0
dry=0
base=""
for a in "$@"; do
    case "$a" in
        --all) all=1 ;;
        --dry-run|-n) dry=1 ;;
        -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
        -*) echo "clean-shm.sh: unknown argument $a" >&2; exit 2 ;;
        *) base=$a ;;
    esac
done
if [ -z "$base" ]; then
    xdg=${XDG_RUNTIME_DIR:-}
    if [ -n "$xdg" ] && [ -d "$xdg" ] && [ ! -L "$xdg" ] && [ -O "$xdg" ] \
        && [ "$(stat -c %a "$xdg")" = 700 ]; then
        base=$xdg/safeswarm
    elif [ -d /dev/shm ]; then
        base=/dev/shm/safeswarm-$(id -u)
    else
        base=/tmp/safeswarm-$(id -u)
    fi
fi
command -v flock >/dev/null || { echo "clean-shm.sh: needs flock(1) (util-linux)" >&2; exit 1; }
[ -d "$base" ] || { echo "nothing to clean: no $base"; exit 0; }
# Runs create their roots and sweep under this lock: no half-made root is seen.
exec 9>"$base/sweep.lock"
flock -w 10 9 || { echo "clean-shm.sh: $base/sweep.lock is held by another process" >&2; exit 1; }

removed=0
for root in "$base"/ss*x*; do
    [ -d "$root" ] || continue
    id=$(basename "$root")
    printf '%s\n' "$id" | grep -q '^ss[0-9][0-9]*x[0-9a-f]\{8\}$' || continue
    lock=$root/owner.lock
    if [ "$dry" -eq 1 ]; then
        if [ "$all" -eq 1 ] || [ ! -e "$lock" ] || flock -n "$lock" true; then
            echo "would remove $root and /dev/shm/${id}_*"
            removed=$((removed + 1))
        fi
        continue
    fi
    clean='rm -rf -- /dev/shm/"$1"_* /tmp/"$1"_* "$2"'
    if [ "$all" -eq 1 ] || [ ! -e "$lock" ]; then
        sh -c "$clean" sh "$id" "$root"
    elif ! flock -n "$lock" sh -c "$clean" sh "$id" "$root"; then
        continue  # lock held: a run in progress
    fi
    echo "removed $root and /dev/shm/${id}_*"
    removed=$((removed + 1))
done
[ "$removed" -gt 0 ] || echo "nothing to clean in $base"
# The last one out removes the base (still holding its lock, as runs do).
if [ "$dry" -eq 0 ] && [ "$(ls -A "$base")" = sweep.lock ]; then
    rm -f -- "$base/sweep.lock" && rmdir -- "$base"
fi
