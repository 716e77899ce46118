//! Tracing: always to `l2d.log` in the run folder; in headless mode also to stderr
//! (warnings and errors, or whatever `RUST_LOG` asks for). Never to the console's screen.
//! The subscriber is installed once per process; a later run in the same process (`l2d
//! eval` runs many) moves the file output to its own folder.

use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::sync::{Mutex, OnceLock};

use anyhow::{Context, Result};
use tracing_subscriber::{
    EnvFilter, Layer, Registry, layer::SubscriberExt, util::SubscriberInitExt,
};

/// A layer over the plain registry, boxed.
pub type BoxedLayer = Box<dyn Layer<Registry> + Send + Sync>;

/// The log file of the current run.
static LOG_FILE: OnceLock<Mutex<Option<File>>> = OnceLock::new();

/// Writes to the current run's log file.
struct CurrentFile;

impl Write for CurrentFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match LOG_FILE.get().and_then(|m| m.lock().ok()) {
            Some(mut f) => match f.as_mut() {
                Some(f) => f.write(buf),
                None => Ok(buf.len()),
            },
            None => Ok(buf.len()),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        match LOG_FILE.get().and_then(|m| m.lock().ok()) {
            Some(mut f) => f.as_mut().map_or(Ok(()), |f| f.flush()),
            None => Ok(()),
        }
    }
}

/// Install the global subscriber: the run's log file (at info level) plus `extra`. Called
/// again (a later run in the same process), it only moves the file output to `log_file`;
/// `extra` and `stderr` of the first call stay.
pub fn init(log_file: &Path, extra: Option<BoxedLayer>, stderr: bool) -> Result<()> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log_file)
        .with_context(|| format!("cannot open log file {}", log_file.display()))?;
    let first = LOG_FILE.get().is_none();
    let slot = LOG_FILE.get_or_init(|| Mutex::new(None));
    *slot.lock().unwrap_or_else(|e| e.into_inner()) = Some(file);
    if !first {
        return Ok(());
    }
    let mut layers: Vec<BoxedLayer> = vec![
        tracing_subscriber::fmt::layer()
            .with_writer(|| CurrentFile)
            .with_ansi(false)
            .with_filter(EnvFilter::new("info"))
            .boxed(),
    ];
    if stderr {
        let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("warn"));
        layers.push(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_target(false)
                .with_filter(filter)
                // The run's final error is printed once, by `main`, not also here.
                .with_filter(tracing_subscriber::filter::filter_fn(|m| {
                    m.target() != l2d_agent::workflow::RUN_FAILED_TARGET
                }))
                .boxed(),
        );
    }
    layers.extend(extra);
    tracing_subscriber::registry().with(layers).try_init().ok();
    Ok(())
}
