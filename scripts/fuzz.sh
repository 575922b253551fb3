#!/usr/bin/env bash
# Runs every cargo-fuzz target for SECONDS each (default 60) and prints its executions and
# crashes. Needs a nightly toolchain and cargo-fuzz:
#   rustup toolchain install nightly && cargo install cargo-fuzz
# Targets: spec_decode (the hello's SessionSpec decoder and validation), obs_message (the
# validation of every obs sample), checkpoint (the checkpoint file loader). The seeds are in
# fuzz/corpus/<target>; the corpus grows in fuzz/target/corpus/<target> (not committed);
# crashes land in fuzz/artifacts/<target>.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
status=0
for t in spec_decode obs_message checkpoint; do
    log=$(mktemp)
    work="fuzz/target/corpus/$t"
    mkdir -p "$work"
    cp -n fuzz/corpus/"$t"/* "$work"/ 2>/dev/null || true
    if cargo +nightly fuzz run --fuzz-dir fuzz "$t" "$work" -- \
        -max_total_time="$secs" -print_final_stats=1 >"$log" 2>&1; then
        result=ok
    else
        result=CRASH
        status=1
    fi
    execs=$(awk '/stat::number_of_executed_units/ { print $NF }' "$log")
    echo "$t: ${execs:-?} executions in ${secs} s, $result"
    if [ "$result" != ok ]; then tail -30 "$log"; fi
    rm -f "$log"
done
exit $status
