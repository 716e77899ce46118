//! The strict decoder of `dbw.dbc` frames: [`parse`] checks one frame, [`Decoder`] adds each
//! message's counter sequence and counts what it refuses, by kind.

use std::fmt;

use super::{COUNTER, FRAME_LEN, MESSAGES, Message, Node, checksum, spec};
use crate::can::frame::CanFrame;

/// The kinds of refused frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DecodeErrorKind {
    /// An id not in the protocol, an extended id, or a message this node does not receive.
    UnknownId,
    /// Not 8 bytes.
    WrongLength,
    /// The checksum byte does not match.
    BadChecksum,
    /// The rolling counter did not step by exactly 1 (a repeated, lost or reordered frame).
    BadCounter,
    /// A value outside its signal's range, an undefined enumeration value, or inconsistent
    /// values (engaged with a disengagement reason).
    OutOfRange,
    /// A reserved bit set, or a remote frame with a protocol id.
    Malformed,
}

impl DecodeErrorKind {
    /// Every kind, in the order of [`DecodeStats`]' counters.
    pub const ALL: [DecodeErrorKind; 6] = [
        DecodeErrorKind::UnknownId,
        DecodeErrorKind::WrongLength,
        DecodeErrorKind::BadChecksum,
        DecodeErrorKind::BadCounter,
        DecodeErrorKind::OutOfRange,
        DecodeErrorKind::Malformed,
    ];

    /// A short name: `unknown_id`, `wrong_length`, ...
    pub fn name(self) -> &'static str {
        match self {
            DecodeErrorKind::UnknownId => "unknown_id",
            DecodeErrorKind::WrongLength => "wrong_length",
            DecodeErrorKind::BadChecksum => "bad_checksum",
            DecodeErrorKind::BadCounter => "bad_counter",
            DecodeErrorKind::OutOfRange => "out_of_range",
            DecodeErrorKind::Malformed => "malformed",
        }
    }
}

/// A refused frame: its kind and what was wrong.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("CAN frame {frame} refused ({}): {detail}", kind.name())]
pub struct DecodeError {
    /// What kind of error.
    pub kind: DecodeErrorKind,
    /// The frame in candump notation.
    pub frame: String,
    /// What was wrong, naming the message and signal.
    pub detail: String,
}

/// Refused frames counted by kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecodeStats {
    counts: [u64; 6],
}

impl DecodeStats {
    /// How many frames of `kind` were refused.
    pub fn get(&self, kind: DecodeErrorKind) -> u64 {
        self.counts[kind as usize]
    }

    /// How many frames were refused in all.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    fn count(&mut self, kind: DecodeErrorKind) {
        self.counts[kind as usize] += 1;
    }
}

impl fmt::Display for DecodeStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let parts: Vec<String> = DecodeErrorKind::ALL
            .iter()
            .filter(|k| self.get(**k) > 0)
            .map(|k| format!("{} {}", self.get(*k), k.name()))
            .collect();
        if parts.is_empty() {
            write!(f, "none")
        } else {
            write!(f, "{}", parts.join(", "))
        }
    }
}

/// An accepted frame: the message and its rolling counter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decoded {
    /// The message.
    pub msg: Message,
    /// Its rolling counter, 0..=15.
    pub counter: u8,
}

