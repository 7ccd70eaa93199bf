#!/usr/bin/env bash
# Long fuzz runs of checkup's readers of outside bytes (the proptest targets in tests/csv_fuzz.rs
# and tests/fuzz.rs, which `cargo test` runs briefly with a fixed seed).
#
#   tools/fuzz.sh [MINUTES] [TARGET...]     TARGET: csv parquet mdf4 manifest config bundle (default: all)
#
# Each target runs for MINUTES (default 10; FUZZ_SECONDS overrides, for a short try) in rounds of FUZZ_CASES cases (default 20000), each
# round with the next seed (from FUZZ_SEED, default 1). A failing round stops that target; its
# proptest output (the shrunk input) is kept in FUZZ_LOG_DIR (default /tmp/checkup-fuzz). The
# summary gives each target's completed rounds, cases executed and failures.
set -euo pipefail
cd "$(dirname "$0")/.."

minutes=${1:-10}
shift || true
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(csv parquet mdf4 manifest config bundle)
cases=${FUZZ_CASES:-20000}
seed0=${FUZZ_SEED:-1}
logs=${FUZZ_LOG_DIR:-/tmp/checkup-fuzz}
mkdir -p "$logs"

# target -> test file and test name filter
spec() {
    case $1 in
        csv) echo "csv_fuzz never_panic" ;;
        parquet) echo "fuzz parquet_mutations_never_panic" ;;
        mdf4) echo "fuzz mdf4_mutations_never_panic" ;;
        manifest) echo "fuzz manifests_never_panic_and_accepted_paths_stay_inside" ;;
        config) echo "fuzz config_text_and_overrides_never_panic" ;;
        bundle) echo "fuzz mutated_bundles_never_panic" ;;
        *) echo "unknown target $1 (csv parquet mdf4 manifest config bundle)" >&2; exit 2 ;;
    esac
}

# Build the two test binaries once and run copies of them, so editing or rebuilding the tree
# during a long run changes nothing under it.
mkdir -p "$logs/bin"
for exe in $(cargo test --no-run --test fuzz --test csv_fuzz --message-format=json 2>/dev/null |
    grep -o '"executable":"[^"]*"' | cut -d'"' -f4); do
    name=$(basename "$exe")
    cp "$exe" "$logs/bin/${name%-*}"
done
[ -x "$logs/bin/fuzz" ] && [ -x "$logs/bin/csv_fuzz" ] || { echo "building the fuzz targets failed" >&2; exit 2; }

summary=()
for t in "${targets[@]}"; do
    read -r file filter <<<"$(spec "$t")"
    # csv_fuzz holds two targets (raw bytes and CSV-like text): a round runs both.
    per_round=$cases
    [ "$t" = csv ] && per_round=$((2 * cases))
    end=$(($(date +%s) + ${FUZZ_SECONDS:-$((60 * minutes))}))
    rounds=0 failures=0 seed=$seed0
    while [ "$(date +%s)" -lt "$end" ]; do
        log="$logs/$t-seed$seed.log"
        if PROPTEST_CASES=$cases PROPTEST_RNG_SEED=$seed "$logs/bin/$file" --quiet "$filter" >"$log" 2>&1; then
            rm -f "$log"
            rounds=$((rounds + 1))
        else
            failures=$((failures + 1))
            echo "$t: FAILED with PROPTEST_RNG_SEED=$seed, see $log" >&2
            break
        fi
        seed=$((seed + 1))
    done
    line="$t: $rounds rounds, $((rounds * per_round)) cases, $failures failures (seeds $seed0..$((seed - 1)), ${FUZZ_SECONDS:-$((60 * minutes))} s)"
    echo "$line"
    summary+=("$line")
done
printf '%s\n' "--- summary" "${summary[@]}"
