//! Link faults for the in-process bus: what one [`super::BusEnd`] does to the frames it
//! sends (lost, late, jittered, duplicated, reordered, a frozen counter, a bad checksum, bus
//! off). Set through [`super::BusEnd::set_faults`]; the soak (`l2d soak`) draws them at
//! random from a seed, the tests set them by hand. Jitter draws from its own seeded
//! generator, so a run with faults is as deterministic as one without.

use std::collections::VecDeque;
use std::time::Duration;

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::frame::CanFrame;
use super::protocol::checksum;

/// The faults one bus end applies to the frames it sends. The default is a healthy link.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LinkFaults {
    /// Everything sent is lost (a dead node, a cut wire).
    pub mute: bool,
    /// Frames of these ids are lost (one message stops).
    pub drop_ids: Vec<u16>,
    /// Frames of these ids carry rolling counter 0 every time, with a valid checksum (a
    /// sender whose counter froze).
    pub freeze_counter_ids: Vec<u16>,
    /// Frames of these ids carry a wrong checksum.
    pub bad_crc_ids: Vec<u16>,
    /// Lose this many of the next frames sent (a burst), counting down.
    pub lose_next: u32,
    /// Every frame arrives this much later than it was sent.
    pub delay: Duration,
    /// Each frame arrives up to this much later again, drawn at random (jitter; frames
    /// can overtake each other).
    pub jitter: Duration,
    /// Every frame is sent twice.
    pub duplicate: bool,
    /// Each frame is held back and sent after the next one (pairs swapped).
    pub reorder: bool,
    /// The node is bus off: its sends fail, and it receives nothing.
    pub bus_off: bool,
}

impl LinkFaults {
    /// Whether any fault is set.
    pub fn any(&self) -> bool {
        *self != LinkFaults::default()
    }
}

/// A [`LinkFaults`] with its state: the held-back frame of `reorder`, the jitter generator.
#[derive(Debug)]
pub(crate) struct FaultState {
    pub(crate) faults: LinkFaults,
    held: Option<CanFrame>,
    rng: Pcg64Mcg,
}

impl FaultState {
    pub(crate) fn new(seed: u64) -> FaultState {
        FaultState {
            faults: LinkFaults::default(),
            held: None,
            rng: Pcg64Mcg::seed_from_u64(seed),
        }
    }

    /// The frames to deliver for one frame sent at `now`, each with its arrival time.
    pub(crate) fn apply(
        &mut self,
        frame: &CanFrame,
        now: Duration,
        out: &mut VecDeque<(CanFrame, Duration)>,
    ) {
        let f = &mut self.faults;
        let id = frame.id as u16;
        if f.mute || f.bus_off || (!frame.extended && f.drop_ids.contains(&id)) {
            return;
        }
        if f.lose_next > 0 {
            f.lose_next -= 1;
            return;
        }
        let mut frame = *frame;
        if !frame.extended && frame.len == 8 {
            if f.freeze_counter_ids.contains(&id) {
                frame.data[6] &= 0xF0;
                frame.data[7] = checksum(id, &frame.data);
            }
            if f.bad_crc_ids.contains(&id) {
                frame.data[7] = checksum(id, &frame.data) ^ 0x5A;
            }
        }
        let frames = if f.reorder {
            match self.held.take() {
                Some(h) => [Some(frame), Some(h)],
                None => {
                    self.held = Some(frame);
                    [None, None]
                }
            }
        } else {
            [self.held.take(), Some(frame)]
        };
        for fr in frames.into_iter().flatten() {
            let copies = if self.faults.duplicate { 2 } else { 1 };
            for _ in 0..copies {
                let jitter = if self.faults.jitter.is_zero() {
                    Duration::ZERO
                } else {
                    let ns = self.faults.jitter.as_nanos() as u64;
                    Duration::from_nanos(self.rng.random_range(0..=ns))
                };
                out.push_back((fr, now + self.faults.delay + jitter));
            }
        }
    }
}
