#!/usr/bin/env bash
# Debian packages some tests need (headless Chromium for the Meshcat page test).
# Skips quietly when they are already present; needs root (as on CI and dev machines).
set -euo pipefail
if command -v chromium >/dev/null 2>&1; then exit 0; fi
if [ "$(id -u)" != "0" ]; then echo "system_deps: not root, skipping chromium install" >&2; exit 0; fi
apt-get update -qq >/dev/null
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
