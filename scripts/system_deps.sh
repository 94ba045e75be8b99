#!/usr/bin/env bash
# Debian packages some tests need (headless Chromium for the three browser tests of the Meshcat page).
# Quiet when they are already present; installs them as root (as on CI), says in one line what to run otherwise.
set -euo pipefail
for c in "${CHROMIUM:-}" chromium chromium-browser google-chrome google-chrome-stable; do  # as viz.screenshot looks
  if [ -n "$c" ] && command -v "$c" >/dev/null 2>&1; then exit 0; fi
done
if [ "$(id -u)" != "0" ]; then
  echo "system_deps: no Chromium and not root: run 'sudo bash scripts/system_deps.sh', or the 3 browser tests skip" >&2
  exit 0
fi
echo "system_deps: installing Debian's chromium (for the browser tests)"
apt-get update -qq >/dev/null
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
