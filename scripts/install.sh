#!/usr/bin/env bash
# Install tsvec and the system packages it needs on Debian 12 (bookworm).
#
# One script for every fresh machine: the Dockerfile runs it during the image build, and
# .ci/run runs it in CI, so that CI proves the container's install steps.
#
#   scripts/install.sh [--ci] [--with-browser] [--extras LIST] [--editable]
#                      [--system-only | --python-only] [--image] [--python PATH]
#
#   --ci            install the test tools and Ray too (extras "test,ipopt,cluster,video"
#                   instead of "ipopt,video"; the Ray test of `tsvec bench --ray` runs in CI)
#   --with-browser  also install Debian's chromium (the browser end-to-end tests drive it)
#   --extras LIST   pip extras to install, comma separated (overrides --ci's choice)
#   --editable      pip install -e (a development checkout) instead of a regular install
#   --system-only   only the apt-get step;  --python-only: only the pip step
#   --image         for container builds: no pip cache, apt lists removed afterwards
#   --python PATH   the interpreter whose pip installs tsvec (default: $PYTHON, else python3,
#                   else python; an active virtualenv's python comes first on PATH anyway)
#
# Idempotent: apt-get runs only for packages that are missing (so a second run needs no
# network for that step); pip skips requirements that are already satisfied.
# Network: Debian's archive (apt-get) and PyPI (pip), nothing else.
set -euo pipefail

log() { printf '[install %s] %s\n' "$(date +%H:%M:%S)" "$*"; }
die() { printf '[install] ERROR: %s\n' "$*" >&2; exit 1; }

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

ci=0
browser=0
extras=""
editable=0
do_system=1
do_python=1
image=0
python_bin="${PYTHON:-}"

while [[ $# -gt 0 ]]; do
    case "$1" in
        --ci) ci=1 ;;
        --with-browser) browser=1 ;;
        --extras) [[ $# -ge 2 ]] || die "--extras needs a value"; extras="$2"; shift ;;
        --extras=*) extras="${1#*=}" ;;
        --editable) editable=1 ;;
        --system-only) do_python=0 ;;
        --python-only) do_system=0 ;;
        --image) image=1 ;;
        --python) [[ $# -ge 2 ]] || die "--python needs a value"; python_bin="$2"; shift ;;
        --python=*) python_bin="${1#*=}" ;;
        -h|--help) sed -n '2,22p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown option '$1' (see --help)" ;;
    esac
    shift
done
[[ $do_system -eq 1 || $do_python -eq 1 ]] || die "--system-only and --python-only exclude each other"
if [[ -z "$extras" ]]; then
    if [[ $ci -eq 1 ]]; then extras="test,ipopt,cluster,video"; else extras="ipopt,video"; fi
fi

# --- system packages (apt-get) ------------------------------------------------------------
# IPOPT and its build tools are for cyipopt (the `ipopt` extra builds it from source on Linux).
apt_packages=(coinor-libipopt-dev liblapack-dev libblas-dev pkg-config build-essential)
# curl: the container's HEALTHCHECK; ca-certificates: pip over HTTPS on a slim base.
apt_packages+=(curl ca-certificates)
if [[ $browser -eq 1 ]]; then apt_packages+=(chromium); fi
# Offscreen OpenGL for `tsvec ik --video` (MuJoCo via EGL on Mesa's software rasteriser: no GPU
# or display needed).
if [[ ",$extras," == *",video,"* ]]; then apt_packages+=(libegl1 libegl-mesa0 libgl1-mesa-dri); fi

install_system() {
    command -v dpkg-query >/dev/null || die "dpkg-query not found: this script targets Debian 12"
    if [[ -r /etc/os-release ]]; then
        # shellcheck disable=SC1091
        . /etc/os-release
        [[ "${ID:-}" == debian && "${VERSION_ID:-}" == 12 ]] \
            || log "warning: written for Debian 12, this is ${PRETTY_NAME:-unknown}; trying anyway"
    fi
    local missing=() p
    for p in "${apt_packages[@]}"; do
        if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
            missing+=("$p")
        fi
    done
    if [[ ${#missing[@]} -eq 0 ]]; then
        log "system packages already installed: ${apt_packages[*]}"
        return
    fi
    local sudo=()
    if [[ $(id -u) -ne 0 ]]; then
        command -v sudo >/dev/null || die "need root (or sudo) to apt-get install: ${missing[*]}"
        sudo=(sudo)
    fi
    log "apt-get install ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    "${sudo[@]}" apt-get update -q
    "${sudo[@]}" apt-get install -y -q --no-install-recommends "${missing[@]}"
    if [[ $image -eq 1 ]]; then
        "${sudo[@]}" apt-get clean
        "${sudo[@]}" rm -rf /var/lib/apt/lists/*
    fi
    log "system packages done"
}

# --- Python package (pip) -----------------------------------------------------------------
install_python() {
    if [[ -z "$python_bin" ]]; then
        # An active virtualenv puts its python first on PATH, so this picks it.
        python_bin="$(command -v python3 || command -v python || true)"
    fi
    [[ -n "$python_bin" ]] || die "no python3 found (Python 3.11 is required)"
    "$python_bin" - <<'PY' || die "tsvec needs Python >= 3.11 (found $("$python_bin" -V 2>&1))"
import sys
sys.exit(0 if sys.version_info >= (3, 11) else 1)
PY
    "$python_bin" -m pip --version >/dev/null 2>&1 || die "'$python_bin -m pip' does not work"
    local where="system site-packages"
    if "$python_bin" -c 'import sys; sys.exit(0 if sys.prefix != sys.base_prefix else 1)'; then
        where="virtualenv $("$python_bin" -c 'import sys; print(sys.prefix)')"
    fi
    local pip_args=(install --disable-pip-version-check --progress-bar off)
    if [[ $image -eq 1 ]]; then pip_args+=(--no-cache-dir --root-user-action=ignore); fi
    local target="${REPO}[${extras}]"
    [[ -z "$extras" || "$extras" == none ]] && target="$REPO"
    if [[ $editable -eq 1 ]]; then pip_args+=(-e "$target"); else pip_args+=("$target"); fi
    log "$("$python_bin" -V 2>&1) ($where): pip ${pip_args[*]}"
    "$python_bin" -m pip "${pip_args[@]}"
    # Fail here, not in the first test, if the install is unusable (run from / so that the
    # installed copy is imported, not the checkout).
    (cd / && "$python_bin" -c 'import tsvec_core, app') \
        || die "tsvec installed but does not import"
    if [[ ",$extras," == *",ipopt,"* ]]; then
        (cd / && "$python_bin" -c 'import cyipopt') || die "cyipopt installed but does not import"
    fi
    if [[ ",$extras," == *",cluster,"* ]]; then
        (cd / && "$python_bin" -c 'import ray') || die "ray installed but does not import"
    fi
    if [[ ",$extras," == *",video,"* ]]; then
        (cd / && "$python_bin" -c 'import imageio_ffmpeg; imageio_ffmpeg.get_ffmpeg_exe()') \
            || die "imageio-ffmpeg installed but has no ffmpeg"
    fi
    log "python packages done"
}

if [[ $do_system -eq 1 ]]; then install_system; fi
if [[ $do_python -eq 1 ]]; then install_python; fi
log "done"
