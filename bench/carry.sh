#!/usr/bin/env bash
# Carry training runs across working sessions that keep no files but the repository's.
#   save RUN_DIR…  copies each run's resumable state into carried/RUN_DIR: config.json,
#                  data.json, metrics.csv, checkpoint/ and, once it has one, model.milsd.
#                  A finished run (model.milsd) leaves its optimizer state behind: nothing
#                  resumes it, and `milsd train --init` reads only its weights.
#   restore        copies every carried run back to RUN_DIR, unless the run there is as
#                  far along (the step in checkpoint/state.json); a resumed
#                  `milsd train --resume` (or bench/retrain_w4.sh) then goes on from it.
set -euo pipefail
cd "$(dirname "$0")/.."
carried=carried
step() {
    python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["step"])' "$1/checkpoint/state.json" 2>/dev/null || echo -1
}
case ${1:-} in
save)
    shift
    [ $# -gt 0 ] || { echo "usage: $0 save RUN_DIR…" >&2; exit 2; }
    for run in "$@"; do
        run=${run%/}
        [ -f "$run/config.json" ] && [ -f "$run/checkpoint/state.json" ] ||
            { echo "$run: no training run with a checkpoint" >&2; exit 1; }
        dst=$carried/$run
        rm -rf "$dst.tmp"
        mkdir -p "$dst.tmp/checkpoint"
        for f in config.json data.json metrics.csv model.milsd; do
            [ -f "$run/$f" ] && cp "$run/$f" "$dst.tmp/"
        done
        cp "$run/checkpoint/model.bpk" "$run/checkpoint/state.json" "$dst.tmp/checkpoint/"
        [ -f "$run/model.milsd" ] || cp "$run/checkpoint/optim.bin" "$dst.tmp/checkpoint/"
        rm -rf "$dst"
        mv "$dst.tmp" "$dst"
        echo "$run: step $(step "$dst") carried to $dst"
    done
    ;;
restore)
    [ -d "$carried" ] || exit 0
    find "$carried" -name state.json -path '*/checkpoint/*' | sort | while read -r s; do
        src=$(dirname "$(dirname "$s")")
        run=${src#"$carried"/}
        if [ "$(step "$run")" -ge "$(step "$src")" ]; then
            echo "$run: already at step $(step "$run")"
            continue
        fi
        rm -rf "$run"
        mkdir -p "$(dirname "$run")"
        cp -r "$src" "$run"
        echo "$run: restored at step $(step "$run")"
    done
    ;;
*)
    echo "usage: $0 save RUN_DIR… | restore" >&2
    exit 2
    ;;
esac
