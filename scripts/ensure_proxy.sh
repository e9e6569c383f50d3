#!/usr/bin/env bash
# Make sure the nginx binary exists for the test suite (tests/test_scaleout.py runs
# deploy/nginx.conf in front of two app replicas on loopback; bench/nginx_proxy.py starts it
# from a temp prefix). Idempotent: does nothing when nginx is there. Installs Debian's
# nginx-light otherwise (needs root, or sudo without a password). The package does not
# start a server here: tests run their own nginx on a free port.
set -euo pipefail

if command -v nginx >/dev/null 2>&1 || [ -x /usr/sbin/nginx ]; then
    exit 0
fi
echo "ensure_proxy: installing nginx (Debian package nginx-light) for the test suite" >&2
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo -n"
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq nginx-light >/dev/null || $SUDO apt-get install -y -qq nginx >/dev/null
# A package that started its own server on :80 (no policy-rc.d here): stop it again.
$SUDO service nginx stop >/dev/null 2>&1 || true
command -v nginx >/dev/null 2>&1 || [ -x /usr/sbin/nginx ] || {
    echo "ensure_proxy: nginx installed but not found" >&2
    exit 1
}
