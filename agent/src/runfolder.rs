//! The run folder (`recordings/RUN_ID/`): `config.json`, `events.jsonl`, `summary.json`,
//! `checkpoint/`, the log file and the lock that keeps a second process out. Every file
//! that is rewritten is written atomically (temporary file, fsync, rename, fsync of the
//! folder), so a crash leaves the old or the new version, never a mix.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// An open run folder, locked against other l2d processes for as long as it lives.
#[derive(Debug)]
pub struct RunFolder {
    dir: PathBuf,
    _lock: File,
    events: File,
}

/// The file name of the effective config.
pub const CONFIG_FILE: &str = "config.json";
/// The file name of the summary.
pub const SUMMARY_FILE: &str = "summary.json";
/// The file name of the task log.
pub const EVENTS_FILE: &str = "events.jsonl";
/// The file name of the lock.
pub const LOCK_FILE: &str = "l2d.lock";
/// The file name of the tracing log.
pub const LOG_FILE: &str = "l2d.log";

impl RunFolder {
    /// Create a new run in `dir` (created if missing) and write its `config.json`. Refuses a
    /// folder that already holds a run: l2d never starts fresh over an existing run.
    pub fn create(dir: &Path, config: &serde_json::Value) -> Result<RunFolder> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create run folder {}", dir.display()))?;
        let lock = Self::lock(dir)?;
        if dir.join(CONFIG_FILE).exists() {
            bail!(
                "{} already holds a run ({} exists): resume it with --resume {} or choose another --run-dir",
                dir.display(),
                CONFIG_FILE,
                dir.display()
            );
        }
        let text = serde_json::to_string_pretty(config)? + "\n";
        write_atomic(&dir.join(CONFIG_FILE), text.as_bytes())?;
        let events = Self::open_events(dir)?;
        Ok(RunFolder {
            dir: dir.to_path_buf(),
            _lock: lock,
            events,
        })
    }

    /// Open an existing run in `dir` for resuming it.
    pub fn open(dir: &Path) -> Result<RunFolder> {
        if !dir.join(CONFIG_FILE).exists() {
            bail!("{} holds no run: {} is missing", dir.display(), CONFIG_FILE);
        }
        let lock = Self::lock(dir)?;
        let events = Self::open_events(dir)?;
        Ok(RunFolder {
            dir: dir.to_path_buf(),
            _lock: lock,
            events,
        })
    }

    fn lock(dir: &Path) -> Result<File> {
        let path = dir.join(LOCK_FILE);
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .read(true)
            .open(&path)
            .with_context(|| format!("cannot open lock file {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => bail!(
                "{} is in use by another l2d process (lock {} is held)",
                dir.display(),
                path.display()
            ),
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("cannot lock {}", path.display()));
            }
        }
        file.set_len(0).ok();
        writeln!(&file, "{}", std::process::id()).ok();
        Ok(file)
    }

    fn open_events(dir: &Path) -> Result<File> {
        let path = dir.join(EVENTS_FILE);
        OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The run's id: the folder's name.
    pub fn run_id(&self) -> String {
        self.dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| self.dir.display().to_string())
    }

    /// Where the checkpoint files live.
    pub fn checkpoint_dir(&self) -> PathBuf {
        self.dir.join("checkpoint")
    }

    /// Where tracing writes.
    pub fn log_path(&self) -> PathBuf {
        self.dir.join(LOG_FILE)
    }

    /// Append one line to `events.jsonl`, flushed and synced.
    pub fn append_event(&mut self, event: &serde_json::Value) -> Result<()> {
        let line = serde_json::to_string(event)? + "\n";
        let path = self.dir.join(EVENTS_FILE);
        self.events
            .write_all(line.as_bytes())
            .and_then(|()| self.events.sync_data())
            .with_context(|| format!("cannot append to {}", path.display()))
    }

    /// Rewrite `summary.json` atomically.
    pub fn write_summary(&self, summary: &crate::summary::Summary) -> Result<()> {
        let text = serde_json::to_string_pretty(summary)? + "\n";
        write_atomic(&self.dir.join(SUMMARY_FILE), text.as_bytes())
    }
}

/// Write `bytes` to `path` atomically: a temporary file beside it, fsync, rename over the
/// target, fsync of the folder. On error the previous file is untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp"));
    let result = (|| -> std::io::Result<()> {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)?;
        File::open(dir)?.sync_all()
    })();
    if let Err(e) = result {
        std::fs::remove_file(&tmp).ok();
        return Err(e).with_context(|| format!("cannot write {}", path.display()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("l2d-rf-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&d).ok();
        d
    }

    #[test]
    fn a_second_process_and_a_fresh_start_over_a_run_are_refused() {
        let d = tmp("lock");
        let cfg = serde_json::json!({"seed": 1});
        let run = RunFolder::create(&d, &cfg).unwrap();
        let e = RunFolder::open(&d).unwrap_err().to_string();
        assert!(e.contains("in use by another l2d process"), "{e}");
        drop(run);
        let e = RunFolder::create(&d, &cfg).unwrap_err().to_string();
        assert!(
            e.contains("already holds a run") && e.contains("--resume"),
            "{e}"
        );
        let mut again = RunFolder::open(&d).unwrap();
        again
            .append_event(&serde_json::json!({"task": "train"}))
            .unwrap();
        again
            .append_event(&serde_json::json!({"task": "test"}))
            .unwrap();
        let lines = std::fs::read_to_string(d.join(EVENTS_FILE)).unwrap();
        assert_eq!(lines.lines().count(), 2);
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn atomic_write_replaces_and_fails_cleanly() {
        let d = tmp("atomic");
        let p = d.join("a.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let e = write_atomic(Path::new("/proc/l2d-no/x.json"), b"x").unwrap_err();
        assert!(format!("{e:#}").contains("/proc/l2d-no"), "{e:#}");
        std::fs::remove_dir_all(&d).ok();
    }
}
