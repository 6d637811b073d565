#!/usr/bin/env bash
# Build the C example against libmilsd.a with arm-none-eabi-gcc and run it under QEMU
# (mps2-an500, Cortex-M7); build the same main.c for the host against the host
# libmilsd.a and check both print the same. Usage: crates/ffi/example/run.sh [MODEL]
# MILSD_BIN: a built `milsd` (for the model header); default: build it.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../../.." && pwd)
out="$root/target/ffi-example"
mkdir -p "$out"
command -v arm-none-eabi-gcc >/dev/null || { echo "arm-none-eabi-gcc not found (apt-get install gcc-arm-none-eabi)" >&2; exit 2; }
bin=${MILSD_BIN:-}
if [ -z "$bin" ]; then
    (cd "$root" && cargo build --release -q -p milsd-cli)
    bin="$root/target/release/milsd"
fi
model_args=()
if [ $# -ge 1 ]; then model_args=(--model "$(realpath "$1")"); fi
"$bin" export "${model_args[@]}" --c-header "$out/model.h" --force >/dev/null
(cd "$root" && cargo build --release -q -p milsd-ffi --target thumbv7em-none-eabihf --features dsp)
lib="$root/target/thumbv7em-none-eabihf/release/libmilsd.a"
arm-none-eabi-gcc -mcpu=cortex-m7 -mthumb -mfloat-abi=hard -mfpu=fpv5-d16 -O2 -std=c11 -Wall -Wextra -Werror \
    -ffreestanding -nostdlib -nostartfiles -I"$root/crates/ffi/include" -I"$out" \
    -T "$here/mps2.ld" -Wl,--gc-sections -Wl,-z,noexecstack "$here/startup.c" "$here/main.c" "$lib" -lgcc \
    -o "$out/example.elf"
arm-none-eabi-size "$out/example.elf"
(cd "$root" && cargo build --release -q -p milsd-ffi)
cc -O2 -std=c11 -Wall -Wextra -Werror -I"$root/crates/ffi/include" -I"$out" "$here/host.c" "$here/main.c" \
    "$root/target/release/libmilsd.a" -lm -lpthread -ldl -o "$out/example-host"
"$out/example-host" > "$out/host.txt"
command -v qemu-system-arm >/dev/null || { echo "qemu-system-arm not found: built only" >&2; exit 0; }
timeout 300 qemu-system-arm -M mps2-an500 -nographic -icount shift=0 \
    -semihosting-config enable=on,target=native -kernel "$out/example.elf" 2>&1 | tee "$out/target.txt"
if ! diff "$out/host.txt" "$out/target.txt"; then
    echo "the Cortex-M7 and the host printed different segments" >&2
    exit 1
fi
echo "c_example=ok (Cortex-M7 output equals the host's)"
