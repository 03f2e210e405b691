# Sourced by the packaging scripts: puts cargo-deb (pinned) on PATH,
# installing it from crates.io into target/tools the first time (its build
# kept in target/tools/build), so a re-run starts at once and nothing
# outside the work tree changes.
CARGO_DEB_VERSION=3.8.0
tools="${PWD}/target/tools"
export PATH="${tools}/bin:${PATH}"
if [ "$(cargo deb --version 2>/dev/null || true)" != "cargo-deb ${CARGO_DEB_VERSION}" ]; then
  echo "== cargo install cargo-deb ${CARGO_DEB_VERSION} --root target/tools"
  cargo install cargo-deb --version "${CARGO_DEB_VERSION}" --locked \
    --root "${tools}" --target-dir "${tools}/build"
fi
echo "$(command -v cargo-deb): $(cargo deb --version)"
