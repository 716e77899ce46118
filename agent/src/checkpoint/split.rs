//! Any serde value as a JSON skeleton plus binary tensors, and back, exactly.
//!
//! [`split`] serialises a value the way `serde_json` would, except that every sequence of
//! at least [`MIN_TENSOR`] numbers of one primitive type (a `Vec<f32>` of weights, Adam's
//! moments, a queue of `u32` slots, ...) becomes a [`Tensor`] of little-endian bytes, and the
//! skeleton holds `{"$tensor": "<path>"}` in its place, the path naming where it sits
//! (`policy.Learned.online.0.values.3`). [`join`] reads the skeleton back with the tensors.
//! Going through serde keeps the checkpoint in step with whatever the snapshot types hold.
//!
//! Exactness: tensors are raw bits. In the skeleton, integers are JSON integers, finite
//! floats are JSON numbers (an `f32` widened to `f64`, which parses back to the same bits),
//! non-finite floats are the strings `"f32:7fc00000"` / `"f64:…"` of their bits, and 128-bit
//! integers (the PCG generators' states) decimal strings. Enums are tagged as in
//! `serde_json`: a unit variant is its name, any other `{"Variant": …}`.
//!
//! Limits: a map or struct whose only key is `$tensor` cannot be split (refused); map keys
//! must be strings, numbers or booleans.

use std::collections::HashMap;
use std::fmt::Display;

use safetensors::Dtype;
use serde::de::{self, DeserializeOwned, IntoDeserializer, Visitor};
use serde::ser::{self, Serialize};
use serde_json::{Map, Number, Value};

/// Sequences of at least this many numbers become tensors; shorter ones stay in the JSON.
pub const MIN_TENSOR: usize = 16;

const TENSOR_KEY: &str = "$tensor";

/// One numeric sequence taken out of the skeleton.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Where it sits in the value (dot-separated fields, keys and indices).
    pub name: String,
    /// The element type.
    pub dtype: Dtype,
    /// The elements, little-endian.
    pub data: Vec<u8>,
}

impl Tensor {
    /// Elements.
    pub fn len(&self) -> usize {
        self.data.len() / elem_size(self.dtype)
    }

    /// Whether it has no element.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

/// Bytes per element of the dtypes [`split`] writes.
pub fn elem_size(d: Dtype) -> usize {
    (d.bitsize() / 8).max(1)
}

/// Where [`join`] finds the tensors a skeleton refers to.
pub trait TensorSource {
    /// The dtype and bytes of the tensor `name`.
    fn tensor(&self, name: &str) -> Option<(Dtype, &[u8])>;
}

impl TensorSource for HashMap<String, Tensor> {
    fn tensor(&self, name: &str) -> Option<(Dtype, &[u8])> {
        self.get(name).map(|t| (t.dtype, t.data.as_slice()))
    }
}

/// A value that does not split or join.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Error(String);

impl ser::Error for Error {
    fn custom<T: Display>(msg: T) -> Self {
        Error(msg.to_string())
    }
}

impl de::Error for Error {
    fn custom<T: Display>(msg: T) -> Self {
        Error(msg.to_string())
    }
}

/// `value` as a JSON skeleton and the tensors taken out of it.
pub fn split<T: Serialize + ?Sized>(value: &T) -> Result<(Value, Vec<Tensor>), Error> {
    let mut tensors = Vec::new();
    let out = value.serialize(Ser {
        tensors: &mut tensors,
        prefix: "",
        seg: Seg::Root,
    })?;
    let mut names = std::collections::HashSet::new();
    for t in &tensors {
        if !names.insert(t.name.as_str()) {
            return Err(Error(format!(
                "two sequences have the same path `{}` (a map key with a dot?)",
                t.name
            )));
        }
    }
    Ok((out.into_value(), tensors))
}

/// The value a [`split`] skeleton and its tensors describe.
pub fn join<T: DeserializeOwned>(skeleton: &Value, tensors: &dyn TensorSource) -> Result<T, Error> {
    T::deserialize(De {
        v: skeleton,
        src: tensors,
    })
}

// ---------------------------------------------------------------------------------------
// Serialisation.

#[derive(Clone, Copy, Debug)]
enum Num {
    U8(u8),
    I8(i8),
    U16(u16),
    I16(i16),
    U32(u32),
    I32(i32),
    U64(u64),
    I64(i64),
    F32(f32),
    F64(f64),
}

impl Num {
    fn dtype(self) -> Dtype {
        match self {
            Num::U8(_) => Dtype::U8,
            Num::I8(_) => Dtype::I8,
            Num::U16(_) => Dtype::U16,
            Num::I16(_) => Dtype::I16,
            Num::U32(_) => Dtype::U32,
            Num::I32(_) => Dtype::I32,
            Num::U64(_) => Dtype::U64,
            Num::I64(_) => Dtype::I64,
            Num::F32(_) => Dtype::F32,
            Num::F64(_) => Dtype::F64,
        }
    }

