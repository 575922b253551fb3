#!/usr/bin/env bash
# The project's test command (README "Run the tests"; .ci/run calls exactly this).
# Formatting and lints first (cheap, and they fail fast), then every test of the workspace,
# then the Python package: a .venv with the pinned test dependencies, the extension built by
# maturin and installed into it, ruff, and pytest against real gymnasium, MuJoCo and pybullet;
# then the C API (scripts/test_c.sh: librsca, a C test program, the MuJoCo C examples).
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v cargo >/dev/null 2>&1; then
    echo "cargo not found: install the Rust toolchain (rustup) first" >&2
    exit 1
fi
rustup component add rustfmt clippy >/dev/null 2>&1 || true

# Wall time of each stage, printed as a table before the closing lines.
stage_names=()
stage_secs=()
stage_start=$SECONDS
stage_done() {
    stage_names+=("$1")
    stage_secs+=($((SECONDS - stage_start)))
    stage_start=$SECONDS
}

echo "== cargo fmt --check"
cargo fmt --all -- --check
stage_done "cargo fmt"
echo "== cargo clippy (all targets, warnings are errors)"
cargo clippy --workspace --all-targets --locked -- -D warnings
stage_done "cargo clippy"
echo "== cargo test"
log=$(mktemp)
pylog=$(mktemp)
clog=$(mktemp)
wheels=$(mktemp -d)
trap 'rm -rf "$log" "$pylog" "$clog" "$wheels"' EXIT
set +e
# Built first, apart, so that the table tells the build from the tests (same profile, no cost).
cargo test --workspace --locked --no-run 2>&1 | tee "$log"
stage_done "cargo test: build"
cargo test --workspace --locked --no-fail-fast 2>&1 | tee -a "$log"
rust_status=${PIPESTATUS[0]}
set -e
stage_done "cargo test: run"

# The Python package (bindings/python). pybullet has a binary wheel for CPython 3.11 only.
python_status=0
echo "== python: .venv, pinned test dependencies, the extension (maturin), ruff, pytest"
if [ ! -x .venv/bin/python ]; then
    if ! command -v python3.11 >/dev/null 2>&1; then
        echo "python3.11 not found: the Python tests need CPython 3.11 with pip and venv" >&2
        exit 1
    fi
    python3.11 -m venv .venv
fi
py=.venv/bin/python
"$py" -m pip install --quiet --disable-pip-version-check -r bindings/python/requirements-test.txt
# Build the wheel exactly as `pip install ./bindings/python` would (maturin, the workspace's
# Cargo.lock), then install that wheel; the dev profile (opt-level 2) shares the test build.
"$py" -m maturin build --locked --strip --quiet -m bindings/python/Cargo.toml -o "$wheels" \
    --interpreter "$py"
"$py" -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps \
    "$wheels"/rsca-*.whl
stage_done "python: venv, pip, maturin"
echo "== ruff"
if ! .venv/bin/ruff check bindings/python examples/python; then
    python_status=1
fi
if ! .venv/bin/ruff format --check bindings/python examples/python; then
    python_status=1
fi
stage_done "python: ruff"
echo "== pytest"
# The `rsca` binary `cargo test` built: test_ray.py compares rsca.ray's results with its own.
target_dir=$(cargo metadata --format-version 1 --no-deps --locked \
    | "$py" -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
if [ -x "$target_dir/debug/rsca" ]; then
    export RSCA_BIN="$target_dir/debug/rsca"
fi
set +e
(cd bindings/python && "../../$py" -m pytest -p no:cacheprovider tests) 2>&1 | tee "$pylog"
pytest_status=${PIPESTATUS[0]}
set -e
if [ "$pytest_status" -ne 0 ]; then
    python_status=1
fi
stage_done "python: pytest"

# The C API (crates/rsca-c, bindings/c, examples/c): librsca as `cargo test` built it, the
# C test program compiled with cc against a real `rsca serve`, the MuJoCo examples
# against the .venv's mujoco wheel. Its closing line is "c: N passed, M failed".
echo "== c: librsca, the C test program against rsca serve, the MuJoCo examples (scripts/test_c.sh)"
# `cargo test --workspace` built librsca for rsca-c's own tests (target/debug/deps, the
# workspace's features): the C stage links that one rather than building it again.
if [ -f "$target_dir/debug/deps/librsca.so" ] && [ -f "$target_dir/debug/deps/librsca.a" ]; then
    export RSCA_LIB_DIR="$target_dir/debug/deps"
fi
set +e
./scripts/test_c.sh 2>&1 | tee "$clog"
c_status=${PIPESTATUS[0]}
set -e
stage_done "c: scripts/test_c.sh"

echo "== stage times"
total=0
for i in "${!stage_names[@]}"; do
    printf '%-30s %5d s\n' "${stage_names[$i]}" "${stage_secs[$i]}"
    total=$((total + stage_secs[i]))
done
printf '%-30s %5d s\n' "total" "$total"

# One closing line per language (cargo prints one per test binary, the last of which is often
# an empty doc-test run; pytest's own summary line counts errors apart from failures).
awk '/^test result:/ { p += $4; f += $6 } END { printf "rust: %d passed, %d failed\n", p, f }' "$log"
summary=$(grep -E '^=+ .*(passed|failed|error).* in [0-9.]+s' "$pylog" | tail -n 1 || true)
count() { echo "$summary" | grep -oE "[0-9]+ $1" | grep -oE '[0-9]+' || echo 0; }
py_passed=$(count passed)
py_failed=$(($(count failed) + $(count 'errors?')))
if [ -z "$summary" ]; then
    py_failed=$((py_failed + 1))  # pytest did not get to its summary
fi
echo "python: ${py_passed} passed, ${py_failed} failed"
c_line=$(grep -E '^c: [0-9]+ passed, [0-9]+ failed$' "$clog" | tail -n 1 || true)
if [ -z "$c_line" ]; then
    c_line="c: 0 passed, 1 failed"  # the C stage did not get to its closing line
    c_status=1
fi
echo "$c_line"
if [ "$rust_status" -ne 0 ] || [ "$python_status" -ne 0 ] || [ "$py_failed" -ne 0 ] \
    || [ "$c_status" -ne 0 ]; then
    exit 1
fi
