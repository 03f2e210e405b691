#!/usr/bin/env bash
# Builds socpilot's Debian package with cargo-deb and inspects it with
# dpkg-deb: control fields, file list and modes, conffiles, maintainer
# scripts, and the installed files against their sources; then runs the
# packaged binary from the unpacked tree. Fails on anything missing.
#
# Usage: packaging/test-deb.sh [--target TRIPLE] [--no-build] [--install]
#   --target   package a cross build (packaging/cross-build.sh builds it)
#   --no-build package the binary already in target/ (cargo deb --no-build)
#   --install  also dpkg -i the package on THIS machine (root), check the
#              user, groups, state directory and conffile, then remove and
#              purge it and delete the user and groups it created
# Installs cargo-deb (pinned) from crates.io when it is missing. Not part of
# .ci/run: a cold release build takes minutes.
set -euo pipefail
cd "$(dirname "$0")/.."

CARGO_DEB_VERSION=3.8.0
target=""
build_flag=()
install=0
while [ $# -gt 0 ]; do
  case "$1" in
    --target) target="$2"; shift 2 ;;
    --no-build) build_flag=(--no-build); shift ;;
    --install) install=1; shift ;;
    *) echo "unknown argument: $1" >&2; exit 2 ;;
  esac
done

errors=0
fail() { echo "FAIL: $*"; errors=$((errors + 1)); }
pass() { echo "ok:   $*"; }
check() { # check DESCRIPTION COMMAND...
  local what="$1"; shift
  if "$@" >/dev/null 2>&1; then pass "$what"; else fail "$what"; fi
}

# --- cargo-deb ---------------------------------------------------------------
# Installed once into target/tools (its build kept in target/tools/build), so
# a re-run starts at once and nothing outside the work tree changes.
tools="${PWD}/target/tools"
export PATH="${tools}/bin:${PATH}"
if [ "$(cargo deb --version 2>/dev/null || true)" != "cargo-deb ${CARGO_DEB_VERSION}" ]; then
  echo "== cargo install cargo-deb ${CARGO_DEB_VERSION} --root target/tools"
  cargo install cargo-deb --version "${CARGO_DEB_VERSION}" --locked \
    --root "${tools}" --target-dir "${tools}/build"
fi
echo "$(command -v cargo-deb): $(cargo deb --version)"

# --- build -------------------------------------------------------------------
out=target/debian
rm -rf "${out}"
mkdir -p "${out}"
args=(--locked -o "${out}/" "${build_flag[@]}")
[ -n "${target}" ] && args+=(--target "${target}")
echo "== cargo deb ${args[*]}"
start=$(date +%s)
cargo deb "${args[@]}"
echo "cargo deb took $(( $(date +%s) - start )) s"
deb=$(ls "${out}"/socpilot_*.deb)
echo "package: ${deb} ($(stat -c %s "${deb}") bytes)"

work=$(mktemp -d)
trap 'rm -rf "${work}"' EXIT

# --- control fields ----------------------------------------------------------
echo "== dpkg-deb -I"
dpkg-deb -I "${deb}" | tee "${work}/info"
field() { dpkg-deb -f "${deb}" "$1"; }
version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)
check "Package: socpilot" test "$(field Package)" = socpilot
check "Version: ${version}-1" test "$(field Version)" = "${version}-1"
if [ -n "${target}" ]; then
  case "${target}" in
    aarch64-*) want_arch=arm64 ;;
    armv7-*) want_arch=armhf ;;
    x86_64-*) want_arch=amd64 ;;
    *) want_arch="" ;;
  esac
else
  want_arch=$(dpkg --print-architecture)
fi
check "Architecture: ${want_arch}" test "$(field Architecture)" = "${want_arch}"
check "Depends names libc6" grep -q 'libc6' <<<"$(field Depends)"
check "Depends names systemd-sysusers' provider" \
  grep -qF 'systemd | systemd-standalone-sysusers' <<<"$(field Depends)"
check "Maintainer set" test -n "$(field Maintainer)"
check "Description set" test -n "$(field Description)"

