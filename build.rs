//! Build script: records the git revision the binary was built from, for
//! `socpilot --version` (a field report must say which build flew).
//!
//! Sets `SOCPILOT_GIT_REV` to, in order of preference:
//! 1. `$SOCPILOT_GIT_REV` from the environment (distribution builds from a
//!    tarball that know their revision);
//! 2. `git rev-parse --short HEAD`, with `-dirty` when tracked files differ
//!    from HEAD;
//! 3. the `sha1` in `.cargo_vcs_info.json`, which `cargo package` writes
//!    into a published crate;
//! 4. `unknown` (a source tree without git, e.g. an unpacked archive).

use std::path::{Path, PathBuf};
use std::process::Command;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=SOCPILOT_GIT_REV");
    let manifest_dir = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo"));

    let rev = std::env::var("SOCPILOT_GIT_REV")
        .ok()
        .filter(|r| !r.trim().is_empty())
        .map(|r| r.trim().to_string())
        .or_else(|| git_revision(&manifest_dir))
        .or_else(|| vcs_info_revision(&manifest_dir))
        .unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=SOCPILOT_GIT_REV={rev}");
}

/// Runs git in `dir`; its trimmed standard output when it succeeds.
fn git(dir: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(dir)
        .args(args)
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    Some(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// The short HEAD revision (plus `-dirty`), when `dir` is the top of a git
/// work tree. A crate unpacked inside some other repository (a vendored
/// copy) is not that repository's revision, hence the top-level check.
fn git_revision(dir: &Path) -> Option<String> {
    let top = PathBuf::from(git(dir, &["rev-parse", "--show-toplevel"])?);
    if top.canonicalize().ok()? != dir.canonicalize().ok()? {
        return None;
    }
    // Re-run when HEAD moves (checkout, commit) or the index changes
    // (staging alters the dirty flag). In a linked worktree HEAD lives in
    // the worktree's git dir, branch refs in the common one.
    for (flag, files) in [
        ("--git-dir", &["HEAD", "index"][..]),
        ("--git-common-dir", &["refs/heads", "packed-refs"][..]),
    ] {
        if let Some(d) = git(dir, &["rev-parse", flag]) {
            let d = dir.join(d);
            for f in files {
                let p = d.join(f);
                if p.exists() {
                    println!("cargo:rerun-if-changed={}", p.display());
                }
            }
        }
    }
    // Edited sources change the dirty flag without touching git's files
    // (edits elsewhere, tests or docs, do not change the binary).
    for src in ["src", "config", "Cargo.toml", "Cargo.lock"] {
        println!("cargo:rerun-if-changed={src}");
    }
    let rev = git(dir, &["rev-parse", "--short", "HEAD"])?;
    if rev.is_empty() {
        return None;
    }
    let dirty =
        git(dir, &["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    Some(if dirty { format!("{rev}-dirty") } else { rev })
}

/// The revision `cargo package` recorded in `.cargo_vcs_info.json`.
fn vcs_info_revision(dir: &Path) -> Option<String> {
    let path = dir.join(".cargo_vcs_info.json");
    // Only an existing file: cargo re-runs the script on every build for a
    // missing one.
    if !path.exists() {
        return None;
    }
    println!("cargo:rerun-if-changed={}", path.display());
    let text = std::fs::read_to_string(path).ok()?;
    // {"git": {"sha1": "<40 hex digits>", "dirty": true}, ...}: no JSON
    // parser needed for one hex string.
    let after = &text[text.find("\"sha1\"")? + 6..];
    let start = after.find('"')? + 1;
    let sha: String = after[start..]
        .chars()
        .take_while(char::is_ascii_hexdigit)
        .collect();
    if sha.len() < 7 {
        return None;
    }
    let dirty = text.contains("\"dirty\": true") || text.contains("\"dirty\":true");
    let short = &sha[..10.min(sha.len())];
    Some(if dirty {
        format!("{short}-dirty")
    } else {
        short.to_string()
    })
}
