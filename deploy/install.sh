#!/usr/bin/env bash
# Install robotd on a robot (Debian / Raspberry Pi OS), from this checkout:
#   /opt/robotd/venv                    a virtual environment with robotd and its dependencies
#   /opt/robotd/bin/robotd-make-certs   deploy/zenoh/make-certs.sh
#   /etc/robotd/robotd.toml             the daemon's config (an edited one is never overwritten)
#   /etc/robotd/zenoh/*.json5           secured-bus configs (same rule)
#   /etc/systemd/system/robotd.service  the unit
#   /etc/udev/rules.d/99-robotd.rules   /dev/robot-base
#   user robotd (system user, member of dialout)
#
# usage: deploy/install.sh [--root DIR] [--no-venv] [--enable] [--uninstall [--purge]]
#   --root DIR   install under DIR instead of / (also: DESTDIR=DIR); nothing outside DIR is
#                touched: no user is created and systemctl / udevadm are not called. A venv
#                made there records DIR in its scripts: it is for tests, not to be moved.
#   --no-venv    skip the virtual environment (the slow pip step)
#   --enable     also enable and start the unit (real root only)
#   --uninstall  remove what install put there; keeps logs, certificates and edited configs
#   --purge      with --uninstall: remove those too, and the robotd user
# Environment: PYTHON (default python3) makes the venv; PIP_* variables reach pip.
# Running it twice gives the same result as running it once.
set -euo pipefail

src="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
root="${DESTDIR:-/}"
venv=1 enable=0 uninstall=0 purge=0
python="${PYTHON:-python3}"

die() { echo "install.sh: $*" >&2; exit 1; }
usage() {
    sed -n 's/^# \{0,1\}//; /^usage:/,/^Running/p' "${BASH_SOURCE[0]}" >&2
    exit 2
}
while (($#)); do
    case "$1" in
        --root) [ $# -ge 2 ] || { echo "install.sh: --root needs a directory" >&2; usage; }
                root="$2"; shift 2 ;;
        --root=*) root="${1#--root=}"; shift ;;
        --no-venv) venv=0; shift ;;
        --enable) enable=1; shift ;;
        --uninstall) uninstall=1; shift ;;
        --purge) purge=1; shift ;;
        -h|--help) usage ;;
        *) echo "install.sh: unknown argument '$1'" >&2; usage ;;
    esac
done
[ -n "$root" ] || die "--root must not be empty"
((purge == 0 || uninstall == 1)) || die "--purge only goes with --uninstall"
root="$(realpath -m "$root")"
real=0
[ "$root" = / ] && real=1
R="${root%/}"  # prefix for every path below; empty for the real root

opt="$R/opt/robotd"
etc="$R/etc/robotd"
unit="$R/etc/systemd/system/robotd.service"
rule="$R/etc/udev/rules.d/99-robotd.rules"
state="$R/var/lib/robotd"
# Checksums of the configs as shipped: an installed config that still matches is ours to
# replace or remove; one that does not was edited and is kept.
pristine="$opt/share/pristine.sha256"

if ((real)); then
    [ "$(id -u)" -eq 0 ] || die "installing to / needs root (sudo), or use --root DIR"
fi

say() { echo "install.sh: $*"; }
# Where /usr/local/bin/<tool> points (paths as on the robot, whatever --root stages).
link_target() {
    case "$1" in
        robotd-make-certs) echo /opt/robotd/bin/robotd-make-certs ;;
        *) echo "/opt/robotd/venv/bin/$1" ;;
    esac
}
sum() { sha256sum "$1" | cut -d' ' -f1; }
# The shipped checksum recorded for an installed path, or nothing.
recorded() { [ -f "$pristine" ] && awk -v p="$1" '$2 == p { print $1 }' "$pristine" || true; }

# Install a config file unless the installed one was edited; then the new one goes beside it.
install_config() {
    local from="$1" to="$2" rel="${2#"$R"}" old
    mkdir -p "$(dirname "$to")"
    if [ -e "$to" ] && ! cmp -s "$from" "$to"; then
        old="$(recorded "$rel")"
        if [ "$old" != "$(sum "$to")" ]; then
            install -m 0640 "$from" "$to.dist"
            say "kept edited $rel; the shipped version is $rel.dist"
            return 0
        fi
    fi
    install -m 0640 "$from" "$to"
    rm -f "$to.dist"
}

