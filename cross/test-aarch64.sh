#!/usr/bin/env bash
# Run the library's unit tests compiled for aarch64 under qemu user-mode emulation,
# so the NEON code paths (which the x86_64 host never executes) are tested here.
#
#   cross/test-aarch64.sh [extra cargo test args...]   e.g. --locked, or a test name filter
#
# The runner `qemu-aarch64 -L /usr/aarch64-linux-gnu` comes from .cargo/config.toml;
# set CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER to override it. Expect the tests
# to run several times slower than natively.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."

triple=aarch64-unknown-linux-gnu
for tool in aarch64-linux-gnu-gcc qemu-aarch64; do
    if ! command -v "$tool" >/dev/null; then
        echo "error: $tool not found; install: apt-get install gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user" >&2
        exit 1
    fi
done
if [ ! -e /usr/aarch64-linux-gnu/lib/ld-linux-aarch64.so.1 ]; then
    echo "error: aarch64 sysroot missing; install: apt-get install libc6-dev-arm64-cross" >&2
    exit 1
fi

cargo test --lib --target "$triple" "$@"
