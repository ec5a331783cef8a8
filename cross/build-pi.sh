#!/usr/bin/env bash
# Build a stripped release `markerloc` for a Raspberry Pi and print where it is.
#
#   cross/build-pi.sh [aarch64|armv7] [extra cargo build args...]
#
# aarch64 (default): 64-bit Raspberry Pi OS, any Pi 3 / 4 / 5 / Zero 2 W.
# armv7:             32-bit Raspberry Pi OS on a Pi 2 / 3 / 4 / Zero 2 W.
# Extra arguments go to `cargo build` (CI passes --locked). Tuning for one CPU is
# opt-in through RUSTFLAGS, see cross/README.md. Linkers are set in .cargo/config.toml.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."

arch=${1:-aarch64}
if [ $# -gt 0 ]; then shift; fi
case "$arch" in
    aarch64 | arm64)
        triple=aarch64-unknown-linux-gnu gnu=aarch64-linux-gnu
        pkgs="gcc-aarch64-linux-gnu libc6-dev-arm64-cross"
        ;;
    armv7 | armhf)
        triple=armv7-unknown-linux-gnueabihf gnu=arm-linux-gnueabihf
        pkgs="gcc-arm-linux-gnueabihf libc6-dev-armhf-cross"
        ;;
    -h | --help)
        sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'
        exit 0
        ;;
    *)
        echo "usage: $0 [aarch64|armv7] [cargo build args...]" >&2
        exit 2
        ;;
esac

if ! command -v "$gnu-gcc" >/dev/null; then
    echo "error: $gnu-gcc not found; install it: apt-get install $pkgs" >&2
    exit 1
fi
if ! rustup target list --installed 2>/dev/null | grep -qx "$triple"; then
    echo "error: Rust target $triple missing; install it: rustup target add $triple" >&2
    exit 1
fi

cargo build --release --target "$triple" "$@"

bin=target/$triple/release/markerloc
# The release profile already strips symbols; strip again in case a profile
# override (e.g. debug = true for profiling) left them in.
if command -v "$gnu-strip" >/dev/null; then
    "$gnu-strip" "$bin"
fi

bytes=$(stat -c %s "$bin")
echo "built: $bin"
awk -v b="$bytes" 'BEGIN { printf "size:  %d bytes (%.2f MB)\n", b, b / 1e6 }'
# The newest glibc symbol version it needs decides the oldest OS it runs on
# (Raspberry Pi OS 12 "bookworm" has glibc 2.36, 11 "bullseye" has 2.31).
if command -v "$gnu-objdump" >/dev/null; then
    glibc=$("$gnu-objdump" -T "$bin" | grep -o 'GLIBC_[0-9.]*' | sort -uV | tail -n1 || true)
    echo "needs: ${glibc:-no versioned glibc symbols} or newer on the Pi"
fi
