//! The daemon never needs root. Run as root (as CI is), the real binary is
//! started as `nobody` (setpriv, no groups, no capabilities) with only
//! what it needs, each owned by or private to that user: its config (0600),
//! its signing key (0600), its state directory (0700), a serial endpoint
//! on a pseudo-terminal owned by it, and a UDP endpoint to the test. It
//! must send BATTERY_STATUS over UDP and HEARTBEATs down the serial line,
//! write its state and signing timestamps as that user, hold no other
//! files open, and, with a state directory it cannot write, refuse to
//! start with a clear message (exit 73), not a panic. Not run as root, it
//! runs the binary as the current, unprivileged user and says so.

use std::io::Read;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;

use crate::support;

const NOBODY: u32 = 65534;

/// Who the daemon runs as.
struct User {
    uid: u32,
    gid: u32,
    /// Whether the test is root and switches to `uid`.
    switch: bool,
}

fn user() -> User {
    // SAFETY: getters without arguments or side effects.
    let (euid, egid) = unsafe { (libc::geteuid(), libc::getegid()) };
    if euid == 0 {
        User {
            uid: NOBODY,
            gid: NOBODY,
            switch: true,
        }
    } else {
        eprintln!(
            "not root: running the daemon as the current unprivileged user (uid {euid}) instead of nobody"
        );
        User {
            uid: euid,
            gid: egid,
            switch: false,
        }
    }
}

fn chown(path: &Path, u: &User) {
    std::os::unix::fs::chown(path, Some(u.uid), Some(u.gid)).unwrap();
}

fn chmod(path: &Path, mode: u32) {
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
}

/// Whether every directory above `path` lets others through and the file
/// is executable by others: what `nobody` needs to run it.
fn others_can_execute(path: &Path) -> bool {
    let Ok(meta) = std::fs::metadata(path) else {
        return false;
    };
    meta.mode() & 0o001 != 0
        && path
            .ancestors()
            .skip(1)
            .all(|d| std::fs::metadata(d).is_ok_and(|m| m.mode() & 0o001 != 0))
}

/// The daemon's binary where `u` can execute it: in place when it can,
/// else a copy in `dir` (a `target/` under a private home, say).
fn binary_for(u: &User, dir: &Path) -> PathBuf {
    let built = PathBuf::from(env!("CARGO_BIN_EXE_socpilot"));
    if !u.switch || others_can_execute(&built) {
        return built;
    }
    let copy = dir.join("socpilot");
    std::fs::copy(&built, &copy).unwrap();
    chmod(&copy, 0o755);
    copy
}

/// A test directory `u` can reach: /tmp/…, mode 0755, owned by the test.
fn world_dir() -> tempfile::TempDir {
    let dir = tempfile::Builder::new()
        .prefix("socpilot-unprivileged-")
        .tempdir()
        .unwrap();
    chmod(dir.path(), 0o755);
    dir
}

fn spawn(u: &User, bin: &Path, config: &Path) -> Child {
    let mut cmd = if u.switch {
        let mut c = Command::new("setpriv");
        c.args([
            &format!("--reuid={}", u.uid),
            &format!("--regid={}", u.gid),
            "--clear-groups",
            "--inh-caps=-all",
            "--bounding-set=-all",
            "--",
        ])
        .arg(bin);
        c
    } else {
        Command::new(bin)
    };
    cmd.args(["run", "--config"])
        .arg(config)
        .env_clear()
        .env("RUST_LOG", "socpilot=info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    cmd.spawn().expect("start the daemon")
}

fn stop(mut child: Child) -> (Option<i32>, String) {
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let deadline = Instant::now() + Duration::from_secs(5);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = child.wait().unwrap();
    (status.code(), stderr_of(&mut child))
}

/// Everything the (exited) child wrote to its piped standard error.
fn stderr_of(child: &mut std::process::Child) -> String {
    let mut log = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut log)
        .unwrap();
    log
}

