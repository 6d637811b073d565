#!/usr/bin/env bash
# The calls of a panic function in a Cortex-M ELF (built with debug line tables) whose
# innermost frame of our own code lies in milsd-core, one per line as FILE:LINE with a
# count; prints core_panic_sites=N and exits 1 when N > 0. The firmware's own harness
# (semihosting prints, float formatting) may panic; the core may not. The C library gets
# the stronger proof: crates/ffi/example/run.sh links it with the `panic-never` handler.
# Usage: firmware/panic-sites.sh ELF
set -euo pipefail
elf=${1:?usage: $0 ELF}
for tool in arm-none-eabi-objdump arm-none-eabi-addr2line; do
    command -v "$tool" >/dev/null || { echo "$tool not found (apt-get install binutils-arm-none-eabi)" >&2; exit 2; }
done
# Call sites: bl / b.w to core::panicking, slice-index and unwrap/expect failures
# (mangled names, v0 or legacy).
addrs=$(arm-none-eabi-objdump -d --no-show-raw-insn "$elf" |
    grep -E $'\t(bl|b\\.w|b)\t[0-9a-f]+ <' |
    grep -E '4core9panicking|4core5slice5index|4core6option13expect|4core6result13unwrap_failed|copy_from_slice_impl|len_mismatch_fail' |
    awk '{sub(":", "", $1); print "0x" $1}' || true)
sites=""
if [ -n "$addrs" ]; then
    # -a prints each address before its frames (innermost first); keep the first frame
    # of the workspace's own code.
    sites=$(echo "$addrs" | xargs arm-none-eabi-addr2line -a -i -e "$elf" | awk '
        /^0x/ { if (pending) print ""; pending = 1; next }
        pending && /\/crates\// { sub(/ \(discriminator [0-9]+\)/, ""); sub(/.*\/crates\//, "crates/"); print; pending = 0 }
        END { if (pending) print "" }' | grep '^crates/core/' | sort | uniq -c || true)
fi
n=$(printf '%s' "$sites" | grep -c . || true)
[ "$n" -eq 0 ] || echo "$sites"
echo "core_panic_sites=$n"
[ "$n" -eq 0 ]