# --- file list ---------------------------------------------------------------
echo "== dpkg-deb -c"
dpkg-deb -c "${deb}" | tee "${work}/list"
# path mode: every file the package must ship, with its permissions.
while read -r path mode; do
  line=$(awk -v p="./${path}" '$6 == p' "${work}/list")
  if [ -z "${line}" ]; then
    fail "ships /${path}"
  elif [ "$(awk '{print $1}' <<<"${line}")" != "${mode}" ] || ! grep -Eqx 'root/root|0/0' <<<"$(awk '{print $2}' <<<"${line}")"; then
    fail "/${path} is ${line%% *} $(awk '{print $2}' <<<"${line}"), want ${mode} root/root"
  else
    pass "ships /${path} ${mode}"
  fi
done <<EOF
usr/bin/socpilot -rwxr-xr-x
etc/socpilot/socpilot.toml -rw-r--r--
usr/lib/systemd/system/socpilot.service -rw-r--r--
usr/lib/sysusers.d/socpilot.conf -rw-r--r--
usr/lib/tmpfiles.d/socpilot.conf -rw-r--r--
usr/lib/udev/rules.d/60-socpilot-i2c.rules -rw-r--r--
usr/lib/modules-load.d/socpilot.conf -rw-r--r--
usr/share/socpilot/ardupilot/socpilot_battery.lua -rw-r--r--
usr/share/doc/socpilot/README.md -rw-r--r--
usr/share/doc/socpilot/ardupilot.md -rw-r--r--
usr/share/doc/socpilot/px4.md -rw-r--r--
usr/share/doc/socpilot/copyright -rw-r--r--
EOF
for profile in config/batteries/*.toml; do
  name=$(basename "${profile}")
  check "ships /usr/share/socpilot/batteries/${name}" \
    grep -q " ./usr/share/socpilot/batteries/${name}\$" "${work}/list"
done
check "nothing under /var (the state directory comes from tmpfiles.d)" \
  bash -c "! awk '{print \$6}' '${work}/list' | grep -q '^./var/.'"

# --- control archive: conffiles and maintainer scripts -------------------------
echo "== control archive"
dpkg-deb -e "${deb}" "${work}/control"
ls -l "${work}/control"
check "conffiles is exactly /etc/socpilot/socpilot.toml" \
  test "$(cat "${work}/control/conffiles")" = "/etc/socpilot/socpilot.toml"
for script in postinst postrm prerm; do
  if [ -f "${work}/control/${script}" ]; then
    check "${script} is executable" test -x "${work}/control/${script}"
    check "${script} parses (sh -n)" sh -n "${work}/control/${script}"
    check "${script} has no #DEBHELPER# left" bash -c "! grep -q '#DEBHELPER#' '${work}/control/${script}'"
  fi
done
check "postinst exists" test -f "${work}/control/postinst"
check "postrm exists" test -f "${work}/control/postrm"
post="${work}/control/postinst"
check "postinst creates the user (systemd-sysusers socpilot.conf)" grep -q 'systemd-sysusers.*socpilot.conf' "${post}"
check "postinst creates the state dir (systemd-tmpfiles --create socpilot.conf)" \
  grep -q 'systemd-tmpfiles --create.*socpilot.conf' "${post}"
check "postinst registers the unit (deb-systemd-helper update-state)" \
  grep -q 'deb-systemd-helper update-state socpilot.service' "${post}"
check "postinst does not enable the unit on a fresh install" \
  bash -c "! grep -q 'deb-systemd-helper enable socpilot.service' '${post}' || grep -q 'was-enabled socpilot.service' '${post}'"
check "postinst does not start the unit" \
  bash -c "! grep -Eq 'deb-systemd-invoke (start|restart) socpilot' '${post}'"
check "postinst loads i2c-dev and applies the udev rule" \
  bash -c "grep -q 'modprobe i2c-dev' '${post}' && grep -q 'udevadm trigger --subsystem-match=i2c-dev' '${post}'"
check "postrm purges the state directory" grep -q 'rm -rf /var/lib/socpilot' "${work}/control/postrm"
check "postrm purges the unit's state (deb-systemd-helper purge)" \
  grep -q 'deb-systemd-helper purge socpilot.service' "${work}/control/postrm"
echo "-- postinst:"; cat "${post}"

# --- data: the installed files against their sources -----------------------------
echo "== dpkg-deb -x"
root="${work}/root"
dpkg-deb -x "${deb}" "${root}"
same() { check "/$2 is $1" cmp -s "$1" "${root}/$2"; }
same config/socpilot.toml etc/socpilot/socpilot.toml
same systemd/socpilot.service usr/lib/systemd/system/socpilot.service
same systemd/socpilot.sysusers usr/lib/sysusers.d/socpilot.conf
same systemd/socpilot.tmpfile usr/lib/tmpfiles.d/socpilot.conf
same packaging/udev/60-socpilot-i2c.rules usr/lib/udev/rules.d/60-socpilot-i2c.rules
same config/ardupilot/socpilot_battery.lua usr/share/socpilot/ardupilot/socpilot_battery.lua
for profile in config/batteries/*.toml; do
  same "${profile}" "usr/share/socpilot/batteries/$(basename "${profile}")"
done

unit="${root}/usr/lib/systemd/system/socpilot.service"
check "unit runs as User=socpilot" grep -qx 'User=socpilot' "${unit}"
check "unit has no DynamicUser" bash -c "! grep -q '^DynamicUser' '${unit}'"
check "unit joins i2c and dialout" grep -qx 'SupplementaryGroups=i2c dialout' "${unit}"
check "unit keeps its state in StateDirectory=socpilot" grep -qx 'StateDirectory=socpilot' "${unit}"
check "unit is hardened (ProtectSystem=strict, NoNewPrivileges, empty capability set)" \
  bash -c "grep -qx 'ProtectSystem=strict' '${unit}' && grep -qx 'NoNewPrivileges=yes' '${unit}' && grep -qx 'CapabilityBoundingSet=' '${unit}'"
for exe in $(sed -n 's/^Exec[A-Za-z]*=\([^ ]*\).*/\1/p' "${unit}" | sort -u); do
  check "unit's ${exe} is in the package" test -x "${root}${exe}"
