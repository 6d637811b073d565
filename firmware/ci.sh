#!/usr/bin/env bash
# The firmware's checks in CI (.ci/run): every run of firmware/run.sh below, two at a time
# (QEMU uses one core; their builds take turns), then each run's figures against its
# goals. Each run is bit-exact against the host and leaves no panic call in the core
# (firmware/run.sh's own exit code). MILSD_BIN: a built `milsd`.
# Usage: firmware/ci.sh   (logs in firmware/target/ci/NAME.log)
set -euo pipefail
cd "$(dirname "$0")/.."
logs=firmware/target/ci
rm -rf "$logs"
mkdir -p "$logs"
# A CI run stopped here stops its QEMU runs too.
trap 'kill $(jobs -p) 2>/dev/null || true' EXIT
image=../shared/data/photos/home.jpg

# start NAME MODEL [VAR=VALUE…] -- [run.sh options…]: one run in the background, once
# fewer than two are running.
start() {
    local name=$1 model=$2
    shift 2
    local vars=()
    while [ "$1" != -- ]; do vars+=("$1"); shift; done
    shift
    while [ "$(jobs -rp | wc -l)" -ge 2 ]; do wait -n || true; done
    (
        rc=0
        env "${vars[@]}" firmware/run.sh "models/$model" "$image" "$@" >"$logs/$name.log" 2>&1 || rc=$?
        echo "$rc" >"$logs/$name.rc"
    ) &
}

# The slowest first, so that the two lanes end together.
start w4 milsd-w4-v6.milsd MILSD_TTA=1 MILSD_VERIFY=1 -- --profile f746 --band 1
start w4p milsd-w4-v6.milsd -- --profile large
start w4long-tta milsd-w4-v6-long.milsd MILSD_TTA=1 MILSD_VERIFY=1 -- --profile h7 --band 1
start plain milsd-w1-v6.milsd -- --profile f746
start tta milsd-w1-v6.milsd MILSD_TTA=1 -- --profile h7
start streamed milsd-w1-v6.milsd MILSD_VERIFY=1 -- --profile tiny --band 1
start streamed-tta milsd-w1-v6.milsd MILSD_TTA=1 MILSD_VERIFY=1 -- --profile f746 --band 1
start long milsd-w1-v6-long.milsd -- --profile f746
start long-streamed milsd-w1-v6-long.milsd MILSD_VERIFY=1 -- --profile tiny --band 1
start long-tta milsd-w1-v6-long.milsd MILSD_TTA=1 MILSD_VERIFY=1 -- --profile f746 --band 1
start w4long milsd-w4-v6-long.milsd -- --profile f746 --band 1
start tiny milsd-w1-v6.milsd -- --profile tiny
wait

fail() { echo "firmware: $*"; exit 1; }
# A run's figure (its first line NAME=VALUE).
figure() { sed -n "s/^$2=//p" "$logs/$1.log" | head -1; }
# check NAME TITLE [FIGURE BOUND WHAT]…: the run succeeded (bit-exact, no panic call in
# the core); its figures printed; each FIGURE at most BOUND.
check() {
    local name=$1 title=$2
    shift 2
    echo "== $title"
    grep -E '^(bit_exact|instr_per_mac|peak_sram_bytes|kernel_conformance|core_panic_sites|flash_bytes)=' \
        "$logs/$name.log" || true
    [ "$(cat "$logs/$name.rc")" = 0 ] && grep -qx 'bit_exact=yes' "$logs/$name.log" ||
        { tail -30 "$logs/$name.log"; fail "$name failed"; }
    while [ $# -gt 0 ]; do
        local value
        value=$(figure "$name" "$1")
        awk -v v="$value" -v b="$2" 'BEGIN { exit !(v ~ /^[0-9]+(\.[0-9]+)?$/ && v + 0 <= b + 0) }' ||
            fail "$name: $3 ($1=$value, at most $2)"
        shift 3
    done
}

# Instruction counts are deterministic (for a given compiler): goals as regression
# bounds, not timings.
check plain "W=1, plain, F746 (with the on-target kernel conformance check)" \
    instr_per_mac 2.0 "above the 2.0 goal" peak_sram_bytes $((320 * 1024)) "does not fit the F746"
grep -q '^kernel_conformance=yes' "$logs/plain.log" || fail "plain: DSP kernels differ from the reference"
grep -E '^  layer|^instr_(parse|load_frame|inference|decode) ' "$logs/plain.log" || true
check tta "W=1 with four-view TTA (H7 profile: the accumulator does not fit beside the F746 arena)"
check streamed "W=1 row-band streamed with the LoI verifier in 128 KB" \
    peak_sram_bytes $((128 * 1024)) "exceeds 128 KB" instr_per_mac 2.1 "regressed"
check streamed-tta "W=1 streamed four-view TTA with the LoI verifier on the F746 profile" \
    peak_sram_bytes $((320 * 1024)) "does not fit the F746"
check w4 "W=4: the whole pipeline (TTA + LoI verifier) streamed on the F746 profile, goal <= 288 KB" \
    peak_sram_bytes $((288 * 1024)) "exceeds 288 KB"
check w4p "W=4 plain plan (1 MB arena: the large profile)" instr_per_mac 1.6 "regressed"
check w4long "the W=4 long-lines model streamed, one view, F746" \
    peak_sram_bytes $((320 * 1024)) "does not fit the F746" instr_per_mac 1.6 "regressed"
check w4long-tta "the W=4 long-lines model: TTA + LoI verifier streamed on the H7" \
    peak_sram_bytes $((1024 * 1024)) "does not fit the H7"
check long "the long-lines model (dilated, piece-linking), plain, F746" instr_per_mac 2.1 "above the 2.1 goal"
grep -q '^kernel_conformance=yes' "$logs/long.log" || fail "long: DSP kernels differ from the reference"
check long-streamed "the long-lines model streamed with the LoI verifier in 128 KB" \
    peak_sram_bytes $((128 * 1024)) "exceeds 128 KB" instr_per_mac 2.1 "regressed"
check long-tta "the long-lines model: TTA + LoI verifier streamed on the F746" \
    peak_sram_bytes $((320 * 1024)) "does not fit the F746" instr_per_mac 2.1 "regressed"
echo "== the plain plan in the 128 KB profile is rejected at link time"
tiny_rc=$(cat "$logs/tiny.rc")
[ "$tiny_rc" != 0 ] || fail "the 128 KB profile linked; it must not"
grep -m1 "overflowed by" "$logs/tiny.log" || fail "tiny: failed, but not at link time"