    fn push(self, out: &mut Vec<u8>) {
        match self {
            Num::U8(x) => out.push(x),
            Num::I8(x) => out.extend_from_slice(&x.to_le_bytes()),
            Num::U16(x) => out.extend_from_slice(&x.to_le_bytes()),
            Num::I16(x) => out.extend_from_slice(&x.to_le_bytes()),
            Num::U32(x) => out.extend_from_slice(&x.to_le_bytes()),
            Num::I32(x) => out.extend_from_slice(&x.to_le_bytes()),
            Num::U64(x) => out.extend_from_slice(&x.to_le_bytes()),
            Num::I64(x) => out.extend_from_slice(&x.to_le_bytes()),
            Num::F32(x) => out.extend_from_slice(&x.to_le_bytes()),
            Num::F64(x) => out.extend_from_slice(&x.to_le_bytes()),
        }
    }

    /// The element of type `d` in `b` (exactly one element's bytes).
    fn read(d: Dtype, b: &[u8]) -> Option<Num> {
        Some(match d {
            Dtype::U8 => Num::U8(b[0]),
            Dtype::I8 => Num::I8(i8::from_le_bytes(b.try_into().ok()?)),
            Dtype::U16 => Num::U16(u16::from_le_bytes(b.try_into().ok()?)),
            Dtype::I16 => Num::I16(i16::from_le_bytes(b.try_into().ok()?)),
            Dtype::U32 => Num::U32(u32::from_le_bytes(b.try_into().ok()?)),
            Dtype::I32 => Num::I32(i32::from_le_bytes(b.try_into().ok()?)),
            Dtype::U64 => Num::U64(u64::from_le_bytes(b.try_into().ok()?)),
            Dtype::I64 => Num::I64(i64::from_le_bytes(b.try_into().ok()?)),
            Dtype::F32 => Num::F32(f32::from_le_bytes(b.try_into().ok()?)),
            Dtype::F64 => Num::F64(f64::from_le_bytes(b.try_into().ok()?)),
            _ => return None,
        })
    }

    fn into_value(self) -> Value {
        match self {
            Num::U8(x) => x.into(),
            Num::I8(x) => x.into(),
            Num::U16(x) => x.into(),
            Num::I16(x) => x.into(),
            Num::U32(x) => x.into(),
            Num::I32(x) => x.into(),
            Num::U64(x) => x.into(),
            Num::I64(x) => x.into(),
            Num::F32(x) => Number::from_f64(f64::from(x))
                .map(Value::Number)
                .unwrap_or_else(|| Value::String(format!("f32:{:08x}", x.to_bits()))),
            Num::F64(x) => Number::from_f64(x)
                .map(Value::Number)
                .unwrap_or_else(|| Value::String(format!("f64:{:016x}", x.to_bits()))),
        }
    }
}

enum Out {
    Num(Num),
    Val(Value),
}

impl Out {
    fn into_value(self) -> Value {
        match self {
            Out::Num(n) => n.into_value(),
            Out::Val(v) => v,
        }
    }
}

/// The last segment of a path, rendered only when a compound needs its name.
#[derive(Clone, Copy)]
enum Seg<'a> {
    Root,
    Key(&'a str),
    Index(usize),
}

fn render(prefix: &str, seg: Seg) -> String {
    let last = match seg {
        Seg::Root => return prefix.to_string(),
        Seg::Key(k) => k.to_string(),
        Seg::Index(i) => i.to_string(),
    };
    if prefix.is_empty() {
        last
    } else {
        format!("{prefix}.{last}")
    }
}

struct Ser<'a> {
    tensors: &'a mut Vec<Tensor>,
    prefix: &'a str,
    seg: Seg<'a>,
}

impl<'a> Ser<'a> {
    fn path(&self) -> String {
        render(self.prefix, self.seg)
    }

    fn seq(self) -> SeqSer<'a> {
        let path = self.path();
        SeqSer {
            tensors: self.tensors,
            path,
            dtype: None,
            bytes: Vec::new(),
            vals: Vec::new(),
            index: 0,
        }
    }

    fn map(self) -> MapSer<'a> {
        let path = self.path();
        MapSer {
            tensors: self.tensors,
            path,
            map: Map::new(),
            key: None,
        }
    }
}

