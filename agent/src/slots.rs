//! [`SlotVec`]: a fixed-width, slot-indexed vector stored in copy-on-write chunks, so that a
//! clone (an undo snapshot of the replay buffer) costs one pointer per chunk and later
//! writes copy only the chunks they touch while a clone still holds them.
//!
//! # Serialisation
//! A `SlotVec` serialises its chunks as data, except inside [`with_chunk_codec`]: there each
//! chunk goes to the [`ChunkCodec`] and only its id is written, so a checkpoint stores a
//! chunk shared by the live buffer and its undo snapshots once, and reading it back shares
//! it again (one `Arc` per id).

use std::cell::RefCell;
use std::rc::Rc;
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

    /// Whether the two hold the same chunks, allocation for allocation (clones that
    /// neither has written to since, or vectors never written).
    pub fn shares_chunks_with(&self, other: &Self) -> bool {
        self.chunks.len() == other.chunks.len()
            && self
                .chunks
                .iter()
                .zip(&other.chunks)
                .all(|(a, b)| match (a, b) {
                    (Some(a), Some(b)) => Arc::ptr_eq(a, b),
                    (None, None) => true,
                    _ => false,
                })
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

/// Element types of a [`SlotVec`] that a [`ChunkCodec`] can take.
pub trait Elem: Clone + Default + Send + Sync + 'static {
    /// The chunk, type-erased.
    fn wrap(chunk: Arc<Vec<Self>>) -> AnyChunk;
    /// The chunk, if it holds this type.
    fn unwrap(chunk: AnyChunk) -> Option<Arc<Vec<Self>>>;
}

/// A chunk of any [`Elem`] type.
#[derive(Clone, Debug, PartialEq)]
pub enum AnyChunk {
    /// Bytes (frames, flags).
    U8(Arc<Vec<u8>>),
    /// Scalars, actions, rewards.
    F32(Arc<Vec<f32>>),
    /// Priorities.
    F64(Arc<Vec<f64>>),
}

impl AnyChunk {
    /// The address of the shared data: equal for clones of one chunk.
    pub fn addr(&self) -> usize {
        match self {
            AnyChunk::U8(a) => Arc::as_ptr(a) as usize,
            AnyChunk::F32(a) => Arc::as_ptr(a) as usize,
            AnyChunk::F64(a) => Arc::as_ptr(a) as usize,
        }
    }

    /// Elements.
    pub fn len(&self) -> usize {
        match self {
            AnyChunk::U8(a) => a.len(),
            AnyChunk::F32(a) => a.len(),
            AnyChunk::F64(a) => a.len(),
        }
    }

