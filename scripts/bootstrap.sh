#!/usr/bin/env bash
# Set up meshlab-motion on a Debian machine and run something with it.
#
#   bash scripts/bootstrap.sh demo          set up, then run the main job on the bundled sample
#   bash scripts/bootstrap.sh test [ARGS]   set up, then run the whole test suite (ARGS go to pytest)
#   bash scripts/bootstrap.sh setup         set up only
#
# Set-up installs only what is missing, so a second run takes a second or two:
#   1. the Debian libraries pymeshlab and open3d need to import and to render headless
#      (checked with dpkg; apt-get update runs once, only when something is missing; sudo when not root);
#   2. a virtual environment in .venv (python3 >= 3.10; PYTHON=/path/to/python to choose another);
#   3. `pip install -e .[dev]`, only when pyproject.toml changed since the last install
#      (its sha256 is kept in .venv/.setup-stamp) or the package does not import.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
STAMP="$VENV/.setup-stamp"
PYTHON="${PYTHON:-python3}"
DEB_PACKAGES=(libusb-1.0-0 libgl1 libegl1 libgomp1 mesa-vulkan-drivers libvulkan1 xvfb xauth
              libx11-6 libxrandr2 libxinerama1 libxcursor1 libxi6)  # the last five: the gui's GLFW window

say() { printf 'bootstrap: %s\n' "$*" >&2; }
die() { say "error: $*"; exit 1; }

APT_UPDATED=0
apt_install() {
    local sudo=()
    if [ "$(id -u)" -ne 0 ]; then
        command -v sudo >/dev/null 2>&1 || die "need root or sudo to install: $*"
        sudo=(sudo)
    fi
    if [ "$APT_UPDATED" -eq 0 ]; then
        say "apt-get update"
        "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get update -qq
        APT_UPDATED=1
    fi
    say "apt-get install $*"
    "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@"
}

deb_installed() {
    dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"
}

setup_debian() {
    if ! command -v dpkg-query >/dev/null 2>&1; then
        say "not a Debian system (no dpkg): skipping system libraries (${DEB_PACKAGES[*]})"
        return
    fi
    local missing=() p
    for p in "${DEB_PACKAGES[@]}"; do
        deb_installed "$p" || missing+=("$p")
    done
    if [ "${#missing[@]}" -gt 0 ]; then
        apt_install "${missing[@]}"
    fi
}

# pip's own notes (index locations, setuptools' build warnings) go to a log, shown only when pip fails;
# while it runs, a line every PROGRESS_SECONDS (default 15) says how long and what pip is doing
quiet_pip() {
    local log="$VENV/pip.log" pid rc=0 t=0 every="${PROGRESS_SECONDS:-15}" last n
    "$VENV/bin/python" -m pip "$@" >"$log" 2>&1 &
    pid=$!
    while kill -0 "$pid" 2>/dev/null; do
        sleep 1
        t=$((t + 1))
        if [ $((t % every)) -eq 0 ] && kill -0 "$pid" 2>/dev/null; then
            n="$(grep -c '^Collecting' "$log" || true)"
            last="$(grep -E '^ *(Collecting|Downloading|Using cached|Building|Installing|Successfully)' "$log" \
                    | tail -n 1 | sed 's/^ *//' | cut -c1-90 || true)"
            say "pip ${1:-}: ${t}s, ${n:-0} packages collected${last:+; now: $last}"
        fi
    done
    wait "$pid" || rc=$?
    if [ "$rc" -ne 0 ]; then
        tail -n 30 "$log" >&2
        die "pip $* failed (full log: $log)"
    fi
}

setup_venv() {
    command -v "$PYTHON" >/dev/null 2>&1 || die "$PYTHON not found (install python3 >= 3.10 or set PYTHON=...)"
    "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 10))' \
        || die "$PYTHON is $("$PYTHON" -V 2>&1); meshlab-motion needs Python >= 3.10"
    if [ ! -x "$VENV/bin/python" ]; then
        if ! "$PYTHON" -c 'import venv, ensurepip' >/dev/null 2>&1; then
            command -v dpkg-query >/dev/null 2>&1 || die "$PYTHON cannot create virtual environments"
            local ver
            ver="$("$PYTHON" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
            apt_install python3-venv "python${ver}-venv"
        fi
        say "creating $VENV"
        "$PYTHON" -m venv "$VENV"
        quiet_pip install --upgrade pip
    fi
    local want have=""
    want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
    [ -f "$STAMP" ] && have="$(cat "$STAMP")"
    if [ "$want" != "$have" ] || ! "$VENV/bin/python" -c 'import meshlab_motion' >/dev/null 2>&1 \
        || [ ! -x "$VENV/bin/meshlab-motion" ]; then
        say "pip install -e .[dev] (pyproject.toml changed or package missing; a first set-up downloads" \
            "about 1 GB and takes a few minutes: a line every ${PROGRESS_SECONDS:-15} s)"
        quiet_pip install -e ".[dev]"
        printf '%s\n' "$want" > "$STAMP"
    fi
}

setup() {
    setup_debian
    setup_venv
}

run_tests() {
    local rc=0
    "$VENV/bin/python" -m pytest "$@" || rc=$?
    if [ "$rc" -eq 5 ]; then
        say "error: pytest collected no tests (exit 5): the test suite is missing or deselected"
        return 1
    fi
    return "$rc"
}

run_demo() {
    export PATH="$VENV/bin:$PATH"
    # ---- DEMO: the main job on the bundled sample (one line; later issues change it) ----
    meshlab-motion compress samples/creature -o out/demo/creature.mmc --report out/demo/creature.json --overwrite && meshlab-motion decompress out/demo/creature.mmc -o out/demo/creature-decoded --overwrite
}

mode="${1:-}"
[ "$#" -gt 0 ] && shift
case "$mode" in
    demo) setup; run_demo "$@" ;;
    test) setup; run_tests "$@" ;;
    setup) setup; say "ready: $VENV" ;;
    *) printf 'usage: bash scripts/bootstrap.sh {demo|test [pytest args]|setup}\n' >&2; exit 2 ;;
esac
