//! Helpers shared by the end-to-end tests of the `l2d` binary.

use std::process::Command;

/// Run the `l2d` binary with `args`: its exit code (-1 when killed), stdout and stderr.
pub fn l2d(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_l2d"))
        .args(args)
        .output()
        .expect("run l2d");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A fresh path `<temp>/l2d-test-<pid>-<name>` for a test's run folder (removed if a
/// previous run left it; not created).
#[allow(dead_code)] // not every test file uses it
pub fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("l2d-test-{}-{name}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    dir
}
