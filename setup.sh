#!/usr/bin/env bash
# Set up handtrack on a fresh Debian/Ubuntu machine: OpenNI2 from apt (when
# missing), a virtualenv in .venv with handtrack and its test tools, and
# Chromium for the browser tests. Safe to run again; it only adds what is missing.
set -euo pipefail
cd "$(dirname "$0")"

SUDO=""
if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi

need_apt=()
dpkg -s libopenni2-0 >/dev/null 2>&1 || need_apt+=(libopenni2-0)
python3 -c 'import ensurepip, venv' >/dev/null 2>&1 || need_apt+=(python3-venv)
if [[ ${HANDTRACK_NO_BROWSER:-0} != 1 ]]; then
  command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
fi
if (( ${#need_apt[@]} )); then
  echo "setup: installing ${need_apt[*]} with apt-get" >&2
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
fi

if [[ ! -x .venv/bin/python ]]; then
  echo "setup: creating the virtualenv .venv" >&2
  python3 -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check -e '.[test]'
echo "setup: done (.venv/bin/handtrack --help lists the commands)" >&2
