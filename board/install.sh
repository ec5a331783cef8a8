#!/usr/bin/env bash
# Install markerloc on the robot's Raspberry Pi (any systemd-based Linux works).
#
#   sudo ./install.sh [--binary PATH] [--enable]     install or upgrade (idempotent)
#   sudo ./install.sh --uninstall [--purge]          remove it again
#
# What it installs:
#   /usr/local/bin/markerloc                 the binary (default: ./markerloc beside this script)
#   /etc/markerloc/markerloc.toml            the config, only if absent (yours is never overwritten);
#   /etc/markerloc/markerloc.toml.example    the shipped example, always refreshed
#   /etc/systemd/system/markerloc.service    the service (not enabled unless --enable)
#   /etc/udev/rules.d/99-markerloc.rules     /dev/markerloc-camera and /dev/markerloc-serial
#   system user `markerloc`, in groups video (camera) and dialout (serial)
#
# Options:
#   --binary PATH   the markerloc binary to install (built by cross/build-pi.sh)
#   --enable        also enable the service at boot and (re)start it now
#   --uninstall     stop and remove the service, rules and binary; keeps config,
#                   recordings (/var/lib/markerloc) and the user
#   --purge         with --uninstall: also remove /etc/markerloc, /var/lib/markerloc, the user
#   --root DIR      act on the system image at DIR instead of / (staging, image building,
#                   tests): systemctl and udevadm are skipped, users are created with -R DIR
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)

usage() { sed -n '2,23p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }

binary=""
enable=false
uninstall=false
purge=false
root=/
while [ $# -gt 0 ]; do
    case "$1" in
        --binary) binary=${2:?--binary needs a path}; shift 2 ;;
        --enable) enable=true; shift ;;
        --uninstall) uninstall=true; shift ;;
        --purge) purge=true; shift ;;
        --root) root=${2:?--root needs a directory}; shift 2 ;;
        -h | --help) usage; exit 0 ;;
        *) echo "install.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    esac
done
if $purge && ! $uninstall; then
    echo "install.sh: --purge only goes with --uninstall" >&2
    exit 2
fi

root=${root%/}
live=false # acting on the running system, so services and udev can be poked
if [ -z "$root" ]; then
    live=true
elif [ ! -d "$root" ]; then
    echo "install.sh: --root $root is not a directory" >&2
    exit 2
fi
if $live && [ "$(id -u)" -ne 0 ]; then
    echo "install.sh: run as root (sudo $0 $*)" >&2
    exit 1
fi

BIN=/usr/local/bin/markerloc
CONF_DIR=/etc/markerloc
UNIT=/etc/systemd/system/markerloc.service
RULES=/etc/udev/rules.d/99-markerloc.rules
STATE_DIR=/var/lib/markerloc
USER_NAME=markerloc

say() { printf 'markerloc install: %s\n' "$*"; }
systemd_running() { $live && [ -d /run/systemd/system ]; }
# useradd & co. take -R DIR to work on another system image.
root_opt=()
$live || root_opt=(--root "$root")
has_user() { grep -q "^$USER_NAME:" "$root/etc/passwd" 2>/dev/null; }
has_group() { grep -q "^$1:" "$root/etc/group" 2>/dev/null; }
in_group() { grep -Eq "^$1:[^:]*:[^:]*:(.*,)?$USER_NAME(,|$)" "$root/etc/group" 2>/dev/null; }

device_of() { case "$1" in video) echo camera ;; *) echo "serial port" ;; esac; }

reload_udev() {
    if $live && command -v udevadm >/dev/null; then
        udevadm control --reload-rules
        udevadm trigger --subsystem-match=video4linux --subsystem-match=tty || true
    fi
}

do_uninstall() {
    if systemd_running; then
        systemctl disable --now markerloc.service 2>/dev/null || true
    fi
    local f
    for f in "$UNIT" "$RULES" "$BIN"; do
        if [ -e "$root$f" ]; then
            rm -f "$root$f"
            say "removed $f"
        fi
    done
    if systemd_running; then systemctl daemon-reload; fi
    reload_udev
    if $purge; then
        rm -rf "${root:?}$CONF_DIR" "${root:?}$STATE_DIR"
        say "removed $CONF_DIR and $STATE_DIR"
        if has_user; then
            userdel "${root_opt[@]}" "$USER_NAME"
            say "removed user $USER_NAME"
        fi
    else
        say "kept $CONF_DIR, $STATE_DIR and user $USER_NAME (add --purge to remove them)"
    fi
}

find_binary() {
    if [ -n "$binary" ]; then
        echo "$binary"
        return
    fi
    local c
    for c in "$here/markerloc" "$here/../target/release/markerloc"; do
        if [ -f "$c" ]; then
            echo "$c"
            return
        fi
    done
    echo "install.sh: no markerloc binary found beside this script or in ../target/release;" \
        "build one with cross/build-pi.sh and pass it with --binary PATH" >&2
    exit 1
}

do_install() {
    local src
    src=$(find_binary)
    # Fail before touching anything if the binary cannot run here (e.g. an aarch64 build
    # on 32-bit Raspberry Pi OS, or a glibc newer than the OS has).
    if $live; then
        local version
        if ! version=$("$src" --version 2>&1); then
            echo "install.sh: $src does not run on this machine: $version" >&2
            echo "  (uname -m says $(uname -m); 64-bit OS needs the aarch64 build, 32-bit the armv7 one)" >&2
            exit 1
        fi
        say "binary: $version"
    fi

    # Binary: copy then rename, so a running service keeps its old file until restarted.
    install -d -m 0755 "$root$(dirname "$BIN")"
    install -m 0755 "$src" "$root$BIN.new"
    mv -f "$root$BIN.new" "$root$BIN"
    say "installed $BIN"

    install -d -m 0755 "$root$CONF_DIR"
    install -m 0644 "$here/markerloc.toml" "$root$CONF_DIR/markerloc.toml.example"
    if [ -e "$root$CONF_DIR/markerloc.toml" ]; then
        say "kept existing $CONF_DIR/markerloc.toml (example refreshed beside it)"
    else
        install -m 0644 "$here/markerloc.toml" "$root$CONF_DIR/markerloc.toml"
        say "installed $CONF_DIR/markerloc.toml: edit it for your camera and markers"
    fi

    install -D -m 0644 "$here/markerloc.service" "$root$UNIT"
    install -D -m 0644 "$here/99-markerloc.rules" "$root$RULES"
    say "installed $UNIT and $RULES"

    if ! has_user; then
        useradd "${root_opt[@]}" --system --user-group --no-create-home \
            --home-dir "$STATE_DIR" --shell /usr/sbin/nologin \
            --comment "markerloc localisation service" "$USER_NAME"
        say "created system user $USER_NAME"
    fi
    local g
    for g in video dialout; do
        if ! has_group "$g"; then
            say "warning: group $g does not exist; $USER_NAME may not open the $(device_of "$g")"
        elif ! in_group "$g"; then
            usermod "${root_opt[@]}" -a -G "$g" "$USER_NAME"
            say "added $USER_NAME to group $g"
        fi
    done

    reload_udev
    if systemd_running; then
        systemctl daemon-reload
        if $enable; then
            systemctl enable markerloc.service
            systemctl restart markerloc.service
            say "service enabled and (re)started: journalctl -u markerloc -f"
        else
            # An upgrade must not leave the old binary running.
            systemctl try-restart markerloc.service
            say "service installed, not enabled: sudo systemctl enable --now markerloc"
        fi
    elif $live; then
        say "systemd is not running here: service files installed but not started"
    fi
}

if $uninstall; then
    do_uninstall
else
    do_install
fi