impl<'a> ser::Serializer for Ser<'a> {
    type Ok = Out;
    type Error = Error;
    type SerializeSeq = SeqSer<'a>;
    type SerializeTuple = SeqSer<'a>;
    type SerializeTupleStruct = SeqSer<'a>;
    type SerializeTupleVariant = Variant<SeqSer<'a>>;
    type SerializeMap = MapSer<'a>;
    type SerializeStruct = MapSer<'a>;
    type SerializeStructVariant = Variant<MapSer<'a>>;

    fn serialize_bool(self, v: bool) -> Result<Out, Error> {
        Ok(Out::Val(Value::Bool(v)))
    }
    fn serialize_i8(self, v: i8) -> Result<Out, Error> {
        Ok(Out::Num(Num::I8(v)))
    }
    fn serialize_i16(self, v: i16) -> Result<Out, Error> {
        Ok(Out::Num(Num::I16(v)))
    }
    fn serialize_i32(self, v: i32) -> Result<Out, Error> {
        Ok(Out::Num(Num::I32(v)))
    }
    fn serialize_i64(self, v: i64) -> Result<Out, Error> {
        Ok(Out::Num(Num::I64(v)))
    }
    fn serialize_i128(self, v: i128) -> Result<Out, Error> {
        Ok(Out::Val(Value::String(v.to_string())))
    }
    fn serialize_u8(self, v: u8) -> Result<Out, Error> {
        Ok(Out::Num(Num::U8(v)))
    }
    fn serialize_u16(self, v: u16) -> Result<Out, Error> {
        Ok(Out::Num(Num::U16(v)))
    }
    fn serialize_u32(self, v: u32) -> Result<Out, Error> {
        Ok(Out::Num(Num::U32(v)))
    }
    fn serialize_u64(self, v: u64) -> Result<Out, Error> {
        Ok(Out::Num(Num::U64(v)))
    }
    fn serialize_u128(self, v: u128) -> Result<Out, Error> {
        Ok(Out::Val(Value::String(v.to_string())))
    }
    fn serialize_f32(self, v: f32) -> Result<Out, Error> {
        Ok(Out::Num(Num::F32(v)))
    }
    fn serialize_f64(self, v: f64) -> Result<Out, Error> {
        Ok(Out::Num(Num::F64(v)))
    }
    fn serialize_char(self, v: char) -> Result<Out, Error> {
        Ok(Out::Val(Value::String(v.to_string())))
    }
    fn serialize_str(self, v: &str) -> Result<Out, Error> {
        Ok(Out::Val(Value::String(v.to_string())))
    }
    fn serialize_bytes(self, v: &[u8]) -> Result<Out, Error> {
        let mut seq = self.seq();
        seq.dtype = Some(Dtype::U8);
        seq.bytes = v.to_vec();
        ser::SerializeSeq::end(seq)
    }
    fn serialize_none(self) -> Result<Out, Error> {
        Ok(Out::Val(Value::Null))
    }
    fn serialize_some<T: Serialize + ?Sized>(self, value: &T) -> Result<Out, Error> {
        value.serialize(self)
    }
    fn serialize_unit(self) -> Result<Out, Error> {
        Ok(Out::Val(Value::Null))
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<Out, Error> {
        Ok(Out::Val(Value::Null))
    }
    fn serialize_unit_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
    ) -> Result<Out, Error> {
        Ok(Out::Val(Value::String(variant.to_string())))
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        value: &T,
    ) -> Result<Out, Error> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        value: &T,
    ) -> Result<Out, Error> {
        let path = self.path();
        let inner = value.serialize(Ser {
            tensors: self.tensors,
            prefix: &path,
            seg: Seg::Key(variant),
        })?;
        let mut m = Map::new();
        m.insert(variant.to_string(), inner.into_value());
        Ok(Out::Val(Value::Object(m)))
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<SeqSer<'a>, Error> {
        Ok(self.seq())
    }
    fn serialize_tuple(self, _: usize) -> Result<SeqSer<'a>, Error> {
        Ok(self.seq())
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<SeqSer<'a>, Error> {
        Ok(self.seq())
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Result<Variant<SeqSer<'a>>, Error> {
        let mut inner = self.seq();
        inner.path = render(&inner.path, Seg::Key(variant));
        Ok(Variant { variant, inner })
    }
    fn serialize_map(self, _: Option<usize>) -> Result<MapSer<'a>, Error> {
        Ok(self.map())
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<MapSer<'a>, Error> {
        Ok(self.map())
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Result<Variant<MapSer<'a>>, Error> {
        let mut inner = self.map();
        inner.path = render(&inner.path, Seg::Key(variant));
        Ok(Variant { variant, inner })
    }
}

