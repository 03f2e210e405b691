//! `socpilot --version`: the crate version and the git revision the binary
//! was built from (build.rs), so a field report names its build.

use std::path::Path;
use std::process::Command;

fn version_line(flag: &str) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_socpilot"))
        .arg(flag)
        .output()
        .expect("run socpilot");
    assert!(out.status.success(), "{flag}: {out:?}");
    assert!(out.stderr.is_empty(), "{flag}: {out:?}");
    String::from_utf8(out.stdout).expect("UTF-8")
}

/// The revision inside `socpilot X.Y.Z (git REV)`.
fn revision(line: &str) -> &str {
    let prefix = concat!("socpilot ", env!("CARGO_PKG_VERSION"), " (git ");
    let rest = line
        .strip_prefix(prefix)
        .unwrap_or_else(|| panic!("{line:?} does not start with {prefix:?}"));
    rest.strip_suffix(")\n")
        .unwrap_or_else(|| panic!("{line:?} does not end with \")\\n\""))
}

/// `git -C <crate> ARGS` output, when git and a repository are there.
fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

#[test]
fn version_names_crate_version_and_revision() {
    let line = version_line("--version");
    assert_eq!(line, version_line("-V"));
    let rev = revision(&line);
    let hex = rev.strip_suffix("-dirty").unwrap_or(rev);
    if std::env::var_os("SOCPILOT_GIT_REV").is_some() {
        return; // an explicit override, checked by the packaging scripts
    }
    let top = git(&["rev-parse", "--show-toplevel"]);
    let in_checkout = top.is_some_and(|t| {
        Path::new(&t).canonicalize().ok()
            == Path::new(env!("CARGO_MANIFEST_DIR")).canonicalize().ok()
    });
    if !in_checkout {
        assert_eq!(rev, "unknown", "no git checkout: {line:?}");
        return;
    }
    let head = git(&["rev-parse", "HEAD"]).expect("HEAD of the checkout");
    assert!(
        hex.len() >= 7 && hex.chars().all(|c| c.is_ascii_hexdigit()),
        "{line:?}"
    );
    assert!(
        head.starts_with(hex),
        "binary built from {hex}, checkout at {head}"
    );
}