/// Check one frame against the protocol, without the counter sequence: the message (of any
/// sender) and its counter, or why the frame is refused.
pub fn parse(frame: &CanFrame) -> Result<Decoded, DecodeError> {
    let err = |kind, detail: String| DecodeError {
        kind,
        frame: frame.to_string(),
        detail,
    };
    let found = if frame.extended {
        None
    } else {
        u16::try_from(frame.id).ok().and_then(spec)
    };
    let Some((index, spec)) = found else {
        return Err(err(
            DecodeErrorKind::UnknownId,
            "the id is not in dbw.dbc".into(),
        ));
    };
    if frame.remote {
        return Err(err(
            DecodeErrorKind::Malformed,
            format!("{}: a remote frame", spec.name),
        ));
    }
    if frame.len != FRAME_LEN {
        return Err(err(
            DecodeErrorKind::WrongLength,
            format!("{}: {} bytes, expected {FRAME_LEN}", spec.name, frame.len),
        ));
    }
    let want = checksum(spec.id, &frame.data);
    if frame.data[7] != want {
        return Err(err(
            DecodeErrorKind::BadChecksum,
            format!(
                "{}: checksum 0x{:02X}, expected 0x{want:02X}",
                spec.name, frame.data[7]
            ),
        ));
    }
    let payload = u64::from_le_bytes(frame.data);
    let counter = COUNTER.raw(payload) as u8;
    if payload & spec.reserved_mask() != 0 {
        return Err(err(
            DecodeErrorKind::Malformed,
            format!(
                "{}: reserved bits set (0x{:016X})",
                spec.name,
                payload & spec.reserved_mask()
            ),
        ));
    }
    // At most three payload signals: no allocation per frame.
    let mut raw = [0i64; 3];
    let mut n = 0;
    for s in spec.payload_signals() {
        let r = s.raw(payload);
        if !s.in_range(r) {
            return Err(err(
                DecodeErrorKind::OutOfRange,
                format!(
                    "{}.{} = {} {} outside [{}, {}]",
                    spec.name,
                    s.name,
                    s.physical(r),
                    s.unit,
                    s.min,
                    s.max
                ),
            ));
        }
        raw[n] = r;
        n += 1;
    }
    let raw = &raw[..n];
    let Some(msg) = Message::from_raw(index, raw) else {
        return Err(err(
            DecodeErrorKind::OutOfRange,
            format!(
                "{}: undefined or inconsistent values {raw:?} (see its VAL_ tables)",
                spec.name
            ),
        ));
    };
    Ok(Decoded { msg, counter })
}

/// The strict decoder of one receiving node: accepts only the messages the other node
/// sends, checks every frame ([`parse`]) and each message's counter sequence, and counts
/// what it refuses.
#[derive(Clone, Debug)]
pub struct Decoder {
    receiver: Node,
    last_counter: [Option<u8>; MESSAGES.len()],
    stats: DecodeStats,
    accepted: u64,
}

impl Decoder {
    /// A decoder for frames received by `receiver`.
    pub fn new(receiver: Node) -> Decoder {
        Decoder {
            receiver,
            last_counter: [None; MESSAGES.len()],
            stats: DecodeStats::default(),
            accepted: 0,
        }
    }

    /// Accept or refuse one frame. A frame with a valid checksum moves its message's counter
    /// reference even when refused, so one bad frame is counted once. The first frame of
    /// each message (and the first after [`Decoder::resync`]) sets the reference.
    pub fn decode(&mut self, frame: &CanFrame) -> Result<Decoded, DecodeError> {
        let r = self.check(frame);
        match &r {
            Ok(_) => self.accepted += 1,
            Err(e) => self.stats.count(e.kind),
        }
        r
    }

    fn check(&mut self, frame: &CanFrame) -> Result<Decoded, DecodeError> {
        if let Some((_, s)) = (!frame.extended)
            .then(|| u16::try_from(frame.id).ok().and_then(spec))
            .flatten()
            && s.sender == self.receiver
        {
            return Err(DecodeError {
                kind: DecodeErrorKind::UnknownId,
                frame: frame.to_string(),
                detail: format!(
                    "{} is sent by {}, not received by it",
                    s.name,
                    self.receiver.dbc_name()
                ),
            });
        }
        let counter_of = |frame: &CanFrame| -> Option<(usize, u8)> {
            let (i, s) = spec(u16::try_from(frame.id).ok()?)?;
            (!frame.extended
                && !frame.remote
                && frame.len == FRAME_LEN
                && frame.data[7] == checksum(s.id, &frame.data))
            .then(|| (i, frame.data[6] & 0x0F))
        };
        let parsed = parse(frame);
        let Some((index, counter)) = counter_of(frame) else {
            return parsed;
        };
        let last = self.last_counter[index].replace(counter);
        if let Some(last) = last
            && counter != (last + 1) & 0x0F
        {
            return Err(DecodeError {
                kind: DecodeErrorKind::BadCounter,
                frame: frame.to_string(),
                detail: format!(
                    "{}: counter {counter} after {last}, expected {}",
                    MESSAGES[index].name,
                    (last + 1) & 0x0F
                ),
            });
        }
        parsed
    }

    /// Forget the counter references (after a reconnection or a long silence).
    pub fn resync(&mut self) {
        self.last_counter = [None; MESSAGES.len()];
    }

    /// The refused frames so far, by kind.
    pub fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    /// How many frames were accepted.
    pub fn accepted(&self) -> u64 {
        self.accepted
    }
}
