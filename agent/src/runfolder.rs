//! The run folder (`recordings/RUN_ID/`): `config.json`, `events.jsonl`, `summary.json`,
//! `checkpoint/` ([`crate::checkpoint`]), the log file and the lock that keeps a second
//! process out. Every file that is rewritten is written atomically (temporary file, fsync,
//! rename, fsync of the folder), so a crash leaves the old or the new version, never a mix.
//!
//! A new run's `config.json` is written last, after its first checkpoint: a folder with a
//! `config.json` always holds a checkpoint to resume from. A folder without one but with
//! the start of a run (a crash while it was being created, before any task) is cleared and
//! reused by [`RunFolder::create`]; anything more is refused.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};

use crate::checkpoint::crc32;

/// An open run folder, locked against other l2d processes for as long as it lives.
#[derive(Debug)]
pub struct RunFolder {
    dir: PathBuf,
    _lock: File,
    events: File,
    events_mark: EventsMark,
    config_text: String,
}

/// How far `events.jsonl` goes: lines, bytes and the CRC-32 of those bytes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EventsMark {
    /// Complete lines.
    pub lines: u64,
    /// Bytes.
    pub bytes: u64,
    /// CRC-32 of the bytes.
    pub crc32: u32,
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
    /// Start a new run in `dir` (created if missing) with `config`, which is written as
    /// `config.json` by [`RunFolder::commit_config`] once the first checkpoint is saved.
    /// Refuses a folder that already holds a run: l2d never starts fresh over an existing
    /// run.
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
        Self::clear_unfinished_start(dir)?;
        let events_path = dir.join(EVENTS_FILE);
        let events = OpenOptions::new()
            .create(true)
            .truncate(true)
            .write(true)
            .open(&events_path)
            .with_context(|| format!("cannot create {}", events_path.display()))?;
        Ok(RunFolder {
            dir: dir.to_path_buf(),
            _lock: lock,
            events,
            events_mark: EventsMark::default(),
            config_text: serde_json::to_string_pretty(config)? + "\n",
        })
    }

    /// A folder without `config.json`: remove what a creation that crashed before its end
    /// left (a first checkpoint, an empty `events.jsonl`), refuse anything more.
    fn clear_unfinished_start(dir: &Path) -> Result<()> {
        let events = dir.join(EVENTS_FILE);
        let ckpt = dir.join("checkpoint");
        let events_len = std::fs::metadata(&events).map_or(0, |m| m.len());
        if events_len > 0 {
            bail!(
                "{} has no {CONFIG_FILE} but a non-empty {EVENTS_FILE}: not a run l2d can \
                 resume or reuse; remove it or choose another --run-dir",
                dir.display()
            );
        }
        if ckpt.exists() {
            tracing::warn!(
                "{}: clearing the start of a run that stopped before it was created",
                dir.display()
            );
            std::fs::remove_dir_all(&ckpt)
                .with_context(|| format!("cannot remove {}", ckpt.display()))?;
            std::fs::remove_file(dir.join(SUMMARY_FILE)).ok();
        }
        Ok(())
    }

    /// Write `config.json`: the run now exists (call after its first checkpoint).
    pub fn commit_config(&self) -> Result<()> {
        write_atomic(&self.dir.join(CONFIG_FILE), self.config_text.as_bytes())
    }

    /// Open an existing run in `dir` for resuming it: lock it and read its `config.json`.
    /// `events.jsonl` is checked against the checkpoint by [`crate::checkpoint::load`].
    pub fn open(dir: &Path) -> Result<RunFolder> {
        let config = dir.join(CONFIG_FILE);
        if !dir.is_dir() {
            bail!("{}: no such run folder", dir.display());
        }
        if !config.exists() {
            bail!(
                "{} holds no run: {CONFIG_FILE} is missing{}",
                dir.display(),
                if dir.join("checkpoint").exists() {
                    " (the run stopped while it was being created, before any task: start it again)"
                } else {
                    ""
                }
            );
        }
        let lock = Self::lock(dir)?;
        let config_text = std::fs::read_to_string(&config)
            .with_context(|| format!("{}: cannot read", config.display()))?;
        let path = dir.join(EVENTS_FILE);
        let events = OpenOptions::new()
            .create(true)
            .append(true)
            .read(true)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        Ok(RunFolder {
            dir: dir.to_path_buf(),
            _lock: lock,
            events,
            events_mark: EventsMark::default(),
            config_text,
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
                "{} is in use by another l2d process (lock {} is held{})",
                dir.display(),
                path.display(),
                std::fs::read_to_string(&path)
                    .ok()
                    .map(|p| p.trim().to_string())
                    .filter(|p| !p.is_empty())
                    .map(|p| format!(" by process {p}"))
                    .unwrap_or_default()
            ),
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("cannot lock {}", path.display()));
            }
        }
        file.set_len(0).ok();
        writeln!(&file, "{}", std::process::id()).ok();
        Ok(file)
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

    /// The text of `config.json` (to be written, for a new run).
    pub fn config_text(&self) -> &str {
        &self.config_text
    }

    /// `config.json` as JSON; an error names the file.
    pub fn config_json(&self) -> Result<serde_json::Value> {
        serde_json::from_str(&self.config_text).map_err(|e| {
            anyhow!(
                "{}: not valid JSON ({e}): truncated or damaged",
                self.dir.join(CONFIG_FILE).display()
            )
        })
    }

    /// Where the checkpoint files live.
    pub fn checkpoint_dir(&self) -> PathBuf {
        self.dir.join("checkpoint")
    }

    /// Where tracing writes.
    pub fn log_path(&self) -> PathBuf {
        self.dir.join(LOG_FILE)
    }

    /// How far `events.jsonl` goes.
    pub fn events_mark(&self) -> EventsMark {
        self.events_mark
    }

    /// Append one line to `events.jsonl`, flushed and synced.
    pub fn append_event(&mut self, event: &serde_json::Value) -> Result<()> {
        let line = serde_json::to_string(event)? + "\n";
        let path = self.dir.join(EVENTS_FILE);
        self.events
            .write_all(line.as_bytes())
            .and_then(|()| self.events.sync_data())
            .with_context(|| format!("cannot append to {}", path.display()))?;
        let mut c = crc32fast::Hasher::new_with_initial(self.events_mark.crc32);
        c.update(line.as_bytes());
        self.events_mark = EventsMark {
            lines: self.events_mark.lines + 1,
            bytes: self.events_mark.bytes + line.len() as u64,
            crc32: c.finalize(),
        };
        Ok(())
    }

    /// Check that `events.jsonl` begins with what `mark` covers, and cut off what follows
    /// (lines of a task whose checkpoint was never committed). Returns the bytes cut.
    pub fn check_events(&mut self, mark: &EventsMark) -> Result<u64> {
        let path = self.dir.join(EVENTS_FILE);
        let data =
            std::fs::read(&path).with_context(|| format!("{}: cannot read", path.display()))?;
        let covered = usize::try_from(mark.bytes).unwrap_or(usize::MAX);
        if data.len() < covered {
            bail!(
                "{}: has {} bytes, the checkpoint covers {} ({} lines): truncated",
                path.display(),
                data.len(),
                mark.bytes,
                mark.lines
            );
        }
        let head = &data[..covered];
        let lines = head.iter().filter(|&&b| b == b'\n').count() as u64;
        if crc32(head) != mark.crc32
            || lines != mark.lines
            || head.last().is_some_and(|&b| b != b'\n')
        {
            bail!(
                "{}: its first {} lines are not the ones the checkpoint recorded: damaged or edited",
                path.display(),
                mark.lines
            );
        }
        let dropped = (data.len() - covered) as u64;
        if dropped > 0 {
            tracing::warn!(
                "{}: cutting {dropped} bytes written after the last checkpoint (a task that did \
                 not finish saving; it runs again)",
                path.display()
            );
            self.events
                .set_len(mark.bytes)
                .and_then(|()| self.events.sync_all())
                .with_context(|| format!("cannot truncate {}", path.display()))?;
        }
        self.events_mark = *mark;
        Ok(dropped)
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
        run.commit_config().unwrap();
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
        let mark = again.events_mark();
        assert_eq!((mark.lines, mark.bytes), (2, lines.len() as u64));
        assert_eq!(mark.crc32, crc32(lines.as_bytes()));
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn events_are_checked_against_a_mark_and_cut_back_to_it() {
        let d = tmp("events");
        let cfg = serde_json::json!({"seed": 1});
        let mut run = RunFolder::create(&d, &cfg).unwrap();
        run.commit_config().unwrap();
        run.append_event(&serde_json::json!({"task": "train"}))
            .unwrap();
        let mark = run.events_mark();
        run.append_event(&serde_json::json!({"task": "test"}))
            .unwrap();
        drop(run);
        // A crash after the second line, before its checkpoint: the line is cut.
        let mut run = RunFolder::open(&d).unwrap();
        assert_eq!(run.check_events(&mark).unwrap(), 16);
        assert_eq!(
            std::fs::metadata(d.join(EVENTS_FILE)).unwrap().len(),
            mark.bytes
        );
        run.append_event(&serde_json::json!({"task": "undo"}))
            .unwrap();
        let text = std::fs::read_to_string(d.join(EVENTS_FILE)).unwrap();
        assert_eq!(text, "{\"task\":\"train\"}\n{\"task\":\"undo\"}\n");
        // Fewer bytes than the mark, or other bytes: refused, naming the file.
        let long = run.events_mark();
        std::fs::write(d.join(EVENTS_FILE), "{\"task\":\"train\"}\n").unwrap();
        let e = run.check_events(&long).unwrap_err().to_string();
        assert!(e.contains("events.jsonl") && e.contains("truncated"), "{e}");
        std::fs::write(d.join(EVENTS_FILE), "{\"task\":\"trein\"}\n").unwrap();
        let e = run.check_events(&mark).unwrap_err().to_string();
        assert!(e.contains("events.jsonl") && e.contains("damaged"), "{e}");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn an_unfinished_creation_is_cleared_but_a_folder_with_events_is_refused() {
        let d = tmp("unfinished");
        let cfg = serde_json::json!({"seed": 1});
        let run = RunFolder::create(&d, &cfg).unwrap();
        std::fs::create_dir_all(run.checkpoint_dir()).unwrap();
        std::fs::write(run.checkpoint_dir().join("manifest.json"), "x").unwrap();
        drop(run);
        let e = RunFolder::open(&d).unwrap_err().to_string();
        assert!(
            e.contains("config.json is missing") && e.contains("start it again"),
            "{e}"
        );
        let mut run = RunFolder::create(&d, &cfg).unwrap();
        assert!(!run.checkpoint_dir().exists());
        run.append_event(&serde_json::json!({"task": "train"}))
            .unwrap();
        drop(run);
        let e = RunFolder::create(&d, &cfg).unwrap_err().to_string();
        assert!(e.contains("non-empty events.jsonl"), "{e}");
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
