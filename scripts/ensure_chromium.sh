#!/usr/bin/env bash
# Make sure a Chromium binary exists for the browser tests (tests/test_browser_*.py drive it
# through Playwright with executable_path=/usr/bin/chromium; Playwright's own browser
# download is never used). Idempotent: does nothing when the binary is there.
# Installs Debian's chromium package otherwise (needs root, or sudo without a password).
set -euo pipefail

CHROMIUM="${RGAME_CHROMIUM:-/usr/bin/chromium}"
if [ -x "$CHROMIUM" ]; then
    exit 0
fi
echo "ensure_chromium: installing chromium (Debian package) for the browser tests" >&2
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo -n"
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq chromium >/dev/null
[ -x "$CHROMIUM" ] || {
    echo "ensure_chromium: chromium installed but $CHROMIUM is missing" >&2
    exit 1
}
