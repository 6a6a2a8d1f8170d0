#!/usr/bin/env bash
# Bounded fuzzing of every decoder of outside input: CDR of every message type, the MCAP reader
# (strict and recovering), sensor/scene TOML, calibration JSON, and the device reply parsers
# (LD4 lens, DLPC350 projector, the GigE Vision decoders and coax-gige's loss counters), and what
# the foxglove_bridge reads from its web clients. Coverage-guided libFuzzer without a sanitizer, on the stable
# toolchain (RUSTC_BOOTSTRAP lets it take cargo-fuzz's -Z flags). FUZZ_SECONDS per target
# (default 15, what CI runs; one shared build directory, target/fuzz); findings stop the script with the crashing input under
# <fuzz dir>/artifacts/. What each run finds new goes to <fuzz dir>/corpus/ (not checked in);
# the checked-in seeds are <fuzz dir>/seeds/.
set -euo pipefail
cd "$(dirname "$0")/.."
per_target="${FUZZ_SECONDS:-15}"
if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked
fi
export RUSTC_BOOTSTRAP=1
run() {
    local dir=$1 target=$2
    local corpora=("$dir/corpus/$target")
    mkdir -p "${corpora[0]}"
    if [ -d "$dir/seeds/$target" ]; then corpora+=("$dir/seeds/$target"); fi
    local log
    log=$(mktemp)
    if ! cargo fuzz run --fuzz-dir "$dir" --target-dir target/fuzz -s none --release "$target" "${corpora[@]}" -- \
        -max_total_time="$per_target" -rss_limit_mb=2048 -print_final_stats=1 >"$log" 2>&1; then
        tail -40 "$log"
        echo "fuzz: $dir $target FAILED (crashing input under $dir/artifacts/$target)"
        exit 1
    fi
    local runs
    runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo '?')
    echo "fuzz: $dir $target: $runs executions in ${per_target} s, no findings"
    rm -f "$log"
}
for t in cdr_decode mcap_reader config_toml; do run msgs/fuzz "$t"; done
for t in reply_parser request_parser; do run drivers/lens/fuzz "$t"; done
run drivers/projector/fuzz reply_parser
for t in gvcp_ack gvsp_packet genicam_xml frame_counters; do run drivers/camera/gige/fuzz "$t"; done
for t in client_message http_head; do run nodes/foxglove_bridge/fuzz "$t"; done
run nodes/depth_estimator/fuzz calibration_json
