//! Moving frames: the [`Transport`] trait, the real one on a Linux SocketCAN interface
//! ([`SocketCan`]), the in-process bus of `--can-interface sim` ([`SimBus`]), and the
//! candump-logging wrapper of `--can-log` ([`Logged`]).

use std::collections::VecDeque;
use std::io;
use std::path::Path;
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result};

use super::candump::CandumpWriter;
use super::frame::CanFrame;
use crate::clock::SharedClock;

/// A CAN interface: send frames, and take received frames without waiting.
pub trait Transport: Send {
    /// The interface name (`can0`, `sim`), as written to the candump log.
    fn interface(&self) -> &str;
    /// Queue one frame for transmission.
    fn send(&mut self, frame: &CanFrame) -> Result<()>;
    /// The next received frame, or `None` when none is waiting.
    fn try_recv(&mut self) -> Result<Option<CanFrame>>;
}

impl Transport for Box<dyn Transport> {
    fn interface(&self) -> &str {
        (**self).interface()
    }
    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        (**self).send(frame)
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>> {
        (**self).try_recv()
    }
}

/// How many frames an in-process bus end buffers before it drops the oldest (as a kernel
/// receive queue would).
const SIM_QUEUE: usize = 4096;

#[derive(Debug, Default)]
struct Queue {
    frames: VecDeque<CanFrame>,
    dropped: u64,
}

/// The in-process CAN bus between two nodes (l2d and the simulated ECU): what one end
/// sends, the other receives, in order.
#[derive(Debug)]
pub struct SimBus;

impl SimBus {
    /// The two ends of a new bus named `interface`.
    pub fn pair(interface: &str) -> (BusEnd, BusEnd) {
        let a = Arc::new(Mutex::new(Queue::default()));
        let b = Arc::new(Mutex::new(Queue::default()));
        (
            BusEnd {
                name: interface.into(),
                rx: a.clone(),
                tx: b.clone(),
                muted: Arc::default(),
            },
            BusEnd {
                name: interface.into(),
                rx: b,
                tx: a,
                muted: Arc::default(),
            },
        )
    }
}

/// One node's end of a [`SimBus`]. Clones share the end (a test can inject frames through
/// a clone).
#[derive(Debug, Clone)]
pub struct BusEnd {
    name: String,
    rx: Arc<Mutex<Queue>>,
    tx: Arc<Mutex<Queue>>,
    muted: Arc<std::sync::atomic::AtomicBool>,
}

impl BusEnd {
    /// Fault injection: while muted, what this end sends is lost (a dead node, a cut wire).
    pub fn set_muted(&self, muted: bool) {
        self.muted.store(muted, std::sync::atomic::Ordering::SeqCst);
    }

    /// Frames dropped because this end did not read them in time.
    pub fn dropped(&self) -> u64 {
        self.rx.lock().expect("bus lock").dropped
    }
}

impl Transport for BusEnd {
    fn interface(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        if self.muted.load(std::sync::atomic::Ordering::SeqCst) {
            return Ok(());
        }
        let mut q = self.tx.lock().expect("bus lock");
        if q.frames.len() >= SIM_QUEUE {
            q.frames.pop_front();
            q.dropped += 1;
        }
        q.frames.push_back(*frame);
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>> {
        Ok(self.rx.lock().expect("bus lock").frames.pop_front())
    }
}

/// What to check when a CAN interface cannot be used, for error messages.
fn hints(iface: &str) -> String {
    format!(
        "check `ip link show {iface}` (the interface exists, is UP, is a CAN device), the \
         kernel modules (`modprobe can_raw`, and the adapter's driver, e.g. `modprobe gs_usb` \
         or `modprobe peak_usb`), and the bitrate: `sudo ip link set {iface} up type can \
         bitrate 500000` (dbw.dbc's bus runs at 500 kbit/s)"
    )
}

/// The CAN interfaces the kernel knows (ARPHRD_CAN network devices).
pub fn can_interfaces() -> Vec<String> {
    let mut out = Vec::new();
    if let Ok(dir) = std::fs::read_dir("/sys/class/net") {
        for e in dir.flatten() {
            let ty = std::fs::read_to_string(e.path().join("type")).unwrap_or_default();
            if ty.trim() == "280" {
                out.push(e.file_name().to_string_lossy().into_owned());
            }
        }
    }
    out.sort();
    out
}

fn found(list: &[String]) -> String {
    if list.is_empty() {
        "none".into()
    } else {
        list.join(", ")
    }
}

/// The message for a failure to open CAN interface `iface` with `err`.
pub fn open_error_message(iface: &str, err: &io::Error) -> String {
    let cause = match err.raw_os_error() {
        Some(19) => format!(
            "there is no network interface {iface} (CAN interfaces here: {})",
            found(&can_interfaces())
        ),
        Some(97) => "this kernel has no SocketCAN support loaded (no CAN protocol family)".into(),
        Some(100) => format!("{iface} is down"),
        Some(1) | Some(13) => "permission denied".into(),
        _ => "the CAN socket could not be opened".into(),
    };
    format!("CAN interface {iface}: {err}: {cause}; {}", hints(iface))
}

/// A Linux SocketCAN interface, through the `socketcan` crate, non-blocking.
pub struct SocketCan {
    sock: socketcan::CanSocket,
    iface: String,
}

impl std::fmt::Debug for SocketCan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCan")
            .field("iface", &self.iface)
            .finish()
    }
}

