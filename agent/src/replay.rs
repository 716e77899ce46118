//! The replay buffer: a ring of observation slots, each frame stored once, with
//! prioritised sampling (Schaul et al. 2016, proportional variant) and the paper's rule that
//! a new transition is drawn before any old one is drawn twice.
//!
//! # Layout
//! Slot `i` holds one observation (the u8 image frame, HWC as the vehicle sends it, and the
//! scalars) and, if the next slot holds its successor within the same episode, the
//! transition `i → i+1`: the action taken, the reward and the done flag. An episode of `n`
//! steps fills `n + 1` slots and yields `n` transitions, so each frame is stored once. The
//! ring overwrites its oldest slot; a transition never outlives its own slot, and since
//! slots are overwritten oldest first, it never outlives its next slot either.
//! `remember(obs, …, next, …)` continues the newest slot when `obs` equals it byte for byte
//! (the usual case within an episode) and starts a new chain otherwise.
//!
//! # Memory
//! Per slot: `c·h·w` bytes of frame + 4 bytes per scalar + 4 per action dimension + 4
//! (reward) + 1 (flags) + 8 (priority) + about 16 (sum-tree nodes, power-of-two rounded), in
//! all [`Replay::bytes_per_slot`]. At 3×64×64 with 2 scalars and 2 actions: 12,343 bytes, so
//! the default capacity of 20,000 slots takes about 247 MB when full (allocated as it fills,
//! in chunks of about 128 KB). A transition costs one slot, plus one slot per episode.
//!
//! # Sampling
//! Transitions never sampled wait in a FIFO queue and fill each batch first (the paper's
//! "infinite priority"). The rest of the batch is drawn, stratified, in proportion to
//! `p_i = (|δ_i| + ε)^α` from a [`SumTree`]. Importance-sampling weights are
//! `w_i = (N·P(i))^(−β)` with `N` the number of transitions in the tree and
//! `P(i) = p_i / Σp`; a never-sampled transition gets `w = 1` (it is drawn once, for certain,
//! as in uniform replay); the weights are then divided by the batch's largest weight.
//!
//! # Groups
//! An ensemble's members store the same transitions; [`Replay::push_group`] keeps their slot
//! data (frames, scalars, actions, rewards, flags) once, in shared chunks, while each member
//! keeps its own priorities, sum tree and never-sampled queue (about 34 bytes per slot).
//!
//! # Snapshots
//! [`Replay::snapshot`] clones the slot vectors, which are copy-on-write in chunks
//! ([`SlotVec`]): a snapshot costs a pointer table plus the chunks written while it lives,
//! plus the never-sampled queue (4 bytes per entry). The sum tree is not stored: restoring
//! rebuilds it from the leaves, bit-identically.

use std::collections::VecDeque;

use anyhow::{Result, ensure};
use rand::RngExt;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::slots::SlotVec;
use crate::sumtree::SumTree;

const FILLED: u8 = 1;
const HAS_TRANSITION: u8 = 2;
const DONE: u8 = 4;

/// The sizes of what one slot holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlotSpec {
    /// Bytes of the image frame (`c·h·w`; 0 without an image).
    pub frame_len: usize,
    /// Scalars of the observation.
    pub scalars: usize,
    /// Action dimensions.
    pub action_dim: usize,
}

/// The contents of a replay buffer without its sum tree (which is derived from the
/// priorities). Cloning it is cheap: see the module documentation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplaySnapshot {
    spec: SlotSpec,
    capacity: usize,
    frames: SlotVec<u8>,
    scalars: SlotVec<f32>,
    actions: SlotVec<f32>,
    rewards: SlotVec<f32>,
    flags: SlotVec<u8>,
    /// Priority of the transition starting at the slot; 0 if none or never sampled.
    priorities: SlotVec<f64>,
    /// Never-sampled transitions, oldest first.
    fresh: VecDeque<u32>,
    /// The next slot to write.
    head: usize,
    /// Slots written so far (saturates at capacity).
    filled: usize,
    /// The most recently written slot (a chain can continue from it).
    newest: Option<usize>,
    /// Transitions held.
    transitions: usize,
    /// Transitions in the sum tree (sampled at least once).
    in_tree: usize,
}

