//! Moving frames: the [`Transport`] trait, the real one on a Linux SocketCAN interface
//! ([`SocketCan`]), the in-process bus of `--can-interface sim` ([`SimBus`]), and the
//! candump-logging wrapper of `--can-log` ([`Logged`]).

use std::collections::VecDeque;
use std::io;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};

use super::candump::CandumpWriter;
use super::faults::{FaultState, LinkFaults};
use super::frame::CanFrame;
use crate::clock::SharedClock;

/// A CAN interface: send frames, and take received frames without waiting.
pub trait Transport: Send {
    /// The interface name (`can0`, `sim`), as written to the candump log.
    fn interface(&self) -> &str;
    /// Queue one frame for transmission.
    fn send(&mut self, frame: &CanFrame) -> Result<()>;
    /// The next received frame and the clock time it arrived at, when the transport knows
    /// it (kernel timestamps, the in-process bus), or `None` when no frame is waiting.
    fn try_recv_stamped(&mut self) -> Result<Option<(CanFrame, Option<Duration>)>>;
    /// The next received frame, or `None` when none is waiting.
    fn try_recv(&mut self) -> Result<Option<CanFrame>> {
        Ok(self.try_recv_stamped()?.map(|(f, _)| f))
    }
    /// A fault of the link itself (bus off, error passive), `None` while it is healthy.
    fn link_fault(&self) -> Option<LinkFault> {
        None
    }
}

impl Transport for Box<dyn Transport> {
    fn interface(&self) -> &str {
        (**self).interface()
    }
    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        (**self).send(frame)
    }
    fn try_recv_stamped(&mut self) -> Result<Option<(CanFrame, Option<Duration>)>> {
        (**self).try_recv_stamped()
    }
    fn link_fault(&self) -> Option<LinkFault> {
        (**self).link_fault()
    }
}

/// A fault of the CAN link itself, from the controller's error frames (SocketCAN's
/// `CAN_RAW_ERR_FILTER`) or injected on the in-process bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum LinkFault {
    /// The CAN controller went bus off: it neither sends nor receives until restarted.
    BusOff,
    /// The controller is error passive (many errors: a wiring, termination or bitrate
    /// problem).
    ErrorPassive,
    /// No node acknowledges l2d's frames (the ECU is off the bus).
    NoAck,
}

impl std::fmt::Display for LinkFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LinkFault::BusOff => "bus off",
            LinkFault::ErrorPassive => "error passive",
            LinkFault::NoAck => "no acknowledgement",
        })
    }
}

/// How many frames an in-process bus end buffers before it drops the oldest (as a kernel
/// receive queue would).
const SIM_QUEUE: usize = 4096;

#[derive(Debug)]
struct Queue {
    /// Frames with their arrival times (the send time plus any injected delay).
    frames: VecDeque<(CanFrame, Duration)>,
    dropped: u64,
}

/// The faults one end applies, and the frames of one send they produce.
#[derive(Debug)]
struct Sender {
    faults: FaultState,
    scratch: VecDeque<(CanFrame, Duration)>,
}

/// The in-process CAN bus between two nodes (l2d and the simulated ECU): what one end
/// sends, the other receives, in order (unless a [`LinkFaults`] says otherwise), each frame
/// stamped with the clock time it was sent at.
#[derive(Debug)]
pub struct SimBus;

impl SimBus {
    /// The two ends of a new bus named `interface`, without timestamps (arrival time 0).
    pub fn pair(interface: &str) -> (BusEnd, BusEnd) {
        Self::pair_with_clock(interface, None)
    }