/// `Uid:`/`Gid:` lines and the capability sets of a running process.
fn proc_status(pid: u32) -> String {
    std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default()
}

fn field<'a>(status: &'a str, name: &str) -> Vec<&'a str> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(name))
        .map(|v| v.split_whitespace().collect())
        .unwrap_or_default()
}

/// What the process has open, as /proc/PID/fd shows it.
fn open_files(pid: u32) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(format!("/proc/{pid}/fd")) else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter_map(|e| std::fs::read_link(e.path()).ok())
        .map(|p| p.to_string_lossy().into_owned())
        .collect()
}

#[test]
fn runs_as_an_unprivileged_user_with_only_its_own_files() {
    let u = user();
    let dir = world_dir();
    let bin = binary_for(&u, dir.path());
    let state = dir.path().join("state");
    std::fs::create_dir(&state).unwrap();
    chown(&state, &u);
    chmod(&state, 0o700);
    let key = dir.path().join("signing.key");
    std::fs::write(&key, [0x5cu8; 32]).unwrap();
    chown(&key, &u);
    chmod(&key, 0o600);
    // The serial line: a pty whose slave belongs to the daemon's user.
    let (mut master, slave, tty) = support::pty();
    // SAFETY: fcntl/fchown/fchmod on descriptors we own. Close-on-exec,
    // so the daemon holds only what it opens itself.
    unsafe {
        for fd in [master.as_raw_fd(), slave.as_raw_fd()] {
            assert_eq!(libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC), 0);
        }
        assert_eq!(libc::fchown(slave.as_raw_fd(), u.uid, u.gid), 0);
        assert_eq!(libc::fchmod(slave.as_raw_fd(), 0o600), 0);
    }
    let gcs = support::Gcs::new();
    let config = dir.path().join("socpilot.toml");
    std::fs::write(
        &config,
        format!(
            "[sensor]\nsource = \"sim\"\n\
             [estimator]\nrest_time_s = 0.5\n\
             [persistence]\nstate_file = \"{}\"\nsave_interval_s = 0.5\n\
             [mavlink]\nendpoints = [\"{}\", \"serial:{tty}:115200\"]\nbattery_status_hz = 5.0\n\
             [mavlink.signing]\nkey_file = \"{}\"\nlink_id = 2\n",
            state.join("state.json").display(),
            gcs.endpoint(),
            key.display()
        ),
    )
    .unwrap();
    chown(&config, &u);
    chmod(&config, 0o600);

    let child = spawn(&u, &bin, &config);
    let pid = child.id();
    let status = gcs.wait_for(Duration::from_secs(15), |h, m| {
        h.component_id == 180
            && matches!(m, MavMessage::BATTERY_STATUS(b) if b.battery_remaining >= 0)
    });
    // Down the serial line: MAVLink 2 frames (0xFD) with a heartbeat.
    master.set_nonblocking_for_test();
    let serial = read_serial_heartbeat(&mut master, Duration::from_secs(5));
    // Who it runs as, what it holds open, what it wrote.
    let proc = proc_status(pid);
    let files = open_files(pid);
    let state_file = state.join("state.json");
    let deadline = Instant::now() + Duration::from_secs(5);
    while !state_file.exists() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let (code, log) = stop(child);

    assert!(status.is_some(), "no BATTERY_STATUS over UDP\n{log}");
    assert!(serial, "no HEARTBEAT on the serial pty\n{log}");
    assert_eq!(code, Some(0), "{log}");
    assert!(!log.contains("panicked"), "{log}");
    if u.switch {
        // setpriv runs the daemon in its own process (exec), so this is it.
        let uid = field(&proc, "Uid:");
        assert!(
            !uid.is_empty() && uid.iter().all(|v| *v == NOBODY.to_string()),
            "{proc}"
        );
        assert_eq!(field(&proc, "Groups:"), Vec::<&str>::new(), "{proc}");
        for caps in ["CapEff:", "CapPrm:", "CapBnd:"] {
            assert_eq!(
                field(&proc, caps),
                vec!["0000000000000000"],
                "{caps}\n{proc}"
            );
        }
    }
    // Nothing open but sockets, the runtime's own descriptors, the pty and
    // files in its directory.
    let dir_s = dir.path().to_string_lossy().into_owned();
    let stray: Vec<_> = files
        .iter()
        .filter(|f| {
            !(f.starts_with("socket:")
                || f.starts_with("anon_inode:")
                || f.starts_with("pipe:")
                || *f == &tty
                || f.starts_with(&dir_s)
                || *f == "/dev/null"
                || f.starts_with("/dev/pts/"))
        })
        .collect();
    assert!(!files.is_empty(), "no /proc/{pid}/fd read");
    assert!(stray.is_empty(), "unexpected open files: {stray:?}");
    // Written by that user, private to it.
    for written in [state_file, state.join("signing-timestamp")] {
        let m = std::fs::metadata(&written)
            .unwrap_or_else(|e| panic!("{}: {e}\n{log}", written.display()));
        assert_eq!((m.uid(), m.gid()), (u.uid, u.gid), "{}", written.display());
        assert_eq!(
            m.mode() & 0o077,
            0,
            "{} is {:o}",
            written.display(),
            m.mode()
        );
    }
    drop(slave);
}

