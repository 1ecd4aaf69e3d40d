#!/usr/bin/env bash
# Installs the package built by `./dev package` into a clean Debian 12 (bookworm) root made by
# debootstrap, as a lab's fresh machine would get it (apt resolves the Depends from the Debian
# mirror), then checks that both programs answer and that a headless experiment runs on the
# simulated workstation installed in /etc/micromanip. Needs root, debootstrap and the mirror.
#   installer/test-install-clean.sh build/micromanip_0.1.0_amd64.deb [ROOT_DIR]
set -euo pipefail
deb=$(readlink -f "${1:?usage: $0 PACKAGE.deb [ROOT_DIR]}")
root=${2:-/tmp/micromanip-clean-bookworm}
mirror=${MIRROR:-http://deb.debian.org/debian}
say() { printf '[install-test] %s\n' "$*" >&2; }
if [ ! -x "$root/usr/bin/apt-get" ]; then
  say "debootstrap bookworm into $root"
  debootstrap --variant=minbase bookworm "$root" "$mirror" >&2
fi
cp "$deb" "$root/tmp/"
mount -t proc proc "$root/proc"
trap 'umount "$root/proc"' EXIT
chroot "$root" env DEBIAN_FRONTEND=noninteractive bash -euc "
  apt-get update -qq
  apt-get install -y -q --reinstall --no-install-recommends /tmp/$(basename "$deb") >/dev/null
  micromanip --version
  micromanip-cli --version
  rm -rf /tmp/servo-step
  micromanip-cli run servo-step --out /tmp/servo-step >/dev/null
  test -s /tmp/servo-step/result.json
  QT_QPA_PLATFORM=offscreen micromanip --screenshot /tmp/window.png --quit-after 1500 2>/dev/null
  test -s /tmp/window.png
"
say "installed in $root: both programs answer, servo-step ran, the window rendered ($root/tmp/window.png)"
