#!/usr/bin/env bash
# Builds socpilot's Debian package with cargo-deb and inspects it with
# dpkg-deb: control fields, file list and modes, conffiles, maintainer
# scripts, and the installed files against their sources; then runs the
# packaged binary from the unpacked tree. Fails on anything missing.
#
# Usage: packaging/test-deb.sh [--target TRIPLE] [--no-build] [--chroot]
#   --target   package a cross build (packaging/cross-build.sh builds it)
#   --no-build package the binary already in target/ (cargo deb --no-build)
#   --chroot   also install it in a throwaway Debian 12 root (mmdebstrap
#              minbase, cached as target/debroot/bookworm-minbase.tar):
#              dpkg -i, the user, its groups, the conffile, the state
#              directory, socpilot --version / config check / run as the
#              user socpilot, then remove (conffile kept) and purge (all
#              gone). Needs root; this machine's own system is not touched.
# Installs cargo-deb (pinned) from crates.io into target/tools when it is
# missing. Not part of .ci/run: a cold release build takes minutes.
set -euo pipefail
cd "$(dirname "$0")/.."

target=""
build_flag=()
chroot=0
while [ $# -gt 0 ]; do
  case "$1" in
    --target) target="$2"; shift 2 ;;
    --no-build) build_flag=(--no-build); shift ;;
    --chroot) chroot=1; shift ;;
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
. packaging/cargo-deb.sh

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
trap 'rm -rf --one-file-system "${work}"' EXIT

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
  echo "systemd-analyze security --offline --root: ${exposure:-not available}"
  check "packaged unit's exposure level ${exposure%% *} <= 2.0 (packaging/check-unit-security.sh)" \
    awk -v s="${exposure%% *}" 'BEGIN { exit !(s != "" && s <= 2.0) }' 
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

# --- optional: install, remove and purge in a throwaway Debian root ----------------
if [ "${chroot}" = 1 ] && [ -n "${target}" ] && [ "${want_arch}" != "$(dpkg --print-architecture)" ]; then
  echo "(--chroot: a ${want_arch} package does not install in this machine's root; skipped)"