trait NonBlocking {
    fn set_nonblocking_for_test(&mut self);
}

impl NonBlocking for std::fs::File {
    fn set_nonblocking_for_test(&mut self) {
        // SAFETY: fcntl on our own open descriptor.
        unsafe {
            let fd = self.as_raw_fd();
            let flags = libc::fcntl(fd, libc::F_GETFL);
            assert!(flags >= 0);
            assert_eq!(libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK), 0);
        }
    }
}

/// Whether a HEARTBEAT from system 1 arrives on the pty master.
fn read_serial_heartbeat(master: &mut std::fs::File, within: Duration) -> bool {
    let deadline = Instant::now() + within;
    let mut bytes = Vec::new();
    let mut buf = [0u8; 1024];
    while Instant::now() < deadline {
        match master.read(&mut buf) {
            Ok(n) if n > 0 => bytes.extend_from_slice(&buf[..n]),
            _ => std::thread::sleep(Duration::from_millis(10)),
        }
        let mut r = mavlink::MavlinkReader::new(&bytes[..]);
        while let Ok((h, m)) = r.read_any_message::<MavMessage>() {
            if h.system_id == 1 && matches!(m, MavMessage::HEARTBEAT(_)) {
                return true;
            }
        }
    }
    false
}

#[test]
fn an_unwritable_state_directory_is_refused_clearly() {
    let u = user();
    let dir = world_dir();
    let bin = binary_for(&u, dir.path());
    // The state directory belongs to someone else (root, or read-only).
    let state = dir.path().join("state");
    std::fs::create_dir(&state).unwrap();
    chmod(&state, 0o555);
    let gcs = support::Gcs::new();
    let config = dir.path().join("socpilot.toml");
    std::fs::write(
        &config,
        format!(
            "[sensor]\nsource = \"sim\"\n[persistence]\nstate_file = \"{}\"\n\
             [mavlink]\nendpoints = [\"{}\"]\n",
            state.join("state.json").display(),
            gcs.endpoint()
        ),
    )
    .unwrap();
    chown(&config, &u);
    chmod(&config, 0o600);
    let mut child = spawn(&u, &bin, &config);
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let log = stderr_of(&mut child);
    let status = status.expect("the daemon should refuse to start, not keep running");
    assert_eq!(status.code(), Some(73), "{log}");
    assert!(
        log.contains("not writable") && log.contains(&state.display().to_string()),
        "{log}"
    );
    assert!(!log.contains("panicked"), "{log}");
    assert!(
        std::fs::read_dir(&state).unwrap().next().is_none(),
        "nothing written"
    );
}
