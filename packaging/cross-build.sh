#!/usr/bin/env bash
# Cross builds for the SBCs people fly: 64-bit ARM (Raspberry Pi 3/4/5,
# Jetson, RK3588...) and 32-bit ARMv7 hard-float (Pi 2, older images).
# Installs Debian's cross linkers and qemu-user-static, adds the Rust
# targets, builds release binaries, runs each under qemu-user for
# `socpilot --version`, `socpilot config check config/socpilot.toml`,
# `socpilot profiles` and the simulated bench run (its figures must equal
# the native build's), and packages each as a .deb
# (packaging/test-deb.sh --target T --no-build inspects it).
#
# The linkers are chosen here through CARGO_TARGET_<TRIPLE>_LINKER, so
# normal builds are untouched. Needs root for apt-get. Not part of .ci/run
# (two cold release builds take many minutes).
#
# Usage: packaging/cross-build.sh [TRIPLE...]   (default: both)
set -euo pipefail
cd "$(dirname "$0")/.."

targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(aarch64-unknown-linux-gnu armv7-unknown-linux-gnueabihf)

# triple -> Debian cross gcc, qemu-user binary, sysroot for the dynamic loader
gcc_of() { case "$1" in aarch64-unknown-linux-gnu) echo aarch64-linux-gnu-gcc ;; armv7-unknown-linux-gnueabihf) echo arm-linux-gnueabihf-gcc ;; *) return 1 ;; esac; }
qemu_of() { case "$1" in aarch64-*) echo qemu-aarch64-static ;; armv7-*) echo qemu-arm-static ;; esac; }
sysroot_of() { case "$1" in aarch64-*) echo /usr/aarch64-linux-gnu ;; armv7-*) echo /usr/arm-linux-gnueabihf ;; esac; }
machine_of() { case "$1" in aarch64-*) echo AArch64 ;; armv7-*) echo ARM ;; esac; }

# same_figures A B: the two JSON-lines files hold the same keys and strings
# and numbers equal to a relative 1e-12; prints the largest difference.
same_figures() {
  paste -d '\n' "$1" "$2" | awk -F'[,:{}]' '
    NR % 2 == 1 { n = split($0, a, /[,:{}]/); next }
    {
      m = split($0, b, /[,:{}]/)
      if (m != n) { bad = 1; exit }
      for (i = 1; i <= n; i++) {
        if (a[i] == b[i]) continue
        if (a[i] !~ /^-?[0-9.eE+-]+$/ || b[i] !~ /^-?[0-9.eE+-]+$/) { bad = 1; exit }
        d = a[i] - b[i]; if (d < 0) d = -d
        s = (a[i] < 0 ? -a[i] : a[i]); if (s == 0) s = 1e-300
        if (d / s > worst) worst = d / s
      }
    }
    END { if (bad || worst > 1e-12 || NR == 0) exit 1; printf "%.1e", worst }'
}
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }

# --- tools -------------------------------------------------------------------
t0=$(now)
packages=(qemu-user-static)
for t in "${targets[@]}"; do
  gcc=$(gcc_of "$t") || { echo "unsupported target: $t" >&2; exit 2; }
  packages+=("${gcc%-gcc}" )
done
# Debian package names: gcc-aarch64-linux-gnu, gcc-arm-linux-gnueabihf.
apt_pkgs=()
for p in "${packages[@]}"; do
  case "$p" in
    qemu-user-static) apt_pkgs+=(qemu-user-static) ;;
    *) apt_pkgs+=("gcc-$p") ;;
  esac
done
missing=()
for p in "${apt_pkgs[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "== apt-get install ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y --no-install-recommends "${missing[@]}"
fi
for t in "${targets[@]}"; do
  if ! rustup target list --installed | grep -qx "$t"; then
    echo "== rustup target add $t"
    rustup target add "$t"
  fi
done
. packaging/cargo-deb.sh
echo "tools ready in $(since "$t0") s"

# --- build and run -----------------------------------------------------------
crate_version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)
# The paper's thrust-stand scenario in rc mode (kb-scaled throttle): a whole discharge,
# a real computation to compare across builds.
bench=(sim --scenario bench --battery zippy-5000-4s --mode rc --json)
cargo run --quiet --locked --release -- "${bench[@]}" \
  | sed -E 's/,"wall_s":[^,}]*//' >target/native-bench.json
summary=()
for t in "${targets[@]}"; do
  gcc=$(gcc_of "$t")
  upper=$(tr 'a-z-' 'A-Z_' <<<"$t")
  export "CARGO_TARGET_${upper}_LINKER=${gcc}"
  # For any dependency that compiles C through the cc crate.
  export "CC_${t//-/_}=${gcc}"

  echo "== cargo build --release --locked --target $t (linker ${gcc})"
  tb=$(now)
  cargo build --release --locked --target "$t"
  build_s=$(since "$tb")
  bin="target/$t/release/socpilot"
  echo "built ${bin} in ${build_s} s ($(stat -c %s "$bin") bytes)"
  readelf -h "$bin" | grep -q "Machine:.*$(machine_of "$t")" \
    || { echo "FAIL: ${bin} is not an $(machine_of "$t") ELF" >&2; exit 1; }
  command -v file >/dev/null && file -b "$bin"

  run=(env "QEMU_LD_PREFIX=$(sysroot_of "$t")" "$(qemu_of "$t")" "$bin")
  tr0=$(now)
  version=$("${run[@]}" --version)
  echo "qemu: ${version}"
  # The revision is the tree's at build time (a commit meanwhile moves it).
  if ! grep -Eqx "socpilot ${crate_version//./\\.} \(git [0-9a-f]{7,}(-dirty)?\)" <<<"$version"; then
    echo "FAIL: $t reports '${version}', want 'socpilot ${crate_version} (git REV)'" >&2
    exit 1
  fi
  "${run[@]}" config check config/socpilot.toml && echo
  "${run[@]}" profiles >/dev/null
  # A real computation under emulation: the paper's thrust-stand scenario,
  # whose figures (full precision, wall-clock time left out) must match the
  # native build's.
  "${run[@]}" "${bench[@]}" \
    | sed -E 's/,"wall_s":[^,}]*//' >"target/$t/bench.json"
  if cmp -s "target/$t/bench.json" target/native-bench.json; then
    echo "bench figures bit-identical to the native build's"
  elif worst=$(same_figures target/native-bench.json "target/$t/bench.json"); then
    # Another libm (32-bit ARM glibc) may round the last bit differently.
    echo "bench figures equal to the native build's within 1e-12 (largest relative difference ${worst})"
  else
    echo "FAIL: $t's bench figures differ from the native build's:" >&2
    diff target/native-bench.json "target/$t/bench.json" | head -20 >&2
    exit 1
  fi
  run_s=$(since "$tr0")
  echo "ran under $(qemu_of "$t") in ${run_s} s"

  echo "== cargo deb --no-build --target $t"
  cargo deb --locked --no-build --target "$t" -o "target/$t/debian/" >/dev/null
  deb=$(ls "target/$t/debian/"socpilot_*.deb)
  echo "package: ${deb} (Architecture: $(dpkg-deb -f "$deb" Architecture), Depends: $(dpkg-deb -f "$deb" Depends))"
  summary+=("$t: build ${build_s} s, qemu checks ${run_s} s, $(stat -c %s "$bin") bytes, ${deb}")
done

echo
echo "cross-build: all targets built and ran under qemu (total $(since "$t0") s)"
printf '  %s\n' "${summary[@]}"
