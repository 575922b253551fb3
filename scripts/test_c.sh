#!/usr/bin/env bash
# The C stage of scripts/test.sh (also runnable alone): librsca (cargo build -p rsca-c, or the
# one in $RSCA_LIB_DIR), the `rsca` binary ($RSCA_BIN, else target/debug/rsca), the C test
# program compiled with cc (AddressSanitizer + LeakSanitizer when the compiler has them), the
# C++ wrapper's smoke test against the static library (when a C++ compiler exists), the MuJoCo
# examples (`make -C examples/c`, when Python has mujoco==4.0.1), then the test program, which
# starts `rsca serve` itself and ends with the line "c: N passed, M failed". Exit status 0 only
# when M is 0.
set -euo pipefail
cd "$(dirname "$0")/.."

py=python3
if [ -x .venv/bin/python ]; then
    py="$PWD/.venv/bin/python"
fi
target_dir=$(cargo metadata --format-version 1 --no-deps --locked \
    | "$py" -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
# librsca: $RSCA_LIB_DIR as it is when set (scripts/test.sh points it at the one `cargo test
# --workspace` just built, because `cargo build -p rsca-c` resolves the features of rsca-c's
# graph alone, e.g. serde's, and would build its dependencies again); else cargo builds it.
lib="$target_dir/debug"
cargo_build=1
if [ -n "${RSCA_LIB_DIR:-}" ]; then
    lib="$RSCA_LIB_DIR"
    cargo_build=0
else
    cargo build -p rsca-c --locked --quiet
fi
rsca_bin="${RSCA_BIN:-$target_dir/debug/rsca}"
if [ ! -x "$rsca_bin" ]; then
    cargo build -p rsca-cli --locked --quiet
fi
build=bindings/c/build
mkdir -p "$build"

cc=${CC:-cc}
san=""
if echo 'int main(void){return 0;}' | "$cc" -x c -fsanitize=address -o "$build/asan-probe" - \
    2>/dev/null; then
    san="-fsanitize=address -fno-omit-frame-pointer"
fi
rm -f "$build/asan-probe"
# shellcheck disable=SC2086 # $san is a list of flags
"$cc" -std=c11 -O1 -g -Wall -Wextra -Werror $san -Ibindings/c/include \
    bindings/c/tests/test_rsca.c -o "$build/test_rsca" \
    -L"$lib" -lrsca -Wl,-rpath,"$lib" -lpthread -lm
echo "test_c: test program built with ${san:-no sanitizer}"

hpp=""
if command -v "${CXX:-c++}" >/dev/null 2>&1; then
    "${CXX:-c++}" -std=c++17 -O1 -Wall -Wextra -Werror -Ibindings/c/include \
        bindings/c/tests/smoke.cpp -o "$build/smoke_hpp" "$lib/librsca.a" -lpthread -ldl -lm
    hpp="$build/smoke_hpp"
else
    echo "test_c: no C++ compiler: rsca.hpp's smoke test is skipped"
fi

example="" callback=""
if "$py" -c 'import mujoco' 2>/dev/null; then
    make -C examples/c --no-print-directory PYTHON="$(command -v "$py")" \
        CARGO_FLAGS="--locked --quiet" CARGO_BUILD="$cargo_build" RSCA_LIB_DIR="$lib" >/dev/null
    example=examples/c/inverted_pendulum
    callback=examples/c/control_callback
else
    echo "test_c: $py has no mujoco module: the MuJoCo examples are skipped (pip install mujoco==4.0.1)"
fi

RSCA_BIN="$rsca_bin" RSCA_C_EXAMPLE="$example" RSCA_C_CALLBACK="$callback" \
    RSCA_HPP_SMOKE="$hpp" ASAN_OPTIONS="${ASAN_OPTIONS:-detect_leaks=1}" "$build/test_rsca"