impl SocketCan {
    /// Open interface `iface` (`can0`). Fails at once, naming the interface and what to
    /// check, when it does not exist, is not a CAN interface, is down, or the kernel has no
    /// CAN support.
    pub fn open(iface: &str) -> Result<SocketCan> {
        use socketcan::Socket;
        let sock = socketcan::CanSocket::open(iface)
            .map_err(|e| anyhow::anyhow!(open_error_message(iface, &e)))?;
        let sys = Path::new("/sys/class/net").join(iface);
        if let Ok(ty) = std::fs::read_to_string(sys.join("type"))
            && ty.trim() != "280"
        {
            anyhow::bail!(
                "CAN interface {iface}: not a CAN device (link type {}); CAN interfaces here: {}; {}",
                ty.trim(),
                found(&can_interfaces()),
                hints(iface)
            );
        }
        if let Ok(state) = std::fs::read_to_string(sys.join("operstate"))
            && state.trim() == "down"
        {
            anyhow::bail!("CAN interface {iface} is down; {}", hints(iface));
        }
        sock.set_nonblocking(true).with_context(|| {
            format!("CAN interface {iface}: cannot make the socket non-blocking")
        })?;
        Ok(SocketCan {
            sock,
            iface: iface.to_string(),
        })
    }
}

impl Transport for SocketCan {
    fn interface(&self) -> &str {
        &self.iface
    }

    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        use socketcan::{EmbeddedFrame, ExtendedId, Id, Socket, StandardId};
        let id: Id = if frame.extended {
            ExtendedId::new(frame.id).map(Id::from)
        } else {
            StandardId::new(frame.id as u16).map(Id::from)
        }
        .with_context(|| format!("CAN id 0x{:X} is out of range", frame.id))?;
        let f = if frame.remote {
            socketcan::CanFrame::new_remote(id, usize::from(frame.len))
        } else {
            socketcan::CanFrame::new(id, frame.data())
        }
        .context("cannot build a CAN frame")?;
        self.sock.write_frame(&f).map_err(|e| {
            let why = match e.raw_os_error() {
                Some(105) | Some(11) => {
                    "the transmit queue is full: no other node acknowledges the frames (is the \
                     car's ECU on the bus and powered, the bitrate right?)"
                }
                Some(100) => "the interface went down",
                _ => "the frame could not be sent",
            };
            anyhow::anyhow!("CAN interface {}: sending {frame}: {e}: {why}", self.iface)
        })
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>> {
        use socketcan::{EmbeddedFrame, Frame, Socket};
        loop {
            let f = match self.sock.read_frame() {
                Ok(f) => f,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    return Err(anyhow::anyhow!(
                        "CAN interface {}: receive failed: {e}",
                        self.iface
                    ));
                }
            };
            let (remote, data): (bool, &[u8]) = match &f {
                socketcan::CanFrame::Data(d) => (false, d.data()),
                socketcan::CanFrame::Remote(_) => (true, &[]),
                socketcan::CanFrame::Error(e) => {
                    tracing::debug!("{}: CAN error frame {:?}", self.iface, e);
                    continue;
                }
            };
            let mut out = CanFrame::new(0, data);
            out.id = f.raw_id();
            out.extended = f.is_extended();
            out.remote = remote;
            if remote {
                out.len = f.dlc() as u8;
            }
            return Ok(Some(out));
        }
    }
}

/// A transport that writes every frame sent and received to a candump log, timestamped by
/// the clock. A write failure is reported once and stops the log; the car keeps driving.
pub struct Logged<T> {
    inner: T,
    log: Option<CandumpWriter>,
    clock: SharedClock,
}