struct SeqSer<'a> {
    tensors: &'a mut Vec<Tensor>,
    path: String,
    /// While every element so far is a number of one type: that type and the bytes.
    dtype: Option<Dtype>,
    bytes: Vec<u8>,
    /// Otherwise the elements as JSON.
    vals: Vec<Value>,
    index: usize,
}

impl SeqSer<'_> {
    fn push<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        let out = value.serialize(Ser {
            tensors: self.tensors,
            prefix: &self.path,
            seg: Seg::Index(self.index),
        })?;
        self.index += 1;
        match out {
            Out::Num(n) if self.vals.is_empty() && self.dtype.is_none_or(|d| d == n.dtype()) => {
                self.dtype = Some(n.dtype());
                n.push(&mut self.bytes);
            }
            other => {
                self.flush_numbers();
                self.vals.push(other.into_value());
            }
        }
        Ok(())
    }

    /// Move the numbers gathered so far into the JSON elements.
    fn flush_numbers(&mut self) {
        if let Some(d) = self.dtype.take() {
            let size = elem_size(d);
            for b in self.bytes.chunks_exact(size) {
                let n = Num::read(d, b).expect("a dtype this module wrote");
                self.vals.push(n.into_value());
            }
            self.bytes.clear();
        }
    }

    fn finish(mut self) -> Result<Out, Error> {
        if let Some(d) = self.dtype
            && self.bytes.len() / elem_size(d) >= MIN_TENSOR
        {
            let name = if self.path.is_empty() {
                "$root".to_string()
            } else {
                self.path
            };
            let mut m = Map::new();
            m.insert(TENSOR_KEY.to_string(), Value::String(name.clone()));
            self.tensors.push(Tensor {
                name,
                dtype: d,
                data: self.bytes,
            });
            return Ok(Out::Val(Value::Object(m)));
        }
        self.flush_numbers();
        Ok(Out::Val(Value::Array(self.vals)))
    }
}

impl ser::SerializeSeq for SeqSer<'_> {
    type Ok = Out;
    type Error = Error;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        self.push(value)
    }
    fn end(self) -> Result<Out, Error> {
        self.finish()
    }
}

impl ser::SerializeTuple for SeqSer<'_> {
    type Ok = Out;
    type Error = Error;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        self.push(value)
    }
    fn end(self) -> Result<Out, Error> {
        self.finish()
    }
}

impl ser::SerializeTupleStruct for SeqSer<'_> {
    type Ok = Out;
    type Error = Error;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        self.push(value)
    }
    fn end(self) -> Result<Out, Error> {
        self.finish()
    }
}

struct MapSer<'a> {
    tensors: &'a mut Vec<Tensor>,
    path: String,
    map: Map<String, Value>,
    key: Option<String>,
}

impl MapSer<'_> {
    fn insert<T: Serialize + ?Sized>(&mut self, key: String, value: &T) -> Result<(), Error> {
        let out = value.serialize(Ser {
            tensors: self.tensors,
            prefix: &self.path,
            seg: Seg::Key(&key),
        })?;
        self.map.insert(key, out.into_value());
        Ok(())
    }

    fn finish(self) -> Result<Out, Error> {
        if self.map.len() == 1 && self.map.contains_key(TENSOR_KEY) {
            return Err(Error(format!(
                "`{}`: a map whose only key is {TENSOR_KEY} cannot be checkpointed",
                self.path
            )));
        }
        Ok(Out::Val(Value::Object(self.map)))
    }
}

/// A map key as a string (strings, numbers and booleans only).
fn key_string<T: Serialize + ?Sized>(key: &T) -> Result<String, Error> {
    let mut scratch = Vec::new();
    let out = key.serialize(Ser {
        tensors: &mut scratch,
        prefix: "",
        seg: Seg::Root,
    })?;
    match out.into_value() {
        Value::String(s) => Ok(s),
        Value::Number(n) => Ok(n.to_string()),
        Value::Bool(b) => Ok(b.to_string()),
        other => Err(Error(format!(
            "map keys must be strings or numbers, not {other}"
        ))),
    }
}