elif [ "${chroot}" = 1 ]; then
  echo "== dpkg -i in a throwaway Debian root (chroot; this machine's system is not touched)"
  cache=target/debroot/bookworm-minbase.tar
  if [ ! -f "${cache}" ]; then
    command -v mmdebstrap >/dev/null 2>&1 || {
      apt-get update -qq
      DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends mmdebstrap
    }
    mkdir -p target/debroot
    # What the package depends on beyond minbase: a systemd-sysusers and
    # -tmpfiles, and deb-systemd-helper for the unit's state.
    mmdebstrap --variant=minbase --format=tar \
      --include=systemd-standalone-sysusers,systemd-standalone-tmpfiles,init-system-helpers \
      bookworm "${cache}.partial" http://deb.debian.org/debian
    mv "${cache}.partial" "${cache}"
  fi
  croot="${work}/root-chroot"
  mkdir "${croot}"
  tar -C "${croot}" -xf "${cache}"
  cp "${deb}" "${croot}/tmp/socpilot.deb"
  # Nothing is mounted into the root, so removing it cannot reach the host.
  in_root() { chroot "${croot}" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin "$@"; }
  as_socpilot() { chroot --userspec=socpilot:socpilot "${croot}" /usr/bin/env -i PATH=/usr/bin:/bin "$@"; }
  if in_root dpkg -i /tmp/socpilot.deb >"${work}/dpkg-i.log" 2>&1; then
    pass "dpkg -i socpilot.deb (its dependencies from the root: $(in_root dpkg-query -W -f='${Version}' systemd-standalone-sysusers) standalone sysusers)"
  else
    fail "dpkg -i socpilot.deb"
  fi
  sed 's/^/   | /' "${work}/dpkg-i.log"
  check "dpkg: install ok installed" \
    test "$(in_root dpkg-query -W -f='${Status}' socpilot)" = "install ok installed"
  check "conffile registered" \
    bash -c "chroot '${croot}' dpkg-query -W -f='\${Conffiles}' socpilot | grep -q '/etc/socpilot/socpilot.toml'"
  pw=$(in_root getent passwd socpilot || true)
  echo "   passwd: ${pw}"
  check "system user socpilot (uid < 1000), home /var/lib/socpilot, no login shell" \
    bash -c "[[ '${pw}' =~ ^socpilot:x:([0-9]+):[0-9]+:[^:]*:/var/lib/socpilot:/usr/sbin/nologin$ ]] && [ \${BASH_REMATCH[1]} -lt 1000 ]"
  groups=$(in_root id -nG socpilot || true)
  echo "   groups: ${groups}"
  check "socpilot is in i2c and dialout" \
    bash -c "tr ' ' '\n' <<<'${groups}' | grep -qx i2c && tr ' ' '\n' <<<'${groups}' | grep -qx dialout"
  check "unit installed, not enabled" \
    bash -c "test -f '${croot}/usr/lib/systemd/system/socpilot.service' && ! find '${croot}/etc/systemd' -name socpilot.service 2>/dev/null | grep -q ."
  # At boot systemd-tmpfiles-setup creates the state directory; do it here
  # (this machine's systemd-tmpfiles on the root: the chroot has no /proc).
  systemd-tmpfiles --root="${croot}" --create socpilot.conf
  # Owners by number: the names are the root's, not this machine's.
  ids="$(in_root id -u socpilot):$(in_root id -g socpilot)"
  check "tmpfiles.d: /var/lib/socpilot 700 socpilot:socpilot (${ids})" \
    test "$(stat -c '%a %u:%g' "${croot}/var/lib/socpilot" 2>/dev/null)" = "700 ${ids}"
  check "as socpilot: socpilot --version" as_socpilot /usr/bin/socpilot --version
  check "as socpilot: config check /etc/socpilot/socpilot.toml" \
    as_socpilot /usr/bin/socpilot config check /etc/socpilot/socpilot.toml
  # The service as its user on the simulated sensor (loopback, a port of
  # its own), saving its state where the unit's StateDirectory= points.
  printf '[sensor]\nsource = "sim"\n[mavlink]\nendpoints = ["udpin:127.0.0.1:0"]\n[persistence]\nsave_interval_s = 0.5\n' \
    >"${croot}/tmp/sim.toml"
  chmod 644 "${croot}/tmp/sim.toml"
  if timeout --preserve-status -s TERM 3 chroot --userspec=socpilot:socpilot "${croot}" \
    /usr/bin/env -i PATH=/usr/bin:/bin STATE_DIRECTORY=/var/lib/socpilot \
    /usr/bin/socpilot run --config /tmp/sim.toml >"${work}/run.log" 2>&1; then
    pass "as socpilot: socpilot run 3 s, SIGTERM, exit 0"
  else
    fail "as socpilot: socpilot run: $(tail -5 "${work}/run.log")"
  fi
  check "as socpilot: state saved in /var/lib/socpilot, owned by socpilot, mode 600" \
    test "$(stat -c '%a %u:%g' "${croot}/var/lib/socpilot/state.json" 2>/dev/null)" = "600 ${ids}"
  echo "# edited" >>"${croot}/etc/socpilot/socpilot.toml"
  # An upgrade (here: the same version again) keeps the user and the edits.
  if in_root dpkg -i /tmp/socpilot.deb </dev/null >"${work}/dpkg-i2.log" 2>&1; then
    pass "dpkg -i again (upgrade path: postinst configure with the old version)"
  else
    fail "dpkg -i again: $(cat "${work}/dpkg-i2.log")"
  fi
  check "upgrade keeps the edited conffile" grep -q '^# edited' "${croot}/etc/socpilot/socpilot.toml"
  check "upgrade keeps the user's ids (${ids})" \
    test "$(in_root id -u socpilot):$(in_root id -g socpilot)" = "${ids}"
  check "upgrade keeps the state" test -e "${croot}/var/lib/socpilot/state.json"
  in_root dpkg -r socpilot >"${work}/dpkg-r.log" 2>&1 || fail "dpkg -r: $(cat "${work}/dpkg-r.log")"
  check "remove keeps the edited conffile" grep -q '^# edited' "${croot}/etc/socpilot/socpilot.toml"
  check "remove takes the binary and the unit" \
    bash -c "test ! -e '${croot}/usr/bin/socpilot' && test ! -e '${croot}/usr/lib/systemd/system/socpilot.service'"
  check "remove keeps the state" test -e "${croot}/var/lib/socpilot/state.json"
  in_root dpkg --purge socpilot >"${work}/dpkg-purge.log" 2>&1 || fail "dpkg --purge: $(cat "${work}/dpkg-purge.log")"
  check "purge takes the conffile" test ! -e "${croot}/etc/socpilot/socpilot.toml"
  check "purge takes the state directory" test ! -e "${croot}/var/lib/socpilot"
  check "dpkg: not installed after purge" \
    bash -c "! chroot '${croot}' dpkg-query -W -f='\${Status}' socpilot 2>/dev/null | grep -q installed"
  rm -rf --one-file-system "${croot}"
fi

echo
if [ "${errors}" -gt 0 ]; then
  echo "test-deb: ${errors} check(s) failed"
  exit 1
fi
echo "test-deb: all checks passed (${deb})"