impl ReplaySnapshot {
    /// Bytes of slot data reachable from this snapshot, and the part only it holds (chunks
    /// the live buffer has since replaced), plus its fixed cost (pointer tables and queue).
    pub fn memory(&self) -> SnapshotMemory {
        let mut m = SnapshotMemory {
            fixed: self.fresh.len() * 4 + size_of::<Self>(),
            ..Default::default()
        };
        let mut add = |(all, own): (usize, usize), table: usize| {
            m.reachable += all;
            m.exclusive += own;
            m.fixed += table;
        };
        add(self.frames.bytes(), self.frames.table_bytes());
        add(self.scalars.bytes(), self.scalars.table_bytes());
        add(self.actions.bytes(), self.actions.table_bytes());
        add(self.rewards.bytes(), self.rewards.table_bytes());
        add(self.flags.bytes(), self.flags.table_bytes());
        add(self.priorities.bytes(), self.priorities.table_bytes());
        m
    }
}

/// What a replay snapshot costs in memory, in bytes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SnapshotMemory {
    /// Pointer tables, queue and counters: paid once per snapshot.
    pub fixed: usize,
    /// Slot data chunks reachable from the snapshot (mostly shared with the live buffer).
    pub reachable: usize,
    /// Chunks held by nothing else: the memory dropping the snapshot would free.
    pub exclusive: usize,
}

/// A batch drawn from the buffer.
#[derive(Clone, Debug, PartialEq)]
pub struct Sampled {
    /// Slots of the transitions' observations (the next observation is the following slot).
    pub slots: Vec<usize>,
    /// Importance-sampling weights, largest 1.
    pub weights: Vec<f32>,
    /// How many of the batch (its first entries) had never been sampled.
    pub fresh: usize,
}

/// The prioritised replay buffer (see the module documentation).
pub struct Replay {
    s: ReplaySnapshot,
    tree: SumTree,
    alpha: f64,
    eps: f64,
}

impl Replay {
    /// An empty buffer of `capacity` slots (≥ 2) with priority exponent `alpha` and
    /// priority offset `eps`.
    pub fn new(spec: SlotSpec, capacity: usize, alpha: f64, eps: f64) -> Result<Self> {
        ensure!(
            capacity >= 2,
            "the replay capacity must be at least 2 slots, not {capacity}"
        );
        ensure!(
            alpha >= 0.0 && eps > 0.0,
            "replay priorities need alpha >= 0 and eps > 0"
        );
        let s = ReplaySnapshot {
            spec,
            capacity,
            frames: SlotVec::new(capacity, spec.frame_len),
            scalars: SlotVec::new(capacity, spec.scalars),
            actions: SlotVec::new(capacity, spec.action_dim),
            rewards: SlotVec::new(capacity, 1),
            flags: SlotVec::new(capacity, 1),
            priorities: SlotVec::new(capacity, 1),
            fresh: VecDeque::new(),
            head: 0,
            filled: 0,
            newest: None,
            transitions: 0,
            in_tree: 0,
        };
        Ok(Self {
            s,
            tree: SumTree::new(capacity),
            alpha,
            eps,
        })
    }

    /// Bytes one slot costs when the buffer is full (see the module documentation).
    pub fn bytes_per_slot(spec: SlotSpec, capacity: usize) -> f64 {
        let tree = 16.0 * capacity.next_power_of_two() as f64 / capacity as f64;
        (spec.frame_len + 4 * spec.scalars + 4 * spec.action_dim + 4 + 1 + 8) as f64 + tree
    }

    /// The sizes of a slot.
    pub fn spec(&self) -> SlotSpec {
        self.s.spec
    }

    /// Slots.
    pub fn capacity(&self) -> usize {
        self.s.capacity
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.s.transitions
    }

    /// Whether there is no transition.
    pub fn is_empty(&self) -> bool {
        self.s.transitions == 0
    }

    /// Whether every slot has been written (from now on each write overwrites the oldest).
    pub fn is_full(&self) -> bool {
        self.s.filled == self.s.capacity
    }

    /// Transitions never sampled yet.
    pub fn fresh_len(&self) -> usize {
        self.s.fresh.len()
    }

    /// Store the transition `obs —action→ next` with its reward and done flag.
    pub fn push(
        &mut self,
        obs: (&[u8], &[f32]),
        action: &[f32],
        reward: f32,
        next: (&[u8], &[f32]),
        done: bool,
    ) -> Result<()> {
        self.check_sizes(obs, action, next)?;
        self.push_checked(obs, action, reward, next, done);
        Ok(())
    }