    /// Whether it has no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

macro_rules! elem {
    ($t:ty, $v:ident) => {
        impl Elem for $t {
            fn wrap(chunk: Arc<Vec<Self>>) -> AnyChunk {
                AnyChunk::$v(chunk)
            }
            fn unwrap(chunk: AnyChunk) -> Option<Arc<Vec<Self>>> {
                match chunk {
                    AnyChunk::$v(a) => Some(a),
                    _ => None,
                }
            }
        }
    };
}
elem!(u8, U8);
elem!(f32, F32);
elem!(f64, F64);

/// Where chunks go, and come from, inside [`with_chunk_codec`].
pub trait ChunkCodec {
    /// Store a chunk (or recognise one stored before) and return its id, at least 1.
    fn put(&mut self, chunk: AnyChunk) -> u64;
    /// The chunk with id `id`.
    fn get(&mut self, id: u64) -> Result<AnyChunk, String>;
}

thread_local! {
    static CODEC: RefCell<Option<Rc<RefCell<dyn ChunkCodec>>>> = const { RefCell::new(None) };
}

/// Run `f` (which serialises or deserialises values holding [`SlotVec`]s) with `codec`
/// taking the chunks: they are written and read by id. Nests; restores the previous codec
/// even if `f` panics.
pub fn with_chunk_codec<R>(codec: Rc<RefCell<dyn ChunkCodec>>, f: impl FnOnce() -> R) -> R {
    struct Restore(Option<Rc<RefCell<dyn ChunkCodec>>>);
    impl Drop for Restore {
        fn drop(&mut self) {
            let prev = self.0.take();
            CODEC.with(|c| *c.borrow_mut() = prev);
        }
    }
    let prev = CODEC.with(|c| c.borrow_mut().replace(codec));
    let _restore = Restore(prev);
    f()
}

fn codec() -> Option<Rc<RefCell<dyn ChunkCodec>>> {
    CODEC.with(|c| c.borrow().clone())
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

/// The form inside [`with_chunk_codec`]: chunk ids, 0 for a chunk never written.
#[derive(Serialize, Deserialize)]
struct SlotVecRefs {
    width: usize,
    per_chunk: usize,
    capacity: usize,
    chunk_ids: Vec<u64>,
}

impl<T: Serialize + Elem> Serialize for SlotVec<T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if let Some(codec) = codec() {
            let mut codec = codec.borrow_mut();
            let chunk_ids = self
                .chunks
                .iter()
                .map(|c| c.as_ref().map_or(0, |a| codec.put(T::wrap(a.clone()))))
                .collect();
            drop(codec);
            return SlotVecRefs {
                width: self.width,
                per_chunk: self.per_chunk,
                capacity: self.capacity,
                chunk_ids,
            }
            .serialize(s);
        }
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

impl<'de, T: Deserialize<'de> + Elem> Deserialize<'de> for SlotVec<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let fits = |per_chunk: usize, capacity: usize, chunks: usize| {
            if per_chunk == 0 || chunks != capacity.div_ceil(per_chunk) {
                return Err(D::Error::custom(
                    "slot vector: chunk table does not fit its capacity",
                ));
            }
            Ok(())
        };
        if let Some(codec) = codec() {
            let r = SlotVecRefs::deserialize(d)?;
            fits(r.per_chunk, r.capacity, r.chunk_ids.len())?;
            let mut v = SlotVec {
                width: r.width,
                per_chunk: r.per_chunk,
                capacity: r.capacity,
                chunks: vec![None; r.chunk_ids.len()],
            };
            let mut codec = codec.borrow_mut();
            for (c, &id) in r.chunk_ids.iter().enumerate() {
                if id == 0 {
                    continue;
                }
                let chunk = codec.get(id).map_err(D::Error::custom)?;
                let chunk = T::unwrap(chunk).ok_or_else(|| {
                    D::Error::custom(format!("slot vector: chunk {id} has the wrong type"))
                })?;
                if chunk.len() != v.chunk_len(c) {
                    return Err(D::Error::custom(format!(
                        "slot vector: chunk {id} has {} elements, its place holds {}",
                        chunk.len(),
                        v.chunk_len(c)
                    )));
                }
                v.chunks[c] = Some(chunk);
            }
            return Ok(v);
        }
        let r = SlotVecRepr::<T>::deserialize(d)?;
        fits(r.per_chunk, r.capacity, r.chunks.len())?;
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

    #[derive(Default)]
    struct Store {
        ids: std::collections::HashMap<usize, u64>,
        chunks: Vec<AnyChunk>,
    }

    impl ChunkCodec for Store {
        fn put(&mut self, chunk: AnyChunk) -> u64 {
            let n = self.chunks.len() as u64 + 1;
            *self.ids.entry(chunk.addr()).or_insert_with(|| {
                self.chunks.push(chunk);
                n
            })
        }
        fn get(&mut self, id: u64) -> Result<AnyChunk, String> {
            self.chunks
                .get(id as usize - 1)
                .cloned()
                .ok_or_else(|| format!("no chunk {id}"))
        }
    }

    #[test]
    fn a_codec_stores_shared_chunks_once_and_shares_them_again() {
        let mut a = SlotVec::<f32>::new(100_000, 1);
        a.set(5, &[1.5]);
        a.set(99_999, &[2.5]);
        let mut b = a.clone();
        b.set(5, &[3.5]);
        let store = Rc::new(RefCell::new(Store::default()));
        let json = with_chunk_codec(store.clone(), || serde_json::to_string(&(&a, &b))).unwrap();
        // Three distinct chunks: a's and b's first, and the last one they share.
        assert_eq!(store.borrow().chunks.len(), 3);
        assert!(json.len() < 200, "{json}");
        let (a2, b2): (SlotVec<f32>, SlotVec<f32>) =
            with_chunk_codec(store.clone(), || serde_json::from_str(&json)).unwrap();
        assert_eq!(
            (a2.get(5), b2.get(5), b2.get(99_999)),
            (&[1.5][..], &[3.5][..], &[2.5][..])
        );
        assert_eq!(a2, a);
        let last = a2.chunks.len() - 1;
        let shared = |x: &SlotVec<f32>| Arc::as_ptr(x.chunks[last].as_ref().unwrap());
        assert_eq!(shared(&a2), shared(&b2));
        // Outside the codec the data is written out.
        assert!(serde_json::to_string(&a).unwrap().contains("2.5"));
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
