//! Tracing: always to `l2d.log` in the run folder; in headless mode also to stderr
//! (warnings and errors, or whatever `RUST_LOG` asks for). Never to the console's screen.

use std::path::Path;

use anyhow::{Context, Result};
use tracing_subscriber::{
    EnvFilter, Layer, Registry, layer::SubscriberExt, util::SubscriberInitExt,
};

/// A layer over the plain registry, boxed.
pub type BoxedLayer = Box<dyn Layer<Registry> + Send + Sync>;

/// Install the global subscriber: the run's log file (at info level) plus `extra`.
pub fn init(log_file: &Path, extra: Option<BoxedLayer>, stderr: bool) -> Result<()> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log_file)
        .with_context(|| format!("cannot open log file {}", log_file.display()))?;
    let mut layers: Vec<BoxedLayer> = vec![
        tracing_subscriber::fmt::layer()
            .with_writer(std::sync::Mutex::new(file))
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
                .boxed(),
        );
    }
    layers.extend(extra);
    tracing_subscriber::registry().with(layers).try_init().ok();
    Ok(())
}
