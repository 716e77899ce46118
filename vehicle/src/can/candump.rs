//! can-utils' candump log format (`candump -L`, replayed by `canplayer` and python-can):
//! one frame per line, `(1700000000.123456) can0 0A0#1122334455667788`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::frame::CanFrame;

/// Writes frames to a candump log file.
#[derive(Debug)]
pub struct CandumpWriter {
    path: PathBuf,
    out: BufWriter<File>,
    unflushed: usize,
    /// A write failed: the error was reported; dropping does not report it again.
    failed: bool,
}

impl CandumpWriter {
    /// Create (or truncate) the log file `path`.
    pub fn create(path: impl AsRef<Path>) -> Result<CandumpWriter> {
        let path = path.as_ref().to_path_buf();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| {
                format!("cannot create the folder of CAN log {}", path.display())
            })?;
        }
        let file = File::create(&path)
            .with_context(|| format!("cannot create CAN log {}", path.display()))?;
        Ok(CandumpWriter {
            path,
            out: BufWriter::new(file),
            unflushed: 0,
            failed: false,
        })
    }

    /// The log file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Append one frame seen on `interface` at `unix_us` microseconds since the UNIX epoch.
    pub fn write(&mut self, unix_us: u64, interface: &str, frame: &CanFrame) -> Result<()> {
        if let Err(e) = self
            .out
            .write_all(line(unix_us, interface, frame).as_bytes())
        {
            self.failed = true;
            return Err(e).with_context(|| format!("cannot write CAN log {}", self.path.display()));
        }
        self.unflushed += 1;
        if self.unflushed >= 1000 {
            self.flush()?;
        }
        Ok(())
    }

    /// Write buffered lines to the file.
    pub fn flush(&mut self) -> Result<()> {
        self.unflushed = 0;
        let r = self.out.flush();
        self.failed |= r.is_err();
        r.with_context(|| format!("cannot write CAN log {}", self.path.display()))
    }
}

impl Drop for CandumpWriter {
    fn drop(&mut self) {
        if !self.failed
            && let Err(e) = self.flush()
        {
            tracing::error!("{e:#}");
        }
    }
}

/// One log line, with its newline; `unix_us` is microseconds since the UNIX epoch.
pub fn line(unix_us: u64, interface: &str, frame: &CanFrame) -> String {
    let us = unix_us;
    format!(
        "({}.{:06}) {interface} {frame}\n",
        us / 1_000_000,
        us % 1_000_000
    )
}

/// One parsed log line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogRecord {
    /// Microseconds since the UNIX epoch.
    pub time_us: u64,
    /// The interface name.
    pub interface: String,
    /// The frame.
    pub frame: CanFrame,
}

/// Parse one candump log line (classical data and remote frames; an optional trailing
/// direction flag `R`/`T` is accepted).
pub fn parse_line(line: &str) -> Result<LogRecord> {
    let bad = |why: &str| anyhow::anyhow!("bad candump line {line:?}: {why}");
    let mut parts = line.split_whitespace();
    let (Some(ts), Some(iface), Some(frame)) = (parts.next(), parts.next(), parts.next()) else {
        return Err(bad("expected (time) interface frame"));
    };
    if let Some(extra) = parts.next()
        && !(extra == "R" || extra == "T")
    {
        return Err(bad("trailing text"));
    }
    let ts = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| bad("timestamp not in parentheses"))?;
    let (s, us) = ts
        .split_once('.')
        .ok_or_else(|| bad("timestamp without '.'"))?;
    if us.len() != 6 || !us.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad("timestamp needs exactly 6 decimals"));
    }
    let time_us = s
        .parse::<u64>()
        .ok()
        .and_then(|s| s.checked_mul(1_000_000))
        .and_then(|t| t.checked_add(us.parse::<u64>().ok()?))
        .ok_or_else(|| bad("timestamp seconds out of range"))?;
    let (id, data) = frame
        .split_once('#')
        .ok_or_else(|| bad("frame without '#'"))?;
    if data.starts_with('#') {
        return Err(bad("CAN FD frames are not supported"));
    }
    let extended = match id.len() {
        3 => false,
        8 => true,
        _ => return Err(bad("id must have 3 or 8 hex digits")),
    };
    let id = u32::from_str_radix(id, 16).map_err(|_| bad("id is not hex"))?;
    if (!extended && id > 0x7FF) || id > 0x1FFF_FFFF {
        return Err(bad("id out of range"));
    }
    let mut f = CanFrame {
        id,
        extended,
        ..Default::default()
    };
    if let Some(rtr) = data.strip_prefix('R') {
        f.remote = true;
        f.len = if rtr.is_empty() {
            0
        } else {
            rtr.parse().map_err(|_| bad("remote frame length"))?
        };
        if f.len > 8 {
            return Err(bad("remote frame length"));
        }
    } else {
        if data.len() % 2 != 0 || data.len() > 16 {
            return Err(bad("data must be 0 to 8 hex byte pairs"));
        }
        for (i, pair) in data.as_bytes().chunks(2).enumerate() {
            let s = std::str::from_utf8(pair).map_err(|_| bad("data"))?;
            f.data[i] = u8::from_str_radix(s, 16).map_err(|_| bad("data is not hex"))?;
        }
        f.len = (data.len() / 2) as u8;
    }
    Ok(LogRecord {
        time_us,
        interface: iface.to_string(),
        frame: f,
    })
}

