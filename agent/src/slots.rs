//! [`SlotVec`]: a fixed-width, slot-indexed vector stored in copy-on-write chunks, so that a
//! clone (an undo snapshot of the replay buffer) costs one pointer per chunk and later
//! writes copy only the chunks they touch while a clone still holds them.

use std::sync::Arc;

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Target chunk size in bytes: big enough that the pointer table stays small, small enough
/// that a copy-on-write costs little.
const CHUNK_BYTES: usize = 128 * 1024;

/// `capacity` slots of `width` elements each, in chunks of `per_chunk` slots, allocated
/// when first written. Unwritten slots read as `T::default()`.
#[derive(Clone, Debug)]
pub struct SlotVec<T> {
    width: usize,
    per_chunk: usize,
    capacity: usize,
    chunks: Vec<Option<Arc<Vec<T>>>>,
}

impl<T: Clone + Default> SlotVec<T> {
    /// `capacity` slots of `width` elements.
    pub fn new(capacity: usize, width: usize) -> Self {
        let slot_bytes = (width * size_of::<T>()).max(1);
        let per_chunk = (CHUNK_BYTES / slot_bytes).clamp(1, capacity.max(1));
        let n = capacity.div_ceil(per_chunk);
        Self {
            width,
            per_chunk,
            capacity,
            chunks: vec![None; n],
        }
    }

    /// Elements per slot.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Slots.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The slot's elements (defaults if never written).
    pub fn get(&self, slot: usize) -> &[T] {
        self.try_get(slot).expect("slot never written")
    }

    /// The slot's elements, or `None` if its chunk was never written.
    pub fn try_get(&self, slot: usize) -> Option<&[T]> {
        let (c, o) = self.locate(slot);
        self.chunks[c]
            .as_ref()
            .map(|chunk| &chunk[o..o + self.width])
    }

    /// Mutable access to the slot, copying its chunk first if a clone shares it.
    pub fn get_mut(&mut self, slot: usize) -> &mut [T] {
        let (c, o) = self.locate(slot);
        let len = self.chunk_len(c);
        let chunk = self.chunks[c].get_or_insert_with(|| Arc::new(vec![T::default(); len]));
        &mut Arc::make_mut(chunk)[o..o + self.width]
    }

    /// Overwrite the slot with `values` (`values.len() == width`).
    pub fn set(&mut self, slot: usize, values: &[T]) {
        self.get_mut(slot).clone_from_slice(values);
    }

    /// Bytes of element data in allocated chunks, and the part of it this vector holds
    /// alone (chunks no clone shares).
    pub fn bytes(&self) -> (usize, usize) {
        let mut all = 0;
        let mut own = 0;
        for chunk in self.chunks.iter().flatten() {
            let b = chunk.len() * size_of::<T>();
            all += b;
            if Arc::strong_count(chunk) == 1 {
                own += b;
            }
        }
        (all, own)
    }

    /// Bytes of the chunk pointer table.
    pub fn table_bytes(&self) -> usize {
        self.chunks.len() * size_of::<Option<Arc<Vec<T>>>>()
    }

    fn locate(&self, slot: usize) -> (usize, usize) {
        assert!(slot < self.capacity, "slot {slot} out of {}", self.capacity);
        (slot / self.per_chunk, (slot % self.per_chunk) * self.width)
    }

    fn chunk_len(&self, c: usize) -> usize {
        let slots = self.per_chunk.min(self.capacity - c * self.per_chunk);
        slots * self.width
    }
}

impl<T: PartialEq> PartialEq for SlotVec<T> {
    fn eq(&self, other: &Self) -> bool {
        self.width == other.width
            && self.capacity == other.capacity
            && self.per_chunk == other.per_chunk
            && self.chunks == other.chunks
    }
}

#[derive(Serialize, Deserialize)]
struct SlotVecRepr<T> {
    width: usize,
    per_chunk: usize,
    capacity: usize,
    chunks: Vec<Option<Vec<T>>>,
}

impl<T: Serialize + Clone> Serialize for SlotVec<T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        // Serialised through borrowed chunks: no copy of the data.
        #[derive(Serialize)]
        struct Borrowed<'a, T> {
            width: usize,
            per_chunk: usize,
            capacity: usize,
            chunks: Vec<Option<&'a [T]>>,
        }
        Borrowed {
            width: self.width,
            per_chunk: self.per_chunk,
            capacity: self.capacity,
            chunks: self
                .chunks
                .iter()
                .map(|c| c.as_deref().map(Vec::as_slice))
                .collect(),
        }
        .serialize(s)
    }
}

impl<'de, T: Deserialize<'de> + Clone + Default> Deserialize<'de> for SlotVec<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let r = SlotVecRepr::<T>::deserialize(d)?;
        if r.per_chunk == 0 || r.chunks.len() != r.capacity.div_ceil(r.per_chunk) {
            return Err(D::Error::custom(
                "slot vector: chunk table does not fit its capacity",
            ));
        }
        let mut v = SlotVec {
            width: r.width,
            per_chunk: r.per_chunk,
            capacity: r.capacity,
            chunks: vec![None; r.chunks.len()],
        };
        for (c, chunk) in r.chunks.into_iter().enumerate() {
            if let Some(chunk) = chunk {
                if chunk.len() != v.chunk_len(c) {
                    return Err(D::Error::custom(
                        "slot vector: a chunk has the wrong length",
                    ));
                }
                v.chunks[c] = Some(Arc::new(chunk));
            }
        }
        Ok(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clone_keeps_its_values_while_the_original_is_written() {
        let mut a = SlotVec::<u8>::new(100_000, 3);
        a.set(5, &[1, 2, 3]);
        a.set(50_000, &[7, 7, 7]);
        let snap = a.clone();
        a.set(5, &[9, 9, 9]);
        a.set(99_999, &[4, 4, 4]);
        assert_eq!(snap.get(5), &[1, 2, 3]);
        assert!(snap.try_get(99_999).is_none());
        assert_eq!(a.get(5), &[9, 9, 9]);
        assert_eq!(a.get(50_000), &[7, 7, 7]);
        // Only the chunk written after the clone was copied; the other is still shared.
        let (all, own) = a.bytes();
        let (snap_all, snap_own) = snap.bytes();
        assert_eq!(snap_all, 2 * snap_own, "{snap_own} of {snap_all}");
        assert!(own < all, "{own} of {all}");
    }

    #[test]
    fn serde_round_trip() {
        let mut a = SlotVec::<f32>::new(10, 2);
        a.set(3, &[1.5, -2.0]);
        let json = serde_json::to_string(&a).unwrap();
        let b: SlotVec<f32> = serde_json::from_str(&json).unwrap();
        assert_eq!(a, b);
    }
}