    /// Store the transition `obs —action→ next` in every buffer of `group`, buffers that hold
    /// the same transitions (an ensemble's members, [`crate::policy::LearnedPolicy`]),
    /// keeping one copy of the slot data: the first buffer writes it and the others share
    /// its chunks, while each keeps its own priorities, sum tree and never-sampled queue.
    /// Every buffer ends exactly as [`Replay::push`] on its own would leave it; the slot
    /// data (frames, scalars, actions, rewards, flags) is then held once for the group.
    pub fn push_group(
        group: &mut [&mut Replay],
        obs: (&[u8], &[f32]),
        action: &[f32],
        reward: f32,
        next: (&[u8], &[f32]),
        done: bool,
    ) -> Result<()> {
        let Some((lead, rest)) = group.split_first_mut() else {
            return Ok(());
        };
        lead.check_sizes(obs, action, next)?;
        let (a, capacity) = (&lead.s, lead.s.capacity);
        for r in rest.iter() {
            let b = &r.s;
            ensure!(
                (
                    b.spec,
                    b.capacity,
                    b.head,
                    b.filled,
                    b.newest,
                    b.transitions
                ) == (
                    a.spec,
                    a.capacity,
                    a.head,
                    a.filled,
                    a.newest,
                    a.transitions
                ),
                "replay: the buffers of a group must hold the same transitions"
            );
        }
        // The slots this push writes: the followers drop the transitions those slots lose
        // from their own priorities and queues now, while the slots still hold them.
        let head = lead.s.head;
        let continues = lead.continues(obs);
        let writes = if continues {
            vec![head]
        } else {
            vec![head, (head + 1) % capacity]
        };
        for r in rest.iter_mut() {
            let mut filled = r.s.filled;
            for &slot in &writes {
                if filled == capacity {
                    r.evict(slot);
                } else {
                    filled += 1;
                }
            }
            // Let go of the data so that the lead writes its chunks in place.
            r.release_data();
        }
        let s0 = lead.push_checked(obs, action, reward, next, done);
        for r in rest.iter_mut() {
            r.share_data(lead);
            r.s.priorities.set(s0, &[0.0]);
            r.s.fresh.push_back(s0 as u32);
        }
        Ok(())
    }

    /// Whether this buffer holds its slot data in the same chunks as `other` (as
    /// [`Replay::push_group`] leaves a group): then the data's memory is paid once.
    pub fn shares_data_with(&self, other: &Replay) -> bool {
        let (a, b) = (&self.s, &other.s);
        a.frames.shares_chunks_with(&b.frames)
            && a.scalars.shares_chunks_with(&b.scalars)
            && a.actions.shares_chunks_with(&b.actions)
            && a.rewards.shares_chunks_with(&b.rewards)
            && a.flags.shares_chunks_with(&b.flags)
    }

    /// Whether `obs` is the newest slot's observation (a push then continues its chain).
    fn continues(&self, obs: (&[u8], &[f32])) -> bool {
        matches!(self.s.newest,
            Some(n) if self.s.frames.get(n) == obs.0 && self.s.scalars.get(n) == obs.1)
    }

    /// Replace the slot data by empty vectors (the group's lead is about to write it).
    fn release_data(&mut self) {
        let (cap, spec) = (self.s.capacity, self.s.spec);
        self.s.frames = SlotVec::new(cap, spec.frame_len);
        self.s.scalars = SlotVec::new(cap, spec.scalars);
        self.s.actions = SlotVec::new(cap, spec.action_dim);
        self.s.rewards = SlotVec::new(cap, 1);
        self.s.flags = SlotVec::new(cap, 1);
    }

    /// Share `lead`'s slot data and the counters that describe it.
    fn share_data(&mut self, lead: &Replay) {
        let (d, l) = (&mut self.s, &lead.s);
        d.frames = l.frames.clone();
        d.scalars = l.scalars.clone();
        d.actions = l.actions.clone();
        d.rewards = l.rewards.clone();
        d.flags = l.flags.clone();
        (d.head, d.filled, d.newest, d.transitions) = (l.head, l.filled, l.newest, l.transitions);
    }

    fn check_sizes(
        &self,
        obs: (&[u8], &[f32]),
        action: &[f32],
        next: (&[u8], &[f32]),
    ) -> Result<()> {
        let spec = self.s.spec;
        for (what, got, want) in [
            ("image bytes", obs.0.len(), spec.frame_len),
            ("scalars", obs.1.len(), spec.scalars),
            ("next image bytes", next.0.len(), spec.frame_len),
            ("next scalars", next.1.len(), spec.scalars),
            ("action dimensions", action.len(), spec.action_dim),
        ] {
            ensure!(got == want, "replay: {got} {what}, expected {want}");
        }
        Ok(())
    }

