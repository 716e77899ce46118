//! The console's log pane source: a `tracing` [`Layer`] ([`LogLayer`]) that formats each
//! event into one line and pushes it into a shared, bounded ring buffer ([`LogBuffer`]),
//! which the console drains into its [`App`](crate::App) before drawing.
//!
//! This layer never writes to the terminal (the console owns the screen); the binary adds its
//! own file layer beside it.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tracing::field::{Field, Visit};
use tracing::{Level, Subscriber};
use tracing_subscriber::layer::{Context, Layer};

/// Lines the buffer keeps by default before dropping the oldest.
pub const DEFAULT_CAPACITY: usize = 500;

/// One formatted log line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogLine {
    /// The event's level (errors are drawn red, warnings yellow).
    pub level: Level,
    /// `mm:ss target: message key=value ...`, without the level.
    pub text: String,
}

impl LogLine {
    /// A line made by the console itself (not through tracing).
    pub fn new(level: Level, text: impl Into<String>) -> Self {
        Self {
            level,
            text: text.into(),
        }
    }
}

/// A shared, bounded ring buffer of [`LogLine`]s: the layer pushes, the console drains.
/// Cloning shares the buffer.
#[derive(Clone, Debug)]
pub struct LogBuffer {
    inner: Arc<Mutex<Ring>>,
}

#[derive(Debug)]
struct Ring {
    lines: VecDeque<LogLine>,
    capacity: usize,
    dropped: u64,
}

impl LogBuffer {
    /// An empty buffer keeping at most `capacity` lines (at least 1).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        let ring = Ring {
            lines: VecDeque::with_capacity(capacity),
            capacity,
            dropped: 0,
        };
        Self {
            inner: Arc::new(Mutex::new(ring)),
        }
    }

    /// Append a line, dropping the oldest one when full.
    pub fn push(&self, line: LogLine) {
        let mut ring = self.lock();
        if ring.lines.len() == ring.capacity {
            ring.lines.pop_front();
            ring.dropped += 1;
        }
        ring.lines.push_back(line);
    }

    /// Take every line out of the buffer, oldest first.
    pub fn drain(&self) -> Vec<LogLine> {
        self.lock().lines.drain(..).collect()
    }

    /// Lines dropped so far because the buffer was full.
    pub fn dropped(&self) -> u64 {
        self.lock().dropped
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Ring> {
        // A panic while holding the lock leaves a ring that is still consistent.
        self.inner
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

impl Default for LogBuffer {
    fn default() -> Self {
        Self::new(DEFAULT_CAPACITY)
    }
}

/// A `tracing` layer that feeds the console's log pane. Make one with [`log_layer`].
#[derive(Debug)]
pub struct LogLayer {
    buffer: LogBuffer,
    max_level: Level,
    start: Instant,
}

impl LogLayer {
    /// Record only events at `level` or more severe (default: `INFO`).
    pub fn with_max_level(mut self, level: Level) -> Self {
        self.max_level = level;
        self
    }
}

/// The console's tracing layer and the buffer it fills; pass the buffer in
/// [`ConsoleOptions::log`](crate::ConsoleOptions::log). Records `INFO` and more severe.
///
/// ```
/// use tracing_subscriber::prelude::*;
/// let (layer, buffer) = l2d_ui::log_layer();
/// let subscriber = tracing_subscriber::registry().with(layer);
/// tracing::subscriber::with_default(subscriber, || tracing::warn!(road = 3, "slippery"));
/// assert!(buffer.drain()[0].text.ends_with("slippery road=3"));
/// ```
pub fn log_layer() -> (LogLayer, LogBuffer) {
    let buffer = LogBuffer::default();
    let layer = LogLayer {
        buffer: buffer.clone(),
        max_level: Level::INFO,
        start: Instant::now(),
    };
    (layer, buffer)
}

impl<S: Subscriber> Layer<S> for LogLayer {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        if *meta.level() > self.max_level {
            return;
        }
        let mut fields = Fields::default();
        event.record(&mut fields);
        let t = self.start.elapsed().as_secs();
        let mut text = format!("{:02}:{:02} ", t / 60, t % 60);
        // The crate name is enough context on a narrow pane: `l2d_agent::learner` -> `agent`.
        let target = meta.target().split("::").next().unwrap_or_default();
        let target = target.strip_prefix("l2d_").unwrap_or(target);
        if !target.is_empty() {
            let _ = write!(text, "{target}: ");
        }
        text.push_str(&fields.message);
        text.push_str(&fields.rest);
        self.buffer.push(LogLine {
            level: *meta.level(),
            text,
        });
    }
}

/// Collects an event's `message` and its other fields as ` key=value`.
#[derive(Default)]
struct Fields {
    message: String,
    rest: String,
}

impl Visit for Fields {
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.message.push_str(value);
        } else {
            let _ = write!(self.rest, " {}={}", field.name(), value);
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.message, "{value:?}");
        } else {
            let _ = write!(self.rest, " {}={:?}", field.name(), value);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::prelude::*;

    #[test]
    fn the_layer_formats_events_and_keeps_their_level() {
        let (layer, buffer) = log_layer();
        let subscriber = tracing_subscriber::registry().with(layer);
        tracing::subscriber::with_default(subscriber, || {
            tracing::error!(device = "can0", "bus off");
            tracing::info!(distance_m = 12.5, "episode ended");
            tracing::debug!("too chatty for the pane");
        });
        let lines = buffer.drain();
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert_eq!(lines[0].level, Level::ERROR);
        assert!(
            lines[0].text.ends_with("bus off device=can0"),
            "{}",
            lines[0].text
        );
        assert!(
            lines[1].text.ends_with("episode ended distance_m=12.5"),
            "{}",
            lines[1].text
        );
        assert!(buffer.drain().is_empty(), "drain empties the buffer");
    }

    #[test]
    fn the_buffer_drops_the_oldest_lines_when_full() {
        let buffer = LogBuffer::new(3);
        for i in 0..5 {
            buffer.push(LogLine::new(Level::INFO, format!("line {i}")));
        }
        let texts: Vec<_> = buffer.drain().into_iter().map(|l| l.text).collect();
        assert_eq!(texts, ["line 2", "line 3", "line 4"]);
        assert_eq!(buffer.dropped(), 2);
    }
}
