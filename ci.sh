#!/usr/bin/env bash
# The one test command: formatting, lints, every test, docs, the no_std
# builds of stprim-core, and the firmware: built for both boards (the linker
# enforcing its flash and RAM budget) and, where qemu-system-arm is
# installed, run under QEMU against replayed CMU data. CI (.ci/run) and a
# developer run the same thing.
set -euo pipefail
cd "$(dirname "$0")"

step() { printf '\n==> [%d s] %s\n' "$SECONDS" "$*"; }

step "cargo fmt --check"
cargo fmt --all -- --check
(cd firmware && cargo fmt --all -- --check)
(cd fuzz && cargo fmt -- --check)

step "cargo clippy --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings
(cd firmware && cargo clippy --release -- -D warnings)
(cd firmware && cargo clippy --release --features bench --bin bench -- -D warnings)
(cd firmware && cargo clippy --release --no-default-features --features stm32f405 \
    --target-dir target/stm32f405 -- -D warnings)

step "cargo test (host: core, host, integration tests)"
# The QEMU tests need the firmware built first: `cargo xtask qemu` below.
STPRIM_REQUIRE_QEMU=0 cargo test --workspace

# The randomized tests again on instances nobody has seen, besides the fixed
# seeds above: STPRIM_FRESH_SEED=today takes a seed base from the date
# (printed, so that a failure can be replayed with STPRIM_TEST_SEED), =N
# replays one. CI (.ci/run) sets today.
if [ -n "${STPRIM_FRESH_SEED:-}" ]; then
    fresh=$STPRIM_FRESH_SEED
    [ "$fresh" != today ] || fresh=$(date -u +%Y%m%d)
    step "randomized tests at a fresh seed base: STPRIM_TEST_SEED=$fresh"
    STPRIM_TEST_SEED=$fresh cargo test --no-fail-fast -p stprim-tests --test solver_oracle \
        --test wstep --test mp --test sc --test soft --test stream_exact --test blob \
        --test fuzz --test device_sim --test cli_encode --test train_defaults
fi

step "cargo doc (warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps

step "stprim-core for thumbv7em-none-eabihf (Cortex-M4F: proves no_std, no alloc)"
cargo build -p stprim-core --target thumbv7em-none-eabihf --release
# A target without atomic compare-and-swap: nothing may sneak in that needs it.
step "stprim-core for thumbv6m-none-eabi (no atomics)"
cargo build -p stprim-core --target thumbv6m-none-eabi --release

# The benchmarks are type-checked by clippy above; the paper's experiments
# run quick in `cargo test` (tests/tests/baselines.rs), every number checked
# against the committed quick run (docs/reproduction-quick).

if command -v flip-link >/dev/null; then
    if command -v qemu-system-arm >/dev/null; then
        step "firmware under QEMU (cargo xtask qemu) and its cost (cargo xtask bench, size)"
        cargo xtask qemu
        cargo xtask bench
        cargo xtask size
    else
        [ "${STPRIM_REQUIRE_QEMU:-0}" != 1 ] || { echo "qemu-system-arm is required here"; exit 1; }
        step "firmware builds (qemu-system-arm not installed: QEMU tests not run)"
        cargo xtask firmware
    fi
else
    step "flip-link not installed (cargo install flip-link): firmware not built"
    [ "${STPRIM_REQUIRE_QEMU:-0}" != 1 ] || { echo "flip-link is required here"; exit 1; }
fi

# The fuzz targets run on stable in `cargo test` (tests/tests/fuzz.rs);
# under libFuzzer, briefly, where nightly and cargo-fuzz are installed.
if [ -n "${STPRIM_FUZZ_SECONDS:-}" ]; then
    step "fuzz targets under libFuzzer, ${STPRIM_FUZZ_SECONDS} s each (fuzz/run.sh)"
    fuzz/run.sh "$STPRIM_FUZZ_SECONDS"
fi

printf '\nci.sh: all checks passed\n'