impl<T: Transport> Logged<T> {
    /// Wrap `inner`; with `log` a path, create that candump log file.
    pub fn new(inner: T, log: Option<&Path>, clock: SharedClock) -> Result<Logged<T>> {
        let log = log.map(CandumpWriter::create).transpose()?;
        Ok(Logged { inner, log, clock })
    }

    /// The wrapped transport.
    pub fn inner(&self) -> &T {
        &self.inner
    }

    /// Write the buffered log lines to the file.
    pub fn flush(&mut self) {
        if let Some(w) = &mut self.log
            && let Err(e) = w.flush()
        {
            tracing::error!("{e:#}; CAN logging stopped");
            self.log = None;
        }
    }

    fn record(&mut self, frame: &CanFrame) {
        if let Some(w) = &mut self.log {
            let t = self.clock.unix_us(self.clock.now());
            if let Err(e) = w.write(t, self.inner.interface(), frame) {
                tracing::error!("{e:#}; CAN logging stopped");
                self.log = None;
            }
        }
    }
}

impl<T: Transport> Transport for Logged<T> {
    fn interface(&self) -> &str {
        self.inner.interface()
    }

    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        self.inner.send(frame)?;
        self.record(frame);
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>> {
        let f = self.inner.try_recv()?;
        if let Some(f) = &f {
            self.record(f);
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sim_bus_delivers_in_order_to_the_other_end_only() {
        let (mut a, mut b) = SimBus::pair("sim");
        a.send(&CanFrame::new(1, &[1])).unwrap();
        a.send(&CanFrame::new(2, &[2])).unwrap();
        b.send(&CanFrame::new(3, &[3])).unwrap();
        assert_eq!(b.try_recv().unwrap().unwrap().id, 1);
        assert_eq!(b.try_recv().unwrap().unwrap().id, 2);
        assert_eq!(b.try_recv().unwrap(), None);
        assert_eq!(a.try_recv().unwrap().unwrap().id, 3);
        b.set_muted(true);
        b.send(&CanFrame::new(4, &[])).unwrap();
        assert_eq!(a.try_recv().unwrap(), None);
    }

    /// The real socketcan code path on an interface that does not exist: fails at once,
    /// naming the interface and what to check. (On this machine the kernel has no CAN
    /// support at all; `lo` exercises that path.)
    #[test]
    fn a_missing_interface_fails_fast_naming_it() {
        let start = std::time::Instant::now();
        let e = SocketCan::open("l2dnocan7").unwrap_err().to_string();
        assert!(e.contains("CAN interface l2dnocan7"), "{e}");
        assert!(e.contains("ip link show l2dnocan7"), "{e}");
        assert!(e.contains("modprobe can_raw"), "{e}");
        assert!(e.contains("bitrate 500000"), "{e}");
        let e = SocketCan::open("lo").unwrap_err().to_string();
        assert!(e.contains("CAN interface lo"), "{e}");
        assert!(e.contains("ip link show lo"), "{e}");
        assert!(start.elapsed() < std::time::Duration::from_secs(5));
    }

    #[test]
    fn open_errors_explain_the_kernel_error() {
        let e = open_error_message("can0", &io::Error::from_raw_os_error(97));
        assert!(e.contains("no SocketCAN support"), "{e}");
        assert!(e.contains("Address family not supported"), "{e}");
        let e = open_error_message("can0", &io::Error::from_raw_os_error(19));
        assert!(e.contains("no network interface can0"), "{e}");
        assert!(e.contains("No such device"), "{e}");
    }

    #[test]
    fn logged_transports_write_both_directions() {
        let dir = std::env::temp_dir().join(format!("l2d-logged-{}", std::process::id()));
        let path = dir.join("bus.log");
        let clock = Arc::new(crate::clock::SimClock::new(1_700_000_000.0));
        let (a, mut b) = SimBus::pair("sim");
        {
            let mut l = Logged::new(a, Some(&path), clock.clone()).unwrap();
            l.send(&CanFrame::new(0x0A0, &[1, 2])).unwrap();
            clock.advance(std::time::Duration::from_millis(10));
            b.send(&CanFrame::new(0x0B0, &[3])).unwrap();
            assert!(l.try_recv().unwrap().is_some());
        }
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(
            text,
            "(1700000000.000000) sim 0A0#0102\n(1700000000.010000) sim 0B0#03\n"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
