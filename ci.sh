#!/usr/bin/env bash
# The one test command: formatting, lints, every test, docs, and the no_std
# builds of stprim-core. CI (.ci/run) and a developer run the same thing.
set -euo pipefail
cd "$(dirname "$0")"

step() { printf '\n==> %s\n' "$*"; }

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings

step "cargo test (host: core, host, integration tests)"
cargo test --workspace

step "cargo doc (warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps

step "stprim-core for thumbv7em-none-eabihf (Cortex-M4F: proves no_std, no alloc)"
cargo build -p stprim-core --target thumbv7em-none-eabihf --release
# A target without atomic compare-and-swap: nothing may sneak in that needs it.
step "stprim-core for thumbv6m-none-eabi (no atomics)"
cargo build -p stprim-core --target thumbv6m-none-eabi --release

step "benchmarks compile"
cargo bench --workspace --no-run

printf '\nci.sh: all checks passed\n'
