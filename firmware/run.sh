#!/usr/bin/env bash
# Build and run MiLSD on an emulated Cortex-M7 (QEMU mps2-an500), bit-exact against the
# host. Usage: firmware/run.sh MODEL IMAGE [--profile f746|h7|large|tiny] [--band ROWS]
# --band runs the row-band streamed plan (ROWS head rows per band) instead of the plain one.
# The image (any photo) is preprocessed to 256x256 by `milsd frame`, as `milsd detect`
# does. Ends with machine-readable lines: bit_exact=, instr_per_mac=, peak_sram_bytes=,
# kernel_conformance=, core_panic_sites=, flash_bytes=. Exit code 0 only when the
# firmware's maps and segments equal the host's, its DSP kernels equal the reference
# kernels on random networks, and no call of a panic remains in milsd-core's code in
# the release ELF (firmware/panic-sites.sh).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
[ $# -ge 2 ] || { echo "usage: $0 MODEL IMAGE [--profile f746|h7|large|tiny] [--band ROWS]" >&2; exit 2; }
model=$(realpath "$1")
image=$(realpath "$2")
shift 2
profile=f746
band=
while [ $# -gt 0 ]; do
    case "$1" in
        --profile) profile=${2:?--profile needs a value}; shift 2 ;;
        --band) band=${2:?--band needs a number of rows}; shift 2 ;;
        *) echo "unknown option $1" >&2; exit 2 ;;
    esac
done
command -v qemu-system-arm >/dev/null || { echo "qemu-system-arm not found (apt-get install qemu-system-arm)" >&2; exit 2; }

# The host tool prepares the frame exactly as `milsd detect` does (MILSD_BIN: use a built one).
bin=${MILSD_BIN:-}
if [ -z "$bin" ]; then
    (cd "$here/.." && cargo build --release -q -p milsd-cli)
    bin="$here/../target/release/milsd"
fi
mkdir -p "$here/target"
cd "$here"
if [ -n "$band" ]; then export MILSD_BAND=$band; else unset MILSD_BAND; fi
# Runs may go on side by side (firmware/ci.sh runs two at a time): the frame and the
# build, whose paths every run shares, are made under a lock, and each run keeps its
# own copy of the ELF for QEMU.
run=$(mktemp -d "$here/target/run.XXXXXX")
trap 'rm -rf "$run"' EXIT
elf=$run/milsd-firmware
(
    flock 9
    "$bin" frame "$image" --out "$here/target/frame.raw" --force
    MILSD_MODEL="$model" MILSD_FRAME="$here/target/frame.raw" MILSD_PROFILE="$profile" \
        cargo build --release -q
    cp target/thumbv7em-none-eabihf/release/milsd-firmware "$elf"
) 9>"$here/target/build.lock"
echo "== sections (bytes)"
size -A "$elf" | awk '$1 ~ /^\.(vector_table|text|rodata|data|bss|uninit|stack_reserve)$/ {print "  " $1, $2}'
set +e
timeout 600 qemu-system-arm -M mps2-an500 -nographic -icount shift=0 \
    -semihosting-config enable=on,target=native -kernel "$elf"
rc=$?
set -e
"$here/panic-sites.sh" "$elf" || rc=1
flash=$(size -A "$elf" | awk '$1 ~ /^\.(vector_table|text|rodata|data)$/ {s += $2} END {print s}')
echo "flash_bytes=$flash"
exit $rc