    /// The two ends of a new bus named `interface` whose frames are stamped with `clock`.
    pub fn pair_with_clock(interface: &str, clock: Option<SharedClock>) -> (BusEnd, BusEnd) {
        let queue = || {
            Arc::new(Mutex::new(Queue {
                frames: VecDeque::new(),
                dropped: 0,
            }))
        };
        let sender = |seed| {
            Arc::new(Mutex::new(Sender {
                faults: FaultState::new(seed),
                scratch: VecDeque::new(),
            }))
        };
        let (a, b) = (queue(), queue());
        let (sa, sb) = (sender(1), sender(2));
        (
            BusEnd {
                name: interface.into(),
                rx: a.clone(),
                tx: b.clone(),
                sender: sa,
                clock: clock.clone(),
            },
            BusEnd {
                name: interface.into(),
                rx: b,
                tx: a,
                sender: sb,
                clock,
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
    /// This end's faults: on what it sends, and bus off on what it receives too.
    sender: Arc<Mutex<Sender>>,
    clock: Option<SharedClock>,
}

impl BusEnd {
    /// Fault injection: while muted, what this end sends is lost (a dead node, a cut wire).
    pub fn set_muted(&self, muted: bool) {
        self.sender.lock().expect("bus lock").faults.faults.mute = muted;
    }

    /// Fault injection: the faults applied to what this end sends from now on.
    pub fn set_faults(&self, faults: LinkFaults) {
        self.sender.lock().expect("bus lock").faults.faults = faults;
    }

    /// The faults this end applies.
    pub fn faults(&self) -> LinkFaults {
        self.sender.lock().expect("bus lock").faults.faults.clone()
    }

    /// Frames dropped because this end did not read them in time.
    pub fn dropped(&self) -> u64 {
        self.rx.lock().expect("bus lock").dropped
    }

    fn now(&self) -> Duration {
        self.clock.as_ref().map_or(Duration::ZERO, |c| c.now())
    }
}

impl Transport for BusEnd {
    fn interface(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        let now = self.now();
        let mut s = self.sender.lock().expect("bus lock");
        if s.faults.faults.bus_off {
            anyhow::bail!("CAN interface {}: sending {frame}: bus off", self.name);
        }
        let Sender { faults, scratch } = &mut *s;
        faults.apply(frame, now, scratch);
        let mut q = self.tx.lock().expect("bus lock");
        for f in scratch.drain(..) {
            if q.frames.len() >= SIM_QUEUE {
                q.frames.pop_front();
                q.dropped += 1;
            }
            q.frames.push_back(f);
        }
        Ok(())
    }

    fn try_recv_stamped(&mut self) -> Result<Option<(CanFrame, Option<Duration>)>> {
        let now = self.now();
        let bus_off = self.sender.lock().expect("bus lock").faults.faults.bus_off;
        let mut q = self.rx.lock().expect("bus lock");
        if bus_off {
            q.frames.clear();
            return Ok(None);
        }
        // The earliest frame that has arrived (jitter can let frames overtake each other).
        let mut best: Option<(usize, Duration)> = None;
        for (i, (_, t)) in q.frames.iter().enumerate() {
            if *t <= now && best.is_none_or(|(_, b)| *t < b) {
                best = Some((i, *t));
            }
            if self.clock.is_none() {
                break;
            }
        }
        let Some((i, _)) = best else {
            return Ok(None);
        };
        let (f, t) = q.frames.remove(i).expect("index in range");
        Ok(Some((f, self.clock.as_ref().map(|_| t))))
    }

    fn link_fault(&self) -> Option<LinkFault> {
        let s = self.sender.lock().expect("bus lock");
        s.faults.faults.bus_off.then_some(LinkFault::BusOff)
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

/// A Linux SocketCAN interface, through the `socketcan` crate, non-blocking. It asks the
/// kernel for error frames (`CAN_RAW_ERR_FILTER`: bus off, error passive, no
/// acknowledgement become [`Transport::link_fault`]) and for each frame's arrival time
/// (`SO_TIMESTAMPNS`), so a frame read late after a stall still shows its age.
pub struct SocketCan {
    sock: socketcan::CanSocket,
    iface: String,
    clock: Option<SharedClock>,
    fault: Option<LinkFault>,
    timestamps: bool,
}

impl std::fmt::Debug for SocketCan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCan")
            .field("iface", &self.iface)
            .field("fault", &self.fault)
            .finish()
    }
}

impl SocketCan {
    /// Open interface `iface` (`can0`). Fails at once, naming the interface and what to
    /// check, when it does not exist, is not a CAN interface, is down, or the kernel has no
    /// CAN support.
    pub fn open(iface: &str) -> Result<SocketCan> {
        use socketcan::{Socket, SocketOptions};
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
        sock.set_error_filter_accept_all().with_context(|| {
            format!("CAN interface {iface}: cannot ask for error frames (CAN_RAW_ERR_FILTER)")
        })?;
        let timestamps = sock.set_recv_timestamp(true).is_ok();
        if !timestamps {
            tracing::warn!(
                "CAN interface {iface}: no kernel receive timestamps; frames are timed when read"
            );
        }
        Ok(SocketCan {
            sock,
            iface: iface.to_string(),
            clock: None,
            fault: None,
            timestamps,
        })
    }

    /// Stamp received frames in the time of `clock` (from the kernel's wall-clock arrival
    /// time).
    pub fn with_clock(mut self, clock: SharedClock) -> SocketCan {
        self.clock = Some(clock);
        self
    }
}

/// The link fault an error frame reports, and whether it clears one (a restart).
pub fn link_fault_of(err: &socketcan::CanError) -> (Option<LinkFault>, bool) {
    use socketcan::errors::{ControllerProblems, ErrorCause};
    let (mut fault, mut restarted) = (None, false);
    for c in err.causes() {
        match c {
            ErrorCause::BusOff => fault = Some(LinkFault::BusOff),
            ErrorCause::NoAck if fault.is_none() => fault = Some(LinkFault::NoAck),
            ErrorCause::Controller(p)
                if p.contains(ControllerProblems::RX_PASSIVE)
                    || p.contains(ControllerProblems::TX_PASSIVE) =>
            {
                fault = fault.or(Some(LinkFault::ErrorPassive))
            }
            // Back to error active, or restarted after a bus off: the fault is over.
            ErrorCause::Controller(p) if p.contains(ControllerProblems::ACTIVE) => restarted = true,
            ErrorCause::Restarted => restarted = true,
            _ => {}
        }
    }
    (fault, restarted)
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

    fn try_recv_stamped(&mut self) -> Result<Option<(CanFrame, Option<Duration>)>> {
        use socketcan::{EmbeddedFrame, Frame, Socket};
        loop {
            let read = if self.timestamps {
                self.sock
                    .read_frame_with_timestamp()
                    .map(|(f, t)| (f, Some(t)))
            } else {
                self.sock.read_frame().map(|f| (f, None))
            };
            let (f, at) = match read {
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
                    let (fault, restarted) = link_fault_of(&socketcan::CanError::from(*e));
                    if restarted {
                        self.fault = None;
                    }
                    if let Some(f) = fault
                        && fault != self.fault
                    {
                        tracing::error!(
                            "CAN interface {}: {f}; restart it with `sudo ip link set {} type can \
                             restart-ms 100` (vehicle/CAN.md)",
                            self.iface,
                            self.iface
                        );
                    }
                    self.fault = fault.or(self.fault);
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
            let stamp = match (&self.clock, at) {
                (Some(c), Some(t)) => t.duration_since(std::time::UNIX_EPOCH).ok().and_then(|u| {
                    Duration::try_from_secs_f64(u.as_secs_f64() - c.epoch_unix_s()).ok()
                }),
                _ => None,
            };
            return Ok(Some((out, stamp)));
        }
    }

    fn link_fault(&self) -> Option<LinkFault> {
        self.fault
    }
}

/// What the candump writer thread is asked to do.
enum LogMsg {
    Frame(u64, CanFrame),
    Flush(std::sync::mpsc::SyncSender<()>),
}

/// How many frames may wait for the candump writer thread (about 10 s of the bus).
const LOG_QUEUE: usize = 8192;

/// The candump log written on its own thread: the controller's tick only queues a
/// timestamped frame (no formatting, no system call, no allocation).
struct LogSink {
    tx: Option<std::sync::mpsc::SyncSender<LogMsg>>,
    thread: Option<std::thread::JoinHandle<()>>,
    failed: Arc<std::sync::atomic::AtomicBool>,
    /// Lossless: wait for room (the lock-step rig); otherwise drop and count.
    lossless: bool,
    dropped: u64,
}

impl LogSink {
    fn start(path: &Path, interface: &str, lossless: bool) -> Result<LogSink> {
        let mut w = CandumpWriter::create(path)?;
        let (tx, rx) = std::sync::mpsc::sync_channel::<LogMsg>(LOG_QUEUE);
        let failed = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let iface = interface.to_string();
        let thread = {
            let failed = failed.clone();
            std::thread::Builder::new()
                .name("can-log".into())
                .spawn(move || {
                    let mut ok = true;
                    let report = |e: anyhow::Error, ok: &mut bool| {
                        if *ok {
                            tracing::error!("{e:#}; CAN logging stopped");
                            failed.store(true, std::sync::atomic::Ordering::SeqCst);
                        }
                        *ok = false;
                    };
                    loop {
                        match rx.recv_timeout(Duration::from_secs(1)) {
                            Ok(LogMsg::Frame(t, f)) => {
                                if ok && let Err(e) = w.write(t, &iface, &f) {
                                    report(e, &mut ok);
                                }
                            }
                            Ok(LogMsg::Flush(ack)) => {
                                if ok && let Err(e) = w.flush() {
                                    report(e, &mut ok);
                                }
                                ack.send(()).ok();
                            }
                            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                                if ok && let Err(e) = w.flush() {
                                    report(e, &mut ok);
                                }
                            }
                            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                        }
                    }
                    if ok && let Err(e) = w.flush() {
                        report(e, &mut ok);
                    }
                })
                .context("cannot start the CAN log thread")?
        };
        Ok(LogSink {
            tx: Some(tx),
            thread: Some(thread),
            failed,
            lossless,
            dropped: 0,
        })
    }

    fn record(&mut self, unix_us: u64, frame: &CanFrame) {
        let Some(tx) = &self.tx else { return };
        let msg = LogMsg::Frame(unix_us, *frame);
        let sent = if self.lossless {
            tx.send(msg).is_ok()
        } else {
            tx.try_send(msg).is_ok()
        };
        if !sent && !self.failed.load(std::sync::atomic::Ordering::Relaxed) {
            self.dropped += 1;
            if self.dropped.is_power_of_two() {
                tracing::warn!(
                    "the CAN log falls behind: {} frames not logged so far",
                    self.dropped
                );
            }
        }
    }

    fn flush(&mut self) {
        if let Some(tx) = &self.tx {
            let (ack_tx, ack_rx) = std::sync::mpsc::sync_channel(1);
            if tx.send(LogMsg::Flush(ack_tx)).is_ok() {
                ack_rx.recv().ok();
            }
        }
    }
}

impl Drop for LogSink {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            t.join().ok();
        }
    }
}

/// A transport that writes every frame sent and received to a candump log, timestamped by
/// the clock, on its own thread ([`LogSink`]). A write failure is reported once and stops
/// the log; the car keeps driving.
pub struct Logged<T> {
    inner: T,
    log: Option<LogSink>,
    clock: SharedClock,
}

impl<T: Transport> Logged<T> {
    /// Wrap `inner`; with `log` a path, create that candump log file. Lossless: a send
    /// waits while the writer is 8192 frames behind (for the lock-step rig, whose log must
    /// be complete and deterministic).
    pub fn new(inner: T, log: Option<&Path>, clock: SharedClock) -> Result<Logged<T>> {
        Self::with_mode(inner, log, clock, true)
    }

