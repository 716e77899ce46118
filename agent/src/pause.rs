//! Named points where a test can freeze the process, to kill it there with SIGKILL (or
//! change the world under it) and check what a crash at that instant leaves behind.
//!
//! Set `L2D_PAUSE_AT=<point>:<n>` to stop at the `n`-th time (1-based, counted over the
//! process) the agent passes `<point>`; it writes `l2d: paused at <point> #<n>` to stderr
//! and waits, for ever, or until the file named by `L2D_CONTINUE_FILE` exists. Points:
//! - `step`: after a policy step of an episode (the vehicle has moved, nothing is saved);
//! - `optimise`: after an optimisation step;
//! - `event`: after a finished task's line is appended to `events.jsonl`, before its
//!   checkpoint is written;
//! - `save:chunks`, `save:state`: after a checkpoint's new replay chunks, after its state
//!   file (both written and synced, the manifest not yet replaced);
//! - `save:committed`: after the manifest is replaced, before `summary.json` and the
//!   weights are rewritten and old files are removed;
//! - `save:derived`: after those rewrites, before old files are removed.
//!
//! Without the variable a point costs one atomic load.

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

struct Spec {
    point: String,
    nth: u64,
    continue_file: Option<std::path::PathBuf>,
}

fn spec() -> Option<&'static Spec> {
    static SPEC: OnceLock<Option<Spec>> = OnceLock::new();
    SPEC.get_or_init(|| {
        let v = std::env::var("L2D_PAUSE_AT").ok()?;
        let (point, nth) = v.rsplit_once(':')?;
        Some(Spec {
            point: point.to_string(),
            nth: nth.parse().ok()?,
            continue_file: std::env::var_os("L2D_CONTINUE_FILE").map(Into::into),
        })
    })
    .as_ref()
}

/// Pass the point `name` (see the module documentation).
pub fn point(name: &str) {
    let Some(s) = spec() else { return };
    if s.point != name {
        return;
    }
    static COUNTS: Mutex<Option<HashMap<String, u64>>> = Mutex::new(None);
    let n = {
        let mut counts = COUNTS.lock().unwrap_or_else(|e| e.into_inner());
        let c = counts
            .get_or_insert_with(HashMap::new)
            .entry(name.to_string())
            .or_default();
        *c += 1;
        *c
    };
    if n != s.nth {
        return;
    }
    tracing::warn!("paused at {name} #{n} (L2D_PAUSE_AT)");
    // The test watching this process reads stderr for this line.
    eprintln!("l2d: paused at {name} #{n}");
    loop {
        if s.continue_file.as_ref().is_some_and(|f| f.exists()) {
            eprintln!("l2d: continuing after {name} #{n}");
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
