#!/usr/bin/env bash
# Installs the system library libusb-1.0 when it is missing and we are root (Debian/Ubuntu).
set -u
if ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then exit 0; fi
if [ "$(id -u)" != 0 ]; then
  echo "setup: libusb-1.0 is missing; install it (e.g. 'sudo apt-get install libusb-1.0-0') for USB cutters and open3d" >&2
  exit 0
fi
if command -v apt-get >/dev/null 2>&1; then
  echo "setup: installing libusb-1.0 (apt-get)" >&2
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0; } >/dev/null 2>&1 \
    || { echo "setup: apt-get could not install libusb-1.0-0" >&2; exit 1; }
else
  echo "setup: libusb-1.0 is missing and apt-get is not available; install it with your package manager" >&2
fi