impl ser::SerializeMap for MapSer<'_> {
    type Ok = Out;
    type Error = Error;
    fn serialize_key<T: Serialize + ?Sized>(&mut self, key: &T) -> Result<(), Error> {
        self.key = Some(key_string(key)?);
        Ok(())
    }
    fn serialize_value<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        let key = self
            .key
            .take()
            .ok_or_else(|| Error("a map value without its key".into()))?;
        self.insert(key, value)
    }
    fn end(self) -> Result<Out, Error> {
        self.finish()
    }
}

impl ser::SerializeStruct for MapSer<'_> {
    type Ok = Out;
    type Error = Error;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), Error> {
        self.insert(key.to_string(), value)
    }
    fn end(self) -> Result<Out, Error> {
        self.finish()
    }
}

/// A tuple or struct variant: `{"Variant": inner}`.
struct Variant<S> {
    variant: &'static str,
    inner: S,
}

impl Variant<()> {
    fn wrap(variant: &'static str, inner: Out) -> Out {
        let mut m = Map::new();
        m.insert(variant.to_string(), inner.into_value());
        Out::Val(Value::Object(m))
    }
}

impl ser::SerializeTupleVariant for Variant<SeqSer<'_>> {
    type Ok = Out;
    type Error = Error;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        self.inner.push(value)
    }
    fn end(self) -> Result<Out, Error> {
        Ok(Variant::wrap(self.variant, self.inner.finish()?))
    }
}

impl ser::SerializeStructVariant for Variant<MapSer<'_>> {
    type Ok = Out;
    type Error = Error;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), Error> {
        self.inner.insert(key.to_string(), value)
    }
    fn end(self) -> Result<Out, Error> {
        Ok(Variant::wrap(self.variant, self.inner.finish()?))
    }
}

// ---------------------------------------------------------------------------------------
// Deserialisation.

fn tensor_ref(m: &Map<String, Value>) -> Option<&str> {
    match (m.len(), m.get(TENSOR_KEY)) {
        (1, Some(Value::String(name))) => Some(name),
        _ => None,
    }
}

/// A float written as its bits (`f32:7fc00000`, `f64:…`).
fn float_bits(s: &str) -> Option<Num> {
    if let Some(h) = s.strip_prefix("f32:") {
        return u32::from_str_radix(h, 16)
            .ok()
            .map(|b| Num::F32(f32::from_bits(b)));
    }
    let h = s.strip_prefix("f64:")?;
    u64::from_str_radix(h, 16)
        .ok()
        .map(|b| Num::F64(f64::from_bits(b)))
}

#[derive(Clone, Copy)]
struct De<'a> {
    v: &'a Value,
    src: &'a dyn TensorSource,
}

impl<'a> De<'a> {
    fn tensor(&self, name: &str) -> Result<TensorSeq<'a>, Error> {
        let (dtype, data) = self
            .src
            .tensor(name)
            .ok_or_else(|| Error(format!("tensor `{name}` is missing")))?;
        let size = elem_size(dtype);
        if Num::read(dtype, &vec![0u8; size]).is_none() || data.len() % size != 0 {
            return Err(Error(format!(
                "tensor `{name}`: {dtype:?} with {} bytes cannot be read",
                data.len()
            )));
        }
        Ok(TensorSeq {
            dtype,
            size,
            data,
            pos: 0,
        })
    }
}

