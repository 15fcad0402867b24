#!/usr/bin/env bash
# Runs every libFuzzer target for SECONDS each (default 60), seeded from the
# bundled data, with an out-of-memory limit of 1 GB; fails on a crash, a
# timeout or running out of memory (the input is left in fuzz/artifacts/).
# Needs the nightly toolchain and cargo-fuzz (cargo install cargo-fuzz).
#   fuzz/run.sh [SECONDS] [TARGET...]
# Without a sanitizer by default: stprim's code is safe Rust, libFuzzer
# finds panics, timeouts and running out of memory without one, and the
# targets run 2-4 times faster; STPRIM_FUZZ_SANITIZER=address checks the
# dependencies' unsafe code as well.
set -euo pipefail
cd "$(dirname "$0")"
seconds=${1:-60}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(blob wire device stream host_parsers amc)
declare -A seeds=(
    [blob]="../firmware/data"
    [wire]="../firmware/data"
    [device]="../firmware/data"
    [stream]="../data/example regressions/stream"
    [host_parsers]="../data/example"
    [amc]="../data/cmu"
)
# host_parsers' parsers are linear in the input: 4 KiB inputs reach their
# structures at ten times the rate of 64 KiB ones.
declare -A max_len=([blob]=8192 [wire]=1024 [device]=4096 [stream]=2048 [host_parsers]=4096 [amc]=16384)
sanitizer=${STPRIM_FUZZ_SANITIZER:-none}
cargo +nightly fuzz build -O -s "$sanitizer"
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t"
    echo "fuzz: $t for ${seconds} s"
    cargo +nightly fuzz run -O -s "$sanitizer" "$t" "corpus/$t" ${seeds[$t]} -- \
        -max_total_time="$seconds" -max_len="${max_len[$t]}" -rss_limit_mb=1024 \
        -timeout=10 -print_final_stats=1 2>&1 | grep -E "^(stat::number_of_executed_units|==|SUMMARY|Done)" || true
    # libFuzzer leaves a crash-, timeout- or oom- file behind on a failure.
    if compgen -G "artifacts/$t/*" >/dev/null; then
        echo "fuzz: $t failed, see fuzz/artifacts/$t/" >&2
        exit 1
    fi
done