/// Read a whole candump log file.
pub fn read_log(path: impl AsRef<Path>) -> Result<Vec<LogRecord>> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read CAN log {}", path.display()))?;
    let mut out = Vec::new();
    for (n, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        match parse_line(l) {
            Ok(r) => out.push(r),
            Err(e) => bail!("{}:{}: {e:#}", path.display(), n + 1),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use socketcan::{EmbeddedFrame, Frame};

    #[test]
    fn lines_follow_the_candump_log_format() {
        let f = CanFrame::new(0x123, &[0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88]);
        assert_eq!(
            line(1_700_000_000_123_456, "can0", &f),
            "(1700000000.123456) can0 123#1122334455667788\n"
        );
        assert_eq!(
            line(1_700_000_000_250_000, "sim", &CanFrame::new(0x0A0, &[0xAB])),
            "(1700000000.250000) sim 0A0#AB\n"
        );
    }

    #[test]
    fn written_logs_read_back_and_parse_with_socketcans_candump_reader() {
        let dir = std::env::temp_dir().join(format!("l2d-candump-{}", std::process::id()));
        let path = dir.join("sub/bus.log");
        let frames = [
            CanFrame::new(0x0A0, &[1, 2, 3, 4, 5, 6, 7, 8]),
            CanFrame::new(0x090, &[]),
            CanFrame {
                id: 0x1ABC_DEF0,
                extended: true,
                len: 2,
                data: [0xDE, 0xAD, 0, 0, 0, 0, 0, 0],
                remote: false,
            },
        ];
        {
            let mut w = CandumpWriter::create(&path).unwrap();
            for (i, f) in frames.iter().enumerate() {
                w.write(1_700_000_000_000_000 + i as u64 * 10_000, "can0", f)
                    .unwrap();
            }
        }
        let back = read_log(&path).unwrap();
        assert_eq!(back.len(), 3);
        for (i, (r, f)) in back.iter().zip(&frames).enumerate() {
            assert_eq!(r.frame, *f);
            assert_eq!(r.interface, "can0");
            assert_eq!(r.time_us, 1_700_000_000_000_000 + i as u64 * 10_000);
        }
        // An independent parser: the socketcan crate's candump reader.
        let file = std::fs::File::open(&path).unwrap();
        let recs: Vec<_> = socketcan::dump::Reader::from_reader(file)
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(recs.len(), 3);
        for (r, f) in recs.iter().zip(&frames) {
            assert_eq!(r.device, "can0");
            let socketcan::CanAnyFrame::Normal(df) = &r.frame else {
                panic!("not a classical data frame: {:?}", r.frame);
            };
            assert_eq!(df.raw_id(), f.id);
            assert_eq!(df.is_extended(), f.extended);
            assert_eq!(df.data(), f.data());
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    use proptest::prelude::*;

    /// A valid line of a protocol-like frame.
    fn any_line() -> impl Strategy<Value = String> {
        (
            any::<u64>(),
            prop_oneof![Just("can0"), Just("vcan0"), Just("sim")],
            any::<bool>(),
            0u32..0x2000_0000,
            proptest::collection::vec(any::<u8>(), 0..=8),
            any::<bool>(),
        )
            .prop_map(|(t, iface, ext, id, data, remote)| {
                let f = CanFrame {
                    id: if ext { id } else { id & 0x7FF },
                    extended: ext,
                    remote,
                    len: data.len() as u8,
                    data: {
                        let mut d = [0u8; 8];
                        if !remote {
                            d[..data.len()].copy_from_slice(&data);
                        }
                        d
                    },
                };
                line(t % 10_000_000_000_000_000, iface, &f)
            })
    }

    /// A valid line with a few of its bytes replaced, inserted or removed.
    fn mutated_line() -> impl Strategy<Value = String> {
        (
            any_line(),
            proptest::collection::vec((any::<usize>(), any::<u8>(), 0u8..3), 1..4),
        )
            .prop_map(|(l, edits)| {
                let mut b = l.into_bytes();
                for (at, byte, op) in edits {
                    let i = at % (b.len() + 1);
                    match op {
                        0 if i < b.len() => b[i] = byte,
                        1 => b.insert(i, byte),
                        _ if i < b.len() => {
                            b.remove(i);
                        }
                        _ => {}
                    }
                }
                String::from_utf8_lossy(&b).into_owned()
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(10_000))]

        /// Valid lines parse, and the parsed frame formats back to the same line.
        #[test]
        fn valid_lines_round_trip(l in any_line()) {
            let r = parse_line(&l).unwrap();
            prop_assert_eq!(line(r.time_us, &r.interface, &r.frame), l);
        }

        /// Mutated lines and random text give a named error or a clean parse, never a
        /// panic; what parses formats to a line that parses to the same record.
        #[test]
        fn any_line_is_a_record_or_a_named_error(
            l in prop_oneof![mutated_line(), ".{0,60}", proptest::collection::vec(any::<u8>(), 0..60).prop_map(|b| String::from_utf8_lossy(&b).into_owned())]
        ) {
            match parse_line(&l) {
                Ok(r) => {
                    let again = parse_line(&line(r.time_us, &r.interface, &r.frame)).unwrap();
                    prop_assert_eq!(again, r);
                }
                Err(e) => prop_assert!(e.to_string().starts_with("bad candump line"), "{e}"),
            }
        }
    }

    #[test]
    fn bad_lines_are_refused_with_the_line() {
        for l in [
            "1700000000.000000 can0 123#00",
            "(1700000000.0001) can0 123#00",
            "(1700000000.000001) can0 1234#00",
            "(1700000000.000001) can0 123#0",
            "(1700000000.000001) can0 123#001122334455667788",
            "(1700000000.000001) can0 800#00",
            "(99999999999999999999.000001) can0 100#00",
            "(18446744073709.551616) can0 100#00",
        ] {
            let e = parse_line(l).unwrap_err().to_string();
            assert!(e.contains(l), "{e}");
        }
        let r = parse_line("(1.000002) vcan0 0B0#R8 R").unwrap();
        assert!(r.frame.remote && r.frame.len == 8);
    }
}