impl<'de> de::Deserializer<'de> for De<'_> {
    type Error = Error;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        match self.v {
            Value::Null => visitor.visit_unit(),
            Value::Bool(b) => visitor.visit_bool(*b),
            Value::Number(n) => {
                if let Some(u) = n.as_u64() {
                    visitor.visit_u64(u)
                } else if let Some(i) = n.as_i64() {
                    visitor.visit_i64(i)
                } else {
                    visitor.visit_f64(n.as_f64().unwrap_or(f64::NAN))
                }
            }
            Value::String(s) => visitor.visit_str(s),
            Value::Array(a) => visitor.visit_seq(SeqDe {
                it: a.iter(),
                src: self.src,
            }),
            Value::Object(m) => match tensor_ref(m) {
                Some(name) => visitor.visit_seq(self.tensor(name)?),
                None => visitor.visit_map(MapDe {
                    it: m.iter(),
                    value: None,
                    src: self.src,
                }),
            },
        }
    }

    fn deserialize_f32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        match self.v {
            Value::Number(n) => visitor.visit_f32(n.as_f64().unwrap_or(f64::NAN) as f32),
            Value::String(s) => match float_bits(s) {
                Some(Num::F32(x)) => visitor.visit_f32(x),
                Some(Num::F64(x)) => visitor.visit_f32(x as f32),
                _ => self.deserialize_any(visitor),
            },
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_f64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        match self.v {
            Value::String(s) => match float_bits(s) {
                Some(Num::F32(x)) => visitor.visit_f64(f64::from(x)),
                Some(Num::F64(x)) => visitor.visit_f64(x),
                _ => self.deserialize_any(visitor),
            },
            Value::Number(n) => visitor.visit_f64(n.as_f64().unwrap_or(f64::NAN)),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_u128<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        match self.v {
            Value::String(s) => visitor.visit_u128(
                s.parse()
                    .map_err(|_| Error(format!("`{s}` is not a 128-bit unsigned integer")))?,
            ),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_i128<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        match self.v {
            Value::String(s) => visitor.visit_i128(
                s.parse()
                    .map_err(|_| Error(format!("`{s}` is not a 128-bit integer")))?,
            ),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        match self.v {
            Value::Null => visitor.visit_none(),
            _ => visitor.visit_some(self),
        }
    }

    fn deserialize_unit<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        match self.v {
            Value::Null => visitor.visit_unit(),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        visitor: V,
    ) -> Result<V::Value, Error> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _: &'static str,
        _: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Error> {
        match self.v {
            Value::String(s) => {
                let d: de::value::StrDeserializer<'_, Error> = s.as_str().into_deserializer();
                visitor.visit_enum(d)
            }
            Value::Object(m) if m.len() == 1 => {
                let (name, value) = m.iter().next().expect("one entry");
                visitor.visit_enum(EnumDe {
                    name,
                    value,
                    src: self.src,
                })
            }
            other => Err(Error(format!(
                "expected an enum variant (a string or a one-key object), found {other}"
            ))),
        }
    }

    fn deserialize_bytes<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        if let Value::Object(m) = self.v
            && let Some(name) = tensor_ref(m)
        {
            let t = self.tensor(name)?;
            if t.dtype == Dtype::U8 {
                return visitor.visit_bytes(t.data);
            }
        }
        self.deserialize_any(visitor)
    }

    fn deserialize_byte_buf<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        self.deserialize_bytes(visitor)
    }

    fn deserialize_ignored_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        visitor.visit_unit()
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 u8 u16 u32 u64 char str string seq tuple tuple_struct map struct
        identifier unit_struct
    }
}

struct SeqDe<'a> {
    it: std::slice::Iter<'a, Value>,
    src: &'a dyn TensorSource,
}

impl<'de> de::SeqAccess<'de> for SeqDe<'_> {
    type Error = Error;
    fn next_element_seed<T: de::DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, Error> {
        match self.it.next() {
            Some(v) => seed.deserialize(De { v, src: self.src }).map(Some),
            None => Ok(None),
        }
    }
    fn size_hint(&self) -> Option<usize> {
        Some(self.it.len())
    }
}

struct TensorSeq<'a> {
    dtype: Dtype,
    size: usize,
    data: &'a [u8],
    pos: usize,
}

impl<'de> de::SeqAccess<'de> for TensorSeq<'_> {
    type Error = Error;
    fn next_element_seed<T: de::DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, Error> {
        let Some(b) = self.data.get(self.pos..self.pos + self.size) else {
            return Ok(None);
        };
        self.pos += self.size;
        let n = Num::read(self.dtype, b).expect("checked when the tensor was opened");
        seed.deserialize(NumDe(n)).map(Some)
    }
    fn size_hint(&self) -> Option<usize> {
        Some((self.data.len() - self.pos) / self.size)
    }
}

struct NumDe(Num);

impl<'de> de::Deserializer<'de> for NumDe {
    type Error = Error;
    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        match self.0 {
            Num::U8(x) => visitor.visit_u8(x),
            Num::I8(x) => visitor.visit_i8(x),
            Num::U16(x) => visitor.visit_u16(x),
            Num::I16(x) => visitor.visit_i16(x),
            Num::U32(x) => visitor.visit_u32(x),
            Num::I32(x) => visitor.visit_i32(x),
            Num::U64(x) => visitor.visit_u64(x),
            Num::I64(x) => visitor.visit_i64(x),
            Num::F32(x) => visitor.visit_f32(x),
            Num::F64(x) => visitor.visit_f64(x),
        }
    }
    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map struct enum
        identifier ignored_any
    }
}

struct MapDe<'a> {
    it: serde_json::map::Iter<'a>,
    value: Option<&'a Value>,
    src: &'a dyn TensorSource,
}

