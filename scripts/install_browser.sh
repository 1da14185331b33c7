#!/usr/bin/env bash
# Debian's headless Chromium and its driver for the browser tests (tests/browser); nothing is downloaded by
# Selenium itself (the tests pass the driver's path). Needs root (CI and the dev machines run as root).
set -euo pipefail
if [ -x /usr/bin/chromium ] && { [ -x /usr/bin/chromedriver ] || [ -x /usr/lib/chromium/chromedriver ]; }; then
  exit 0
fi
if [ "$(id -u)" != 0 ] || ! command -v apt-get > /dev/null; then
  echo "install_browser.sh: need root and apt-get to install chromium + chromium-driver" >&2
  exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq chromium chromium-driver > /dev/null
