#!/usr/bin/env sh
# Makes sure the system library open3d needs (libusb-1.0) is present: installs it through apt
# when missing and running as root, otherwise says exactly what to install.
set -eu
if ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then
    exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing libusb-1.0-0 (needed by open3d) with apt-get" >&2
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
    exit 0
fi
echo "open3d needs the system library libusb-1.0, which is missing." >&2
echo "Install it, then re-run:  sudo apt-get install libusb-1.0-0   (Fedora: sudo dnf install libusb1)" >&2
exit 1