configs() {  # source path, installed path (without $R) for every config file
    echo "$src/deploy/robotd.toml /etc/robotd/robotd.toml"
    local f
    for f in "$src"/deploy/zenoh/*.json5 "$src"/deploy/zenoh/users.example.txt; do
        echo "$f /etc/robotd/zenoh/$(basename "$f")"
    done
}

do_install() {
    [ -f "$src/deploy/robotd.toml" ] || die "missing $src/deploy/robotd.toml"
    [ -f "$src/pyproject.toml" ] || die "no pyproject.toml in $src: run from the checkout"

    if ((real)); then
        getent group dialout >/dev/null || groupadd --system dialout
        if ! getent passwd robotd >/dev/null; then
            useradd --system --user-group --home-dir /var/lib/robotd --no-create-home \
                --shell /usr/sbin/nologin --comment "robotd daemon" robotd
            say "created system user robotd"
        fi
        usermod -a -G dialout robotd
    fi

    mkdir -p "$opt/bin" "$opt/share/doc" "$etc/zenoh" "$etc/certs"
    if ((venv)); then
        [ -x "$opt/venv/bin/python" ] || "$python" -m venv "$opt/venv"
        # pip builds a local project in place: build from a copy, so the checkout (perhaps
        # a user's, installed from with sudo) gets no root-owned build/ or egg-info.
        local stage
        stage="$(mktemp -d)"
        tar -C "$src" --exclude=./.git --exclude=./.venv --exclude=./build \
            --exclude='*.egg-info' --exclude=__pycache__ --exclude=./firmware -cf - . |
            tar -C "$stage" -xf -
        "$opt/venv/bin/python" -m pip install --quiet --disable-pip-version-check \
            --upgrade "$stage" || { rm -rf "$stage"; die "pip install failed"; }
        rm -rf "$stage"
        "$opt/venv/bin/robotd" --help >/dev/null || die "the installed robotd does not run"
    fi
    install -m 0755 "$src/deploy/zenoh/make-certs.sh" "$opt/bin/robotd-make-certs"
    # On PATH: robotctl status, robotd-make-certs ... as the docs type them (a file of the same
    # name that is not our link is left alone).
    mkdir -p "$R/usr/local/bin"
    local tool target
    for tool in robotd robotctl robotd-make-certs; do
        target="$(link_target "$tool")"
        if [ -L "$R/usr/local/bin/$tool" ] || [ ! -e "$R/usr/local/bin/$tool" ]; then
            ln -sfn "$target" "$R/usr/local/bin/$tool"
        else
            say "kept $R/usr/local/bin/$tool (not ours); robotd's is $target"
        fi
    done
    [ -f "$src/docs/deploy.md" ] && install -m 0644 "$src/docs/deploy.md" "$opt/share/doc/"

    local from to new
    new="$(mktemp)"
    while read -r from to; do
        install_config "$from" "$R$to"
        echo "$(sum "$from")  $to" >> "$new"
    done < <(configs)
    install -m 0644 "$new" "$pristine"
    rm -f "$new"

    install -D -m 0644 "$src/deploy/robotd.service" "$unit"
    install -D -m 0644 "$src/deploy/99-robotd.rules" "$rule"

    if ((real)); then
        # Config and keys readable by the daemon, writable by root only.
        chown -R root:robotd "$etc"
        chmod 0750 "$etc" "$etc/zenoh" "$etc/certs"
        install -d -o robotd -g robotd -m 0750 "$state" "$state/logs"
        # In a chroot or an image build neither manager runs: the files apply at next boot.
        systemctl daemon-reload || say "systemd not running: the unit applies at next boot"
        if udevadm control --reload; then
            udevadm trigger --subsystem-match=tty --action=add || true
        else
            say "udev not running: the rule applies at next boot"
        fi
        if ((enable)); then
            systemctl enable --now robotd.service
            say "installed and started: systemctl status robotd"
        else
            say "installed. Start it with: systemctl enable --now robotd"
        fi
    else
        mkdir -p "$state/logs"
        ((enable == 0)) || say "--enable ignored: not installing to /"
        say "installed under $root"
    fi
}

do_uninstall() {
    if ((real)); then
        systemctl disable --now robotd.service 2>/dev/null || true
    fi
    rm -f "$unit" "$rule"
    local tool
    for tool in robotd robotctl robotd-make-certs; do
        if [ "$(readlink "$R/usr/local/bin/$tool" 2>/dev/null)" = "$(link_target "$tool")" ]; then
            rm -f "$R/usr/local/bin/$tool"
        fi
    done
    # The configs install recorded; an older install may have shipped others than this checkout.
    local shipped rel
    # (with --purge they go below all the same: saying they stay had been wrong)
    [ -f "$pristine" ] || ((purge)) || say "no $pristine: configs are left in place"
    while read -r shipped rel; do
        rm -f "$R$rel.dist"
        [ -e "$R$rel" ] || continue
        if ((purge)) || [ "$shipped" = "$(sum "$R$rel")" ]; then
            rm -f "$R$rel"
        else
            say "kept edited $rel (use --purge to remove it)"
        fi
    done < <([ -f "$pristine" ] && cat "$pristine")
    rm -rf "$opt"
    if ((purge)); then
        rm -rf "$etc" "$state"
    fi
    # Directories left empty go too; ones holding certificates, logs or edits stay.
    rmdir "$etc/certs" "$etc/zenoh" "$etc" 2>/dev/null || true
    rmdir "$state/logs" "$state" 2>/dev/null || true
    if ((real)); then
        systemctl daemon-reload || true
        udevadm control --reload || true
        if ((purge)) && getent passwd robotd >/dev/null; then
            userdel robotd
        fi
    fi
    say "uninstalled from $root"
}

if ((uninstall)); then do_uninstall; else do_install; fi