impl<'de> de::MapAccess<'de> for MapDe<'_> {
    type Error = Error;
    fn next_key_seed<K: de::DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, Error> {
        match self.it.next() {
            Some((k, v)) => {
                self.value = Some(v);
                seed.deserialize(KeyDe(k)).map(Some)
            }
            None => Ok(None),
        }
    }
    fn next_value_seed<V: de::DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, Error> {
        let v = self
            .value
            .take()
            .ok_or_else(|| Error("a map value without its key".into()))?;
        seed.deserialize(De { v, src: self.src })
    }
    fn size_hint(&self) -> Option<usize> {
        Some(self.it.len())
    }
}

/// A map key: a string, parsed when a number or a boolean is wanted.
struct KeyDe<'a>(&'a str);

macro_rules! parse_key {
    ($($method:ident => $visit:ident),* $(,)?) => {$(
        fn $method<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
            match self.0.parse() {
                Ok(x) => visitor.$visit(x),
                Err(_) => Err(Error(format!("map key `{}` is not a {}", self.0, stringify!($visit)))),
            }
        }
    )*};
}

impl<'de> de::Deserializer<'de> for KeyDe<'_> {
    type Error = Error;
    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        visitor.visit_str(self.0)
    }
    parse_key! {
        deserialize_bool => visit_bool,
        deserialize_i8 => visit_i8,
        deserialize_i16 => visit_i16,
        deserialize_i32 => visit_i32,
        deserialize_i64 => visit_i64,
        deserialize_u8 => visit_u8,
        deserialize_u16 => visit_u16,
        deserialize_u32 => visit_u32,
        deserialize_u64 => visit_u64,
    }
    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        visitor: V,
    ) -> Result<V::Value, Error> {
        visitor.visit_newtype_struct(self)
    }
    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _: &'static str,
        _: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Error> {
        let d: de::value::StrDeserializer<'_, Error> = self.0.into_deserializer();
        visitor.visit_enum(d)
    }
    serde::forward_to_deserialize_any! {
        i128 u128 f32 f64 char str string bytes byte_buf option unit unit_struct seq tuple
        tuple_struct map struct identifier ignored_any
    }
}

struct EnumDe<'a> {
    name: &'a str,
    value: &'a Value,
    src: &'a dyn TensorSource,
}

impl<'de, 'a> de::EnumAccess<'de> for EnumDe<'a> {
    type Error = Error;
    type Variant = De<'a>;
    fn variant_seed<V: de::DeserializeSeed<'de>>(
        self,
        seed: V,
    ) -> Result<(V::Value, De<'a>), Error> {
        let v = seed.deserialize(KeyDe(self.name))?;
        Ok((
            v,
            De {
                v: self.value,
                src: self.src,
            },
        ))
    }
}

