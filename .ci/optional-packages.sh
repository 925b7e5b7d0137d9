#!/usr/bin/env bash
# Optional system packages for the render and browser tests (make test-render):
# software OpenGL for MuJoCo's renderer (libosmesa6), headless Chromium for the viewer
# page, and the page's scripts from npm. Every step is best effort: without them those
# tests skip with a reason, so a failed install only warns and this always exits 0.
missing=""
dpkg -s libosmesa6 >/dev/null 2>&1 || missing="$missing libosmesa6"
command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 \
  || missing="$missing chromium"
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "optional-packages: apt-get install$missing"
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
        apt-get install -y -qq --no-install-recommends $missing; } >/dev/null 2>&1 \
      || echo "optional-packages: warning: apt-get install$missing failed; those tests skip"
  else
    echo "optional-packages: warning: missing$missing (install them as root); those tests skip"
  fi
fi
if command -v npm >/dev/null 2>&1; then
  make viewer-assets >/dev/null 2>&1 \
    || echo "optional-packages: warning: make viewer-assets failed; the browser test skips"
else
  echo "optional-packages: warning: no npm; the browser test skips"
fi
exit 0
