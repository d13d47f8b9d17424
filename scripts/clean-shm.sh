#!/bin/sh
# Remove stale safeswarm shared memory and iceoryx2 roots.
#
# Every run of `orchestrator up` uses the iceoryx2 prefix `ss<pid>x<nonce>_`
# (pid = the orchestrator's) and the root /tmp/safeswarm-iox2/ss<pid>x<nonce>/.
# A run removes its own files when it ends, and the next run removes the files
# of runs whose orchestrator died (e.g. SIGKILL). This script does the same by
# hand: it removes the files of runs whose orchestrator pid is not alive.
#
# usage: scripts/clean-shm.sh [--all] [--dry-run]
#   --all      also remove files of runs that look alive (only when no run is going on!)
#   --dry-run  only list what would be removed
set -eu

all=0
dry=0
for a in "$@"; do
    case "$a" in
        --all) all=1 ;;
        --dry-run|-n) dry=1 ;;
        -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
        *) echo "clean-shm.sh: unknown argument $a" >&2; exit 2 ;;
    esac
done

removed=0
for f in /dev/shm/ss*x* /tmp/safeswarm-iox2/ss*x* /tmp/ss*x*_*; do
    [ -e "$f" ] || continue
    name=$(basename "$f")
    # ss<pid>x<8 hex digits>...
    pid=$(printf '%s\n' "$name" | sed -n 's/^ss\([0-9][0-9]*\)x[0-9a-f]\{8\}.*$/\1/p')
    [ -n "$pid" ] || continue
    if [ "$all" -eq 0 ] && [ -d "/proc/$pid" ] && ! grep -q '^[^)]*) [ZX]' "/proc/$pid/stat" 2>/dev/null; then
        continue  # owner alive: a run in progress
    fi
    if [ "$dry" -eq 1 ]; then
        echo "would remove $f"
    else
        rm -rf -- "$f" && echo "removed $f"
    fi
    removed=$((removed + 1))
done
[ "$removed" -gt 0 ] || echo "nothing to clean"