    /// [`Replay::push`] after its size checks; returns the transition's slot.
    fn push_checked(
        &mut self,
        obs: (&[u8], &[f32]),
        action: &[f32],
        reward: f32,
        next: (&[u8], &[f32]),
        done: bool,
    ) -> usize {
        let s0 = match self.s.newest {
            Some(n) if self.continues(obs) => n,
            _ => self.write_obs(obs),
        };
        let s1 = self.write_obs(next);
        debug_assert_eq!(s1, (s0 + 1) % self.s.capacity);
        self.s.actions.set(s0, action);
        self.s.rewards.set(s0, &[reward]);
        let flags = FILLED | HAS_TRANSITION | if done { DONE } else { 0 };
        self.s.flags.set(s0, &[flags]);
        self.s.priorities.set(s0, &[0.0]);
        self.s.fresh.push_back(s0 as u32);
        self.s.transitions += 1;
        s0
    }

    fn write_obs(&mut self, (frame, scalars): (&[u8], &[f32])) -> usize {
        let slot = self.s.head;
        if self.s.filled == self.s.capacity {
            self.evict(slot);
        } else {
            self.s.filled += 1;
        }
        self.s.frames.set(slot, frame);
        self.s.scalars.set(slot, scalars);
        self.s.flags.set(slot, &[FILLED]);
        self.s.head = (slot + 1) % self.s.capacity;
        self.s.newest = Some(slot);
        slot
    }

    /// Drop the transition starting at `slot` (the oldest slot, about to be overwritten).
    fn evict(&mut self, slot: usize) {
        if self.s.flags.get(slot)[0] & HAS_TRANSITION == 0 {
            return;
        }
        self.s.transitions -= 1;
        if self.s.priorities.get(slot)[0] > 0.0 {
            self.s.in_tree -= 1;
            self.tree.set(slot, 0.0);
            self.s.priorities.set(slot, &[0.0]);
        } else {
            // Never sampled: the oldest transition is the oldest never-sampled one, at the
            // front of the queue.
            if self.s.fresh.front() == Some(&(slot as u32)) {
                self.s.fresh.pop_front();
            } else {
                self.s.fresh.retain(|&s| s as usize != slot);
            }
        }
    }

    /// Draw a batch of up to `batch` transitions: never-sampled ones first (oldest first),
    /// then in proportion to priority, with importance-sampling exponent `beta`. The batch is
    /// smaller than `batch` only when fewer transitions have ever been stored. `None` if the
    /// buffer is empty.
    pub fn sample(&mut self, batch: usize, beta: f64, rng: &mut Pcg64Mcg) -> Option<Sampled> {
        if self.s.transitions == 0 || batch == 0 {
            return None;
        }
        let mut slots = Vec::with_capacity(batch);
        let mut weights = Vec::with_capacity(batch);
        while slots.len() < batch {
            let Some(s) = self.s.fresh.pop_front() else {
                break;
            };
            slots.push(s as usize);
            weights.push(1.0f64);
        }
        let fresh = slots.len();
        let m = batch - fresh;
        let total = self.tree.total();
        if m > 0 && total > 0.0 {
            let seg = total / m as f64;
            let n = self.s.in_tree as f64;
            for j in 0..m {
                let u: f64 = rng.random();
                let mass = ((j as f64 + u) * seg).min(total);
                let slot = self.tree.find(mass).expect("a non-empty tree");
                let p = self.tree.get(slot) / total;
                slots.push(slot);
                weights.push((n * p).powf(-beta));
            }
        }
        let max = weights.iter().copied().fold(0.0f64, f64::max);
        let weights = weights.iter().map(|w| (w / max) as f32).collect();
        Some(Sampled {
            slots,
            weights,
            fresh,
        })
    }

