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
