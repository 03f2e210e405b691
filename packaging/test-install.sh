#!/usr/bin/env bash
# `cargo install --path .` works and the installed `socpilot --version`
# names the git revision; from a copy of the sources without .git (what a
# tarball gives) it says "unknown", and SOCPILOT_GIT_REV overrides both.
#
# Builds in this tree's target/ (the release build packaging/test-deb.sh
# and cross-build.sh use, so a re-run is incremental) and installs into
# temporary roots. Not part of .ci/run: a cold release build takes minutes.
set -euo pipefail
cd "$(dirname "$0")/.."

export CARGO_TARGET_DIR="${PWD}/target"
work=$(mktemp -d)
trap 'rm -rf "${work}"' EXIT
errors=0
fail() { echo "FAIL: $*"; errors=$((errors + 1)); }
version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)

expect_version() { # expect_version BINARY EXPECTED
  local got
  got=$("$1" --version)
  if [ "${got}" = "$2" ]; then
    echo "ok:   $1 --version: ${got}"
  else
    fail "$1 --version: '${got}', want '$2'"
  fi
}

# 1. From this git checkout.
rev=$(git rev-parse --short HEAD)
if [ -n "$(git status --porcelain --untracked-files=no)" ]; then
  rev="${rev}-dirty"
fi
start=$(date +%s)
cargo install --locked --path . --root "${work}/git"
echo "cargo install --path . took $(( $(date +%s) - start )) s"
expect_version "${work}/git/bin/socpilot" "socpilot ${version} (git ${rev})"
"${work}/git/bin/socpilot" config check config/socpilot.toml && echo || fail "installed config check"

# 2. From the same sources without .git (tracked and new, unignored files).
mkdir "${work}/src"
git ls-files -z --cached --others --exclude-standard \
  | xargs -0 -I{} sh -c 'test -e "{}" && printf "%s\0" "{}"' \
  | tar --null -cf - -T - | tar -xf - -C "${work}/src"
start=$(date +%s)
(cd "${work}/src" && GIT_CEILING_DIRECTORIES="${work}" cargo install --locked --path . --root "${work}/tarball")
echo "cargo install from a copy without .git took $(( $(date +%s) - start )) s"
expect_version "${work}/tarball/bin/socpilot" "socpilot ${version} (git unknown)"

# 3. A distribution build that knows its revision.
(cd "${work}/src" && GIT_CEILING_DIRECTORIES="${work}" SOCPILOT_GIT_REV=0123abc \
  cargo install --locked --path . --root "${work}/override")
expect_version "${work}/override/bin/socpilot" "socpilot ${version} (git 0123abc)"

if [ "${errors}" -gt 0 ]; then
  echo "test-install: ${errors} check(s) failed"
  exit 1
fi
echo "test-install: all checks passed"