impl<'de> de::VariantAccess<'de> for De<'_> {
    type Error = Error;
    fn unit_variant(self) -> Result<(), Error> {
        match self.v {
            Value::Null => Ok(()),
            other => Err(Error(format!("a unit variant with a value: {other}"))),
        }
    }
    fn newtype_variant_seed<T: de::DeserializeSeed<'de>>(self, seed: T) -> Result<T::Value, Error> {
        seed.deserialize(self)
    }
    fn tuple_variant<V: Visitor<'de>>(self, _: usize, visitor: V) -> Result<V::Value, Error> {
        de::Deserializer::deserialize_seq(self, visitor)
    }
    fn struct_variant<V: Visitor<'de>>(
        self,
        _: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Error> {
        de::Deserializer::deserialize_map(self, visitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::{Deserialize, Serialize};
    use std::collections::{BTreeMap, VecDeque};

    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    enum Kind {
        Unit,
        New(Box<Inner>),
        Tuple(u8, f32),
        Struct { a: Vec<i64> },
    }

    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    struct Inner {
        weights: Vec<Vec<f32>>,
        frames: Vec<u8>,
        queue: VecDeque<u32>,
        short: Vec<f32>,
        mixed: Vec<Option<f64>>,
        rng: u128,
        signed: i128,
    }

    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Outer {
        name: String,
        kinds: Vec<Kind>,
        by_index: BTreeMap<u64, String>,
        loss: Option<f32>,
        nan: f32,
        inf: f64,
        neg_zero: f32,
        unit: (),
        pair: (u16, bool),
    }

    fn sample() -> Outer {
        let inner = Inner {
            weights: vec![
                (0..40).map(|i| i as f32 * 0.1 - 1.7).collect(),
                vec![f32::NAN, -0.0, f32::MIN_POSITIVE, f32::MAX, 1e-45],
            ],
            frames: (0..=255).collect(),
            queue: (7..100).collect(),
            short: vec![0.1, 0.2],
            mixed: vec![Some(1.5), None, Some(f64::NEG_INFINITY)],
            rng: u128::MAX - 12345,
            signed: i128::MIN + 1,
        };
        Outer {
            name: "run".into(),
            kinds: vec![
                Kind::Unit,
                Kind::New(Box::new(inner)),
                Kind::Tuple(3, 0.3),
                Kind::Struct {
                    a: (-20..20).collect(),
                },
            ],
            by_index: [(3, "three".to_string()), (10, "ten".to_string())].into(),
            loss: Some(f32::NAN),
            nan: f32::from_bits(0x7fc0_0001),
            inf: f64::INFINITY,
            neg_zero: -0.0,
            unit: (),
            pair: (9, true),
        }
    }

    /// NaN != NaN: compare the split forms, where every float is written by its bits.
    fn bits(o: &Outer) -> String {
        format!("{:?}", split(o).unwrap())
    }

    #[test]
    fn round_trip_is_exact_and_long_number_runs_become_tensors() {
        let v = sample();
        let (skel, tensors) = split(&v).unwrap();
        let names: Vec<&str> = tensors.iter().map(|t| t.name.as_str()).collect();
        assert_eq!(
            names,
            vec![
                "kinds.1.New.weights.0",
                "kinds.1.New.frames",
                "kinds.1.New.queue",
                "kinds.3.Struct.a"
            ]
        );
        assert_eq!(tensors[1].dtype, Dtype::U8);
        assert_eq!(tensors[1].data.len(), 256);
        assert_eq!(tensors[2].dtype, Dtype::U32);
        // Short runs stay JSON; the second weight vector (5 values) too.
        assert_eq!(
            skel["kinds"][1]["New"]["short"].as_array().map(Vec::len),
            Some(2)
        );
        assert_eq!(
            skel["kinds"][1]["New"]["weights"][1]
                .as_array()
                .map(Vec::len),
            Some(5)
        );
        assert_eq!(
            skel["kinds"][1]["New"]["frames"]["$tensor"],
            "kinds.1.New.frames"
        );
        // Through text, as the checkpoint stores it.
        let text = serde_json::to_string(&skel).unwrap();
        let skel: Value = serde_json::from_str(&text).unwrap();
        let map: HashMap<String, Tensor> =
            tensors.into_iter().map(|t| (t.name.clone(), t)).collect();
        let back: Outer = join(&skel, &map).unwrap();
        assert_eq!(bits(&back), bits(&v));
        let Kind::New(inner) = &back.kinds[1] else {
            panic!("{back:?}")
        };
        let Kind::New(orig) = &v.kinds[1] else {
            unreachable!()
        };
        let b = |w: &[f32]| w.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(b(&inner.weights[0]), b(&orig.weights[0]));
        assert_eq!(b(&inner.weights[1]), b(&orig.weights[1]));
        assert_eq!(back.nan.to_bits(), 0x7fc0_0001);
        assert_eq!(back.neg_zero.to_bits(), (-0.0f32).to_bits());
        assert!(back.loss.unwrap().is_nan());
        assert_eq!((inner.rng, inner.signed), (orig.rng, orig.signed));
        assert_eq!(back.by_index, v.by_index);
        assert_eq!(back.kinds[2], v.kinds[2]);
        assert_eq!(back.kinds[3], v.kinds[3]);
    }

    #[test]
    fn missing_or_mistyped_tensors_are_errors() {
        let v = sample();
        let (skel, tensors) = split(&v).unwrap();
        let mut map: HashMap<String, Tensor> =
            tensors.into_iter().map(|t| (t.name.clone(), t)).collect();
        let frames = map.remove("kinds.1.New.frames").unwrap();
        let e = join::<Outer>(&skel, &map).unwrap_err().to_string();
        assert!(
            e.contains("kinds.1.New.frames") && e.contains("missing"),
            "{e}"
        );
        map.insert(
            "kinds.1.New.frames".into(),
            Tensor {
                dtype: Dtype::F32,
                data: vec![0; 16],
                ..frames
            },
        );
        assert!(join::<Outer>(&skel, &map).is_err());
    }

    #[test]
    fn a_map_that_looks_like_a_tensor_reference_is_refused() {
        let m: BTreeMap<String, String> = [(TENSOR_KEY.to_string(), "x".to_string())].into();
        assert!(split(&m).is_err());
    }
}
