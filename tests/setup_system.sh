#!/usr/bin/env bash
# System packages the tests need: Debian's docker-compose validates docker-compose.yml with no engine.
set -euo pipefail
if ! command -v docker-compose >/dev/null 2>&1; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq docker-compose) >/dev/null 2>&1 \
      || echo "setup: could not install docker-compose (apt-get failed); the compose test will fail until \`apt-get install docker-compose\` works" >&2
  else
    echo "setup: docker-compose is missing: \`sudo apt-get install docker-compose\` (the compose test fails without it)" >&2
  fi
fi
# Debian's Chromium for the web monitor's browser test (tests/monitors), driven by Playwright
# without a browser download of its own.
if [ ! -x /usr/bin/chromium ]; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null 2>&1 \
      || echo "setup: could not install chromium (apt-get failed); the web monitor's browser test will fail until \`apt-get install chromium\` works" >&2
  else
    echo "setup: chromium is missing: \`sudo apt-get install chromium\` (the web monitor's browser test fails without it)" >&2
  fi
fi