    /// Set the priorities of sampled transitions from their TD errors: `(|δ| + ε)^α`.
    pub fn update_priorities(&mut self, slots: &[usize], td: &[f32]) {
        for (&slot, &d) in slots.iter().zip(td) {
            if self.s.flags.get(slot)[0] & HAS_TRANSITION == 0 {
                continue;
            }
            let d = if d.is_finite() {
                f64::from(d.abs())
            } else {
                0.0
            };
            let p = (d + self.eps).powf(self.alpha);
            if self.s.priorities.get(slot)[0] == 0.0 {
                self.s.in_tree += 1;
            }
            self.s.priorities.set(slot, &[p]);
            self.tree.set(slot, p);
        }
    }

    /// The priority of the transition at `slot` (0 if never sampled or none).
    pub fn priority(&self, slot: usize) -> f64 {
        self.tree.get(slot)
    }

    /// The observation frame at `slot` (HWC u8).
    pub fn frame(&self, slot: usize) -> &[u8] {
        self.s.frames.get(slot)
    }

    /// The observation scalars at `slot`.
    pub fn scalars(&self, slot: usize) -> &[f32] {
        self.s.scalars.get(slot)
    }

    /// The action of the transition starting at `slot`.
    pub fn action(&self, slot: usize) -> &[f32] {
        self.s.actions.get(slot)
    }

    /// The reward of the transition starting at `slot`.
    pub fn reward(&self, slot: usize) -> f32 {
        self.s.rewards.get(slot)[0]
    }

    /// Whether the transition starting at `slot` ended its episode in a terminal state.
    pub fn done(&self, slot: usize) -> bool {
        self.s.flags.get(slot)[0] & DONE != 0
    }

    /// The slot of the next observation of the transition starting at `slot`.
    pub fn next_slot(&self, slot: usize) -> usize {
        (slot + 1) % self.s.capacity
    }

    /// The buffer's whole state (cheap: see the module documentation).
    pub fn snapshot(&self) -> ReplaySnapshot {
        self.s.clone()
    }

