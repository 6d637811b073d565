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
# The library as a firmware links it (the `embedded` profile: LTO), with the
# `panic-never` handler: it references an undefined symbol, so the example links only if
# no panic path survived anywhere in the library.
(cd "$root" && cargo build --profile embedded -q -p milsd-ffi --target thumbv7em-none-eabihf --features dsp,panic-never)
lib="$root/target/thumbv7em-none-eabihf/embedded/libmilsd.a"
if ! arm-none-eabi-gcc -mcpu=cortex-m7 -mthumb -mfloat-abi=hard -mfpu=fpv5-d16 -O2 -std=c11 -Wall -Wextra -Werror \
    -ffreestanding -nostdlib -nostartfiles -I"$root/crates/ffi/include" -I"$out" \
    -T "$here/mps2.ld" -Wl,--gc-sections -Wl,-z,noexecstack "$here/startup.c" "$here/main.c" "$lib" -lgcc \
    -o "$out/example.elf"; then
    echo "the C example does not link: if the undefined symbol is milsd_panic_path_survived_in_the_release_build," >&2
    echo "a panic path survives in the library (build it without panic-never and run firmware/panic-sites.sh on the ELF)" >&2
    exit 1
fi
# The negative control: one function that can panic, kept by the linker, must break it.
(cd "$root" && cargo build --profile embedded -q -p milsd-ffi --target thumbv7em-none-eabihf \
    --features dsp,panic-never,panic-probe --target-dir "$root/target/panic-probe")
if arm-none-eabi-gcc -mcpu=cortex-m7 -mthumb -mfloat-abi=hard -mfpu=fpv5-d16 -O2 -ffreestanding -nostdlib \
    -nostartfiles -I"$root/crates/ffi/include" -I"$out" -T "$here/mps2.ld" -Wl,--gc-sections \
    -Wl,--undefined=milsd_panic_probe "$here/startup.c" "$here/main.c" \
    "$root/target/panic-probe/thumbv7em-none-eabihf/embedded/libmilsd.a" -lgcc -o "$out/probe.elf" 2>"$out/probe.log"; then
    echo "a library with a panic path linked with the panic-never handler: the check proves nothing" >&2
    exit 1
fi
grep -q milsd_panic_path_survived_in_the_release_build "$out/probe.log"
echo "panic_never=yes (the library links with a panic handler that cannot exist; a panicking probe does not)"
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
