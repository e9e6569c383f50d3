#!/usr/bin/env bash
# Make sure PostgreSQL server binaries exist for the test suite (tests/databases.py starts a
# throw-away server on loopback from them). Idempotent: does nothing when they are there.
# Installs Debian's postgresql package otherwise (needs root, or sudo without a password).
set -euo pipefail

if compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null; then
    exit 0
fi
if [ -n "${RGAME_TEST_POSTGRES_URL:-}" ]; then
    exit 0  # the tests use an existing server
fi
echo "ensure_postgres: installing postgresql (Debian package) for the test suite" >&2
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo -n"
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq postgresql >/dev/null
compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null || {
    echo "ensure_postgres: postgresql installed but no initdb found" >&2
    exit 1
}
