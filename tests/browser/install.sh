#!/usr/bin/env bash
# Installs what the browser test needs on a fresh Debian bookworm machine (run as root):
# Chromium from Debian, Node.js (Debian's, when none is installed) and the npm packages pinned
# in package-lock.json. The test drives /usr/bin/chromium through playwright-core; it never
# downloads a browser of its own.
set -euo pipefail
cd "$(dirname "$0")"

APT=(apt-get -o DPkg::Lock::Timeout=600)
export DEBIAN_FRONTEND=noninteractive
updated=0
apt_install() {
  if [ "$updated" = 0 ]; then
    "${APT[@]}" update
    updated=1
  fi
  "${APT[@]}" install -y --no-install-recommends "$@"
}

if [ ! -x /usr/bin/chromium ]; then
  # fonts-dejavu-core: readable text in the screenshots on a bare system.
  apt_install chromium fonts-dejavu-core
fi

if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
  apt_install nodejs npm
fi
major="$(node -p 'process.versions.node.split(".")[0]')"
if [ "$major" -lt 18 ]; then
  echo "install.sh: Node.js $(node --version) is too old; the browser test needs 18 or later" >&2
  exit 1
fi

npm ci --no-audit --no-fund
/usr/bin/chromium --version || true
echo "install.sh: browser test dependencies installed (node $(node --version))"
