#!/usr/bin/env bash
# What the tests need beyond cargo: Chromium for tests/dashboard.rs (the page in a
# headless browser; with CI set, a missing chromium fails that test). Idempotent: does
# nothing when chromium is already on PATH. Debian's package, through apt-get.
set -euo pipefail

if command -v chromium > /dev/null 2>&1; then
  echo "install_test_deps: $(chromium --version 2> /dev/null || echo chromium) already there"
  exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq chromium > /dev/null
echo "install_test_deps: $(chromium --version 2> /dev/null || echo chromium) installed"