    /// Go back to a snapshot of a buffer with the same slot sizes and capacity.
    pub fn restore(&mut self, snap: &ReplaySnapshot) -> Result<()> {
        ensure!(
            snap.spec == self.s.spec && snap.capacity == self.s.capacity,
            "the replay snapshot is for {:?} × {} slots, this buffer has {:?} × {}",
            snap.spec,
            snap.capacity,
            self.s.spec,
            self.s.capacity
        );
        self.s = snap.clone();
        let n = self.s.capacity;
        let pr = &self.s.priorities;
        self.tree = SumTree::from_leaves((0..n).map(|i| pr.try_get(i).map_or(0.0, |p| p[0])), n);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    const SPEC: SlotSpec = SlotSpec {
        frame_len: 4,
        scalars: 1,
        action_dim: 1,
    };

    fn frame(k: u32) -> [u8; 4] {
        k.to_le_bytes()
    }

    /// One episode of `n` steps starting at frame id `start`.
    fn episode(r: &mut Replay, start: u32, n: u32) {
        for k in start..start + n {
            let (a, b) = (frame(k), frame(k + 1));
            r.push(
                (&a, &[k as f32]),
                &[0.5],
                k as f32,
                (&b, &[k as f32 + 1.0]),
                k + 1 == start + n,
            )
            .unwrap();
        }
    }

    #[test]
    fn each_frame_is_stored_once_and_transitions_chain() {
        let mut r = Replay::new(SPEC, 10, 0.6, 1e-6).unwrap();
        episode(&mut r, 0, 3);
        episode(&mut r, 100, 2);
        // 3 + 1 and 2 + 1 slots.
        assert_eq!(r.len(), 5);
        assert_eq!(r.s.filled, 7);
        assert_eq!(r.frame(r.next_slot(0)), &frame(1));
        assert_eq!(r.reward(4), 100.0);
        assert!(r.done(2) && !r.done(1) && r.done(5));
    }

    #[test]
    fn wrapping_evicts_only_transitions_whose_frames_are_overwritten() {
        let mut r = Replay::new(SPEC, 5, 0.6, 1e-6).unwrap();
        episode(&mut r, 0, 4); // slots 0..=4, transitions at 0..=3
        episode(&mut r, 10, 1); // slots 0, 1: evicts transitions 0 and 1
        assert_eq!(r.len(), 3);
        let mut rng = Pcg64Mcg::seed_from_u64(0);
        let b = r.sample(10, 0.4, &mut rng).unwrap();
        assert_eq!(b.slots, vec![2, 3, 0]);
        for &s in &b.slots {
            let k = u32::from_le_bytes(r.frame(s).try_into().unwrap());
            let n = u32::from_le_bytes(r.frame(r.next_slot(s)).try_into().unwrap());
            assert_eq!(n, k + 1, "slot {s}");
            assert_eq!(r.reward(s), k as f32);
        }
    }

    #[test]
    fn new_transitions_are_drawn_before_any_is_drawn_twice() {
        let mut r = Replay::new(SPEC, 1000, 0.6, 1e-6).unwrap();
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        episode(&mut r, 0, 100);
        let mut seen = std::collections::HashMap::<usize, usize>::new();
        for round in 0..3 {
            let b = r.sample(16, 0.4, &mut rng).unwrap();
            // 100 fresh: the first six batches (96) are wholly fresh, the 7th has 4.
            assert_eq!(b.fresh, 16);
            assert!(b.weights.iter().all(|&w| w == 1.0), "round {round}");
            for &s in &b.slots {
                *seen.entry(s).or_default() += 1;
            }
            r.update_priorities(&b.slots, &[1.0; 16]);
        }
        // A new episode arrives mid-way: its transitions jump ahead of every re-draw.
        episode(&mut r, 500, 30);
        let mut drawn = vec![];
        for _ in 0..6 {
            let b = r.sample(16, 0.4, &mut rng).unwrap();
            for &s in &b.slots[..b.fresh] {
                assert!(
                    seen.insert(s, 1).is_none(),
                    "slot {s} drawn twice while fresh"
                );
            }
            drawn.push(b.fresh);
            r.update_priorities(&b.slots, &vec![1.0; b.slots.len()]);
        }
        // 100 − 48 + 30 = 82 fresh: 16, 16, 16, 16, 16, 2.
        assert_eq!(drawn, vec![16, 16, 16, 16, 16, 2]);
        assert_eq!(seen.len(), 130);
        assert_eq!(r.fresh_len(), 0);
    }

    #[test]
    fn old_transitions_are_drawn_in_proportion_to_priority() {
        let mut r = Replay::new(SPEC, 16, 1.0, 1e-9).unwrap();
        episode(&mut r, 0, 4);
        let mut rng = Pcg64Mcg::seed_from_u64(2);
        let b = r.sample(4, 0.5, &mut rng).unwrap();
        let td = [1.0, 2.0, 3.0, 4.0];
        r.update_priorities(&b.slots, &td);
        let mut counts = [0usize; 4];
        let rounds = 20_000;
        for _ in 0..rounds {
            let b = r.sample(5, 0.5, &mut rng).unwrap();
            assert_eq!(b.fresh, 0);
            // (N·P)^−β with N = 4, P = |δ|/10, divided by the batch's largest.
            let raw = |s: usize| (4.0 * f64::from(td[s]) / 10.0).powf(-0.5);
            let max = b.slots.iter().map(|&s| raw(s)).fold(0.0, f64::max);
            for (&s, &w) in b.slots.iter().zip(&b.weights) {
                counts[s] += 1;
                assert!(
                    (f64::from(w) - raw(s) / max).abs() < 1e-6,
                    "slot {s}: weight {w}"
                );
            }
        }
        let n = (rounds * 5) as f64;
        let chi2: f64 = (0..4)
            .map(|i| {
                let e = n * td[i] as f64 / 10.0;
                (counts[i] as f64 - e).powi(2) / e
            })
            .sum();
        // Stratified draws vary less than independent ones; 3 degrees of freedom, 99.9 %: 16.3.
        assert!(chi2 < 16.3, "chi2 {chi2}: {counts:?}");
    }

    #[test]
    fn importance_weights_are_normalised_by_the_batch_maximum() {
        let mut r = Replay::new(SPEC, 16, 1.0, 1e-9).unwrap();
        episode(&mut r, 0, 2);
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let b = r.sample(2, 1.0, &mut rng).unwrap();
        r.update_priorities(&b.slots, &[1.0, 3.0]);
        // One new transition (slot 3): weight 1 before normalisation; the old ones
        // (N·P)^−1 with N = 2, P = 1/4 and 3/4: 2 and 2/3.
        episode(&mut r, 50, 1);
        let b = r.sample(3, 1.0, &mut rng).unwrap();
        assert_eq!((b.fresh, b.slots[0]), (1, 3));
        let raw = |s: usize| match s {
            0 => 2.0,
            1 => 2.0 / 3.0,
            _ => 1.0,
        };
        let max = b.slots.iter().map(|&s| raw(s)).fold(0.0f64, f64::max);
        for (&s, &w) in b.slots.iter().zip(&b.weights) {
            assert!((f64::from(w) - raw(s) / max).abs() < 1e-6, "{b:?}");
        }
    }

    #[test]
    fn a_group_shares_one_copy_of_the_data_and_ends_as_separate_buffers_would() {
        let cap = 9;
        let mut alone: Vec<Replay> = (0..3)
            .map(|_| Replay::new(SPEC, cap, 0.6, 1e-6).unwrap())
            .collect();
        let mut shared: Vec<Replay> = (0..3)
            .map(|_| Replay::new(SPEC, cap, 0.6, 1e-6).unwrap())
            .collect();
        let mut rngs: Vec<Pcg64Mcg> = (0..6).map(|i| Pcg64Mcg::seed_from_u64(i % 3)).collect();
        // Episodes of 4, 1 and 6 steps, three times over: the ring of 9 wraps, within
        // episodes and between them, and each member samples and re-prioritises on its own.
        let mut k = 0u32;
        for round in 0..3u32 {
            for len in [4u32, 1, 6] {
                let start = 1000 * (round * 10 + len);
                for j in start..start + len {
                    let (a, b) = (frame(j), frame(j + 1));
                    let step = (
                        (&a[..], &[j as f32][..]),
                        [0.25],
                        j as f32,
                        (&b[..], &[j as f32 + 1.0][..]),
                        j + 1 == start + len,
                    );
                    for r in &mut alone {
                        r.push(step.0, &step.1, step.2, step.3, step.4).unwrap();
                    }
                    let mut group: Vec<&mut Replay> = shared.iter_mut().collect();
                    Replay::push_group(&mut group, step.0, &step.1, step.2, step.3, step.4)
                        .unwrap();
                }
                for (m, (a, s)) in alone.iter_mut().zip(&mut shared).enumerate() {
                    let n = 2 + m + k as usize % 3;
                    let ba = a.sample(n, 0.4, &mut rngs[m]).unwrap();
                    let bs = s.sample(n, 0.4, &mut rngs[m + 3]).unwrap();
                    assert_eq!(ba, bs, "member {m}, round {round}, episode of {len}");
                    let td: Vec<f32> = (0..ba.slots.len()).map(|i| (i + m) as f32 * 0.1).collect();
                    a.update_priorities(&ba.slots, &td);
                    s.update_priorities(&bs.slots, &td);
                }
                k += 1;
            }
        }
        for (m, (a, s)) in alone.iter().zip(&shared).enumerate() {
            assert_eq!(a.snapshot(), s.snapshot(), "member {m}");
            assert_eq!(a.tree, s.tree, "member {m}");
            assert!(!a.shares_data_with(&alone[0]) || m == 0);
            assert!(s.shares_data_with(&shared[0]), "member {m}");
        }
        // The members' priorities differ (their own draws and TD errors).
        assert_ne!(shared[1].snapshot(), shared[2].snapshot());
        // Each chunk of data is held by the three buffers, not copied.
        let (all, own) = shared[0].s.frames.bytes();
        assert!(all > 0 && own == 0, "{all} {own}");
        // A group whose buffers hold different transitions is refused.
        let mut other = Replay::new(SPEC, cap, 0.6, 1e-6).unwrap();
        let mut group: Vec<&mut Replay> = vec![&mut shared[0], &mut other];
        let (a, b) = (frame(1), frame(2));
        assert!(
            Replay::push_group(&mut group, (&a, &[0.0]), &[0.0], 0.0, (&b, &[0.0]), false).is_err()
        );
    }

    #[test]
    fn restore_rebuilds_the_same_buffer_and_tree() {
        let mut r = Replay::new(SPEC, 7, 0.6, 1e-6).unwrap();
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        episode(&mut r, 0, 3);
        let b = r.sample(2, 0.4, &mut rng).unwrap();
        r.update_priorities(&b.slots, &[0.3, 0.7]);
        let snap = r.snapshot();
        let tree = r.tree.clone();
        episode(&mut r, 20, 6); // wraps
        let b = r.sample(4, 0.4, &mut rng).unwrap();
        r.update_priorities(&b.slots, &[1.0, 2.0, 3.0, 4.0]);
        assert_ne!(r.snapshot(), snap);
        r.restore(&snap).unwrap();
        assert_eq!(r.snapshot(), snap);
        assert_eq!(r.tree, tree);
    }
}