done
sysusers="${root}/usr/lib/sysusers.d/socpilot.conf"
check "sysusers: user socpilot, home /var/lib/socpilot" grep -Eq '^u socpilot .*/var/lib/socpilot' "${sysusers}"
check "sysusers: socpilot in i2c and dialout" \
  bash -c "grep -qx 'm socpilot i2c' '${sysusers}' && grep -qx 'm socpilot dialout' '${sysusers}'"
check "tmpfiles: /var/lib/socpilot 0700 socpilot" \
  grep -Eq '^d /var/lib/socpilot 0700 socpilot socpilot' "${root}/usr/lib/tmpfiles.d/socpilot.conf"
check "udev: /dev/i2c-* to group i2c, 0660" \
  grep -q 'GROUP="i2c", MODE="0660"' "${root}/usr/lib/udev/rules.d/60-socpilot-i2c.rules"

# systemd's own checks of the packaged unit, on the unpacked tree.
if command -v systemd-analyze >/dev/null 2>&1; then
  echo "== systemd-analyze verify --root"
  # The root needs the users and groups the unit names.
  mkdir -p "${root}/etc"
  printf 'root:x:0:0::/root:/bin/sh\nsocpilot:x:999:999::/var/lib/socpilot:/usr/sbin/nologin\n' >"${root}/etc/passwd"
  printf 'root:x:0:\ndialout:x:20:socpilot\ni2c:x:998:socpilot\nsocpilot:x:999:\n' >"${root}/etc/group"
  # ...and the targets it orders itself against (the host's).
  cp -an /usr/lib/systemd/system/*.target "${root}/usr/lib/systemd/system/"
  if verify=$(systemd-analyze verify --root="${root}" socpilot.service 2>&1) && [ -z "${verify}" ]; then
    pass "systemd-analyze verify: no complaints"
  else
    fail "systemd-analyze verify: ${verify}"
  fi
  exposure=$(systemd-analyze security --offline=yes --root="${root}" socpilot.service 2>/dev/null \
    | sed -n 's/.*Overall exposure level for socpilot.service: \(.*\)/\1/p' | sed 's/\x1b\[[0-9;]*m//g')
  echo "systemd-analyze security --offline: ${exposure:-not available}"
fi

# --- the packaged binary -------------------------------------------------------------
bin="${root}/usr/bin/socpilot"
runner=()
case "${target}" in
  aarch64-*) runner=(env QEMU_LD_PREFIX=/usr/aarch64-linux-gnu qemu-aarch64-static) ;;
  armv7-*) runner=(env QEMU_LD_PREFIX=/usr/arm-linux-gnueabihf qemu-arm-static) ;;
esac
if out_version=$("${runner[@]}" "${bin}" --version 2>&1); then
  echo "packaged: ${out_version}"
  check "packaged --version names ${version} and a revision" \
    grep -Eq "^socpilot ${version} \(git [0-9a-f]{7,}(-dirty)?\)$" <<<"${out_version}"
else
  fail "packaged binary runs: ${out_version}"
fi
check "packaged config check on /etc/socpilot/socpilot.toml" \
  "${runner[@]}" "${bin}" config check "${root}/etc/socpilot/socpilot.toml"

# --- optional: install, remove and purge on this machine --------------------------
if [ "${install}" = 1 ]; then
  echo "== dpkg -i (this machine)"
  if dpkg -s socpilot >/dev/null 2>&1; then
    fail "socpilot is already installed here; not touching it"
  else
    had_user=0; had_i2c=0
    getent passwd socpilot >/dev/null && had_user=1
    getent group i2c >/dev/null && had_i2c=1
    if dpkg -i "${deb}"; then
      pass "dpkg -i"
      check "installed socpilot --version" /usr/bin/socpilot --version
      check "installed config check" /usr/bin/socpilot config check /etc/socpilot/socpilot.toml
      check "user socpilot exists, no login shell" \
        bash -c "getent passwd socpilot | grep -q ':/var/lib/socpilot:/usr/sbin/nologin$'"
      check "socpilot is in i2c and dialout" \
        bash -c "id -nG socpilot | tr ' ' '\n' | grep -qx i2c && id -nG socpilot | tr ' ' '\n' | grep -qx dialout"
      check "conffile registered" \
        bash -c "dpkg-query -W -f='\${Conffiles}' socpilot | grep -q '/etc/socpilot/socpilot.toml'"
      if [ -d /run/systemd/system ]; then
        check "state directory /var/lib/socpilot 0700 socpilot" \
          test "$(stat -c '%a %U' /var/lib/socpilot 2>/dev/null)" = "700 socpilot"
      else
        echo "(no systemd running here: tmpfiles.d and the unit are not exercised)"
      fi
      echo "# edited" >>/etc/socpilot/socpilot.toml
      dpkg -r socpilot
      check "remove keeps the edited conffile" grep -q '^# edited' /etc/socpilot/socpilot.toml
      check "remove takes the binary" test ! -e /usr/bin/socpilot
      # What a run leaves (created here when no systemd made the directory).
      mkdir -p /var/lib/socpilot && echo '{}' >/var/lib/socpilot/state.json
      dpkg --purge socpilot
      check "purge takes the conffile" test ! -e /etc/socpilot/socpilot.toml
      check "purge takes the state directory" test ! -e /var/lib/socpilot
    else
      fail "dpkg -i ${deb}"
      dpkg --purge socpilot >/dev/null 2>&1 || true
    fi
    # Leave the machine as it was.
    [ "${had_user}" = 0 ] && getent passwd socpilot >/dev/null && userdel socpilot
    getent group socpilot >/dev/null && [ "${had_user}" = 0 ] && groupdel socpilot
    [ "${had_i2c}" = 0 ] && getent group i2c >/dev/null && groupdel i2c
    true
  fi
fi

echo
if [ "${errors}" -gt 0 ]; then
  echo "test-deb: ${errors} check(s) failed"
  exit 1
fi
echo "test-deb: all checks passed (${deb})"