    /// As [`Logged::new`], for a real-time controller: when the writer falls 8192 frames
    /// behind, frames are left out of the log (counted, warned) rather than delay a tick.
    pub fn new_realtime(inner: T, log: Option<&Path>, clock: SharedClock) -> Result<Logged<T>> {
        Self::with_mode(inner, log, clock, false)
    }

    fn with_mode(
        inner: T,
        log: Option<&Path>,
        clock: SharedClock,
        lossless: bool,
    ) -> Result<Logged<T>> {
        let log = log
            .map(|p| LogSink::start(p, inner.interface(), lossless))
            .transpose()?;
        Ok(Logged { inner, log, clock })
    }

    /// The wrapped transport.
    pub fn inner(&self) -> &T {
        &self.inner
    }

    /// Wait until every frame so far is written to the file.
    pub fn flush(&mut self) {
        if let Some(l) = &mut self.log {
            l.flush();
        }
    }

    fn record(&mut self, frame: &CanFrame, at: Option<Duration>) {
        if let Some(l) = &mut self.log {
            let t = self.clock.unix_us(at.unwrap_or_else(|| self.clock.now()));
            l.record(t, frame);
        }
    }
}

impl<T: Transport> Transport for Logged<T> {
    fn interface(&self) -> &str {
        self.inner.interface()
    }

    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        self.inner.send(frame)?;
        self.record(frame, None);
        Ok(())
    }

    fn try_recv_stamped(&mut self) -> Result<Option<(CanFrame, Option<Duration>)>> {
        let f = self.inner.try_recv_stamped()?;
        if let Some((f, at)) = &f {
            self.record(f, *at);
        }
        Ok(f)
    }

    fn link_fault(&self) -> Option<LinkFault> {
        self.inner.link_fault()
    }
}

#[cfg(test)]
mod tests;
