//! How each field type is written on the wire and described to rosidl (type ids for RIHS01).
//!
//! Every field of a message implements [`CdrField`]. Sequences and fixed arrays are generic over
//! the element type; the element decides how a run of itself is copied, so `uint8[]` image data
//! is one `memcpy` while nested structs are visited one by one.

use crate::cdr::{CdrError, CdrReader, CdrWriter};
use crate::types::{DefinitionMap, FieldType, IndividualTypeDescription};
use std::collections::BTreeMap;

/// rosidl `FieldType` ids (type_description_interfaces/msg/FieldType.msg).
pub mod type_id {
    /// nested message
    pub const NESTED_TYPE: u8 = 1;
    /// int8
    pub const INT8: u8 = 2;
    /// uint8
    pub const UINT8: u8 = 3;
    /// int16
    pub const INT16: u8 = 4;
    /// uint16
    pub const UINT16: u8 = 5;
    /// int32
    pub const INT32: u8 = 6;
    /// uint32
    pub const UINT32: u8 = 7;
    /// int64
    pub const INT64: u8 = 8;
    /// uint64
    pub const UINT64: u8 = 9;
    /// float32
    pub const FLOAT32: u8 = 10;
    /// float64
    pub const FLOAT64: u8 = 11;
    /// bool
    pub const BOOLEAN: u8 = 15;
    /// byte (octet)
    pub const BYTE: u8 = 16;
    /// string
    pub const STRING: u8 = 17;
    /// offset added for `T[N]`
    pub const ARRAY_OFFSET: u8 = 48;
    /// offset added for `T[]`
    pub const UNBOUNDED_SEQUENCE_OFFSET: u8 = 144;
}

/// The ROS `byte` type (IDL `octet`): one unsigned byte whose type id differs from `uint8`,
/// which matters for type hashes (diagnostic_msgs/DiagnosticStatus.level is a `byte`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Octet(pub u8);

/// A value that can be a message field.
pub trait CdrField: Sized {
    /// The least number of wire bytes one element can take (bounds sequence allocations).
    const MIN_WIRE_BYTES: usize;
    /// Serialize.
    fn write(&self, w: &mut CdrWriter);
    /// Deserialize; `what` names the field for error messages.
    fn read(r: &mut CdrReader<'_>, what: &'static str) -> Result<Self, CdrError>;
    /// The rosidl field type of a field holding `Self`.
    fn field_type() -> FieldType;
    /// How the type is spelled in a `.msg` file (`uint8`, `string`, `std_msgs/Header`, `float64[9]`).
    fn msg_type() -> String;
    /// Add the descriptions of every nested message type reachable from `Self`.
    fn collect_referenced(_out: &mut BTreeMap<&'static str, IndividualTypeDescription>) {}
    /// Names of the nested message types used directly (for `ros2msg` dependency text).
    fn direct_dependencies(_out: &mut Vec<&'static str>) {}
    /// Add the `.msg` definition texts of every nested message type reachable from `Self`.
    fn collect_definitions(_out: &mut DefinitionMap) {}
    /// Serialize a run of elements (the sequence prefix is already written).
    fn write_run(items: &[Self], w: &mut CdrWriter) {
        for item in items {
            item.write(w);
        }
    }
    /// Deserialize a run of `n` elements; `n` was already bounded by the caller.
    fn read_run(r: &mut CdrReader<'_>, n: usize, what: &'static str) -> Result<Vec<Self>, CdrError> {
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            out.push(Self::read(r, what)?);
        }
        Ok(out)
    }
}

fn primitive(id: u8) -> FieldType {
    FieldType { type_id: id, capacity: 0, string_capacity: 0, nested_type_name: String::new() }
}

macro_rules! impl_numeric {
    ($t:ty, $id:expr, $name:literal, $size:literal, $raw:ty, $m:ident) => {
        impl CdrField for $t {
            const MIN_WIRE_BYTES: usize = $size;
            fn write(&self, w: &mut CdrWriter) {
                w.$m(<$raw>::from_le_bytes(self.to_le_bytes()));
            }
            fn read(r: &mut CdrReader<'_>, what: &'static str) -> Result<Self, CdrError> {
                Ok(<$t>::from_le_bytes(r.$m(what)?.to_le_bytes()))
            }
            fn field_type() -> FieldType {
                primitive($id)
            }
            fn msg_type() -> String {
                $name.to_owned()
            }
            fn write_run(items: &[Self], w: &mut CdrWriter) {
                if let Some(first) = items.first() {
                    first.write(w);
                    // Elements after the first are naturally aligned: size == alignment.
                    for item in &items[1..] {
                        w.raw(&item.to_le_bytes());
                    }
                }
            }
            fn read_run(r: &mut CdrReader<'_>, n: usize, what: &'static str) -> Result<Vec<Self>, CdrError> {
                if n == 0 {
                    return Ok(Vec::new());
                }
                r.align_to($size, what)?;
                let bytes = r.raw(n * $size, what)?;
                Ok(bytes
                    .chunks_exact($size)
                    .map(|c| {
                        let mut a = [0u8; $size];
                        a.copy_from_slice(c);
                        <$t>::from_le_bytes(a)
                    })
                    .collect())
            }
        }
    };
}

impl_numeric!(i8, type_id::INT8, "int8", 1, u8, u8);
impl_numeric!(i16, type_id::INT16, "int16", 2, u16, u16);
impl_numeric!(u16, type_id::UINT16, "uint16", 2, u16, u16);
impl_numeric!(i32, type_id::INT32, "int32", 4, u32, u32);
impl_numeric!(u32, type_id::UINT32, "uint32", 4, u32, u32);
impl_numeric!(i64, type_id::INT64, "int64", 8, u64, u64);
impl_numeric!(u64, type_id::UINT64, "uint64", 8, u64, u64);
impl_numeric!(f32, type_id::FLOAT32, "float32", 4, u32, u32);
impl_numeric!(f64, type_id::FLOAT64, "float64", 8, u64, u64);

impl CdrField for u8 {
    const MIN_WIRE_BYTES: usize = 1;
    fn write(&self, w: &mut CdrWriter) {
        w.u8(*self);
    }
    fn read(r: &mut CdrReader<'_>, what: &'static str) -> Result<Self, CdrError> {
        r.u8(what)
    }
    fn field_type() -> FieldType {
        primitive(type_id::UINT8)
    }
    fn msg_type() -> String {
        "uint8".to_owned()
    }
    fn write_run(items: &[Self], w: &mut CdrWriter) {
        w.raw(items);
    }
    fn read_run(r: &mut CdrReader<'_>, n: usize, what: &'static str) -> Result<Vec<Self>, CdrError> {
        Ok(r.raw(n, what)?.to_vec())
    }
}

impl CdrField for Octet {
    const MIN_WIRE_BYTES: usize = 1;
    fn write(&self, w: &mut CdrWriter) {
        w.u8(self.0);
    }
    fn read(r: &mut CdrReader<'_>, what: &'static str) -> Result<Self, CdrError> {
        r.u8(what).map(Octet)
    }
    fn field_type() -> FieldType {
        primitive(type_id::BYTE)
    }
    fn msg_type() -> String {
        "byte".to_owned()
    }
}

impl CdrField for bool {
    const MIN_WIRE_BYTES: usize = 1;
    fn write(&self, w: &mut CdrWriter) {
        w.bool(*self);
    }
    fn read(r: &mut CdrReader<'_>, what: &'static str) -> Result<Self, CdrError> {
        r.bool(what)
    }
    fn field_type() -> FieldType {
        primitive(type_id::BOOLEAN)
    }
    fn msg_type() -> String {
        "bool".to_owned()
    }
}

impl CdrField for String {
    // length prefix + NUL
    const MIN_WIRE_BYTES: usize = 5;
    fn write(&self, w: &mut CdrWriter) {
        w.string(self);
    }
    fn read(r: &mut CdrReader<'_>, what: &'static str) -> Result<Self, CdrError> {
        r.string(what)
    }
    fn field_type() -> FieldType {
        primitive(type_id::STRING)
    }
    fn msg_type() -> String {
        "string".to_owned()
    }
}

impl<T: CdrField> CdrField for Vec<T> {
    const MIN_WIRE_BYTES: usize = 4;
    fn write(&self, w: &mut CdrWriter) {
        w.seq_len(self.len());
        T::write_run(self, w);
    }
    fn read(r: &mut CdrReader<'_>, what: &'static str) -> Result<Self, CdrError> {
        let n = r.seq_len(T::MIN_WIRE_BYTES, what)?;
        T::read_run(r, n, what)
    }
    fn field_type() -> FieldType {
        let mut t = T::field_type();
        t.type_id += type_id::UNBOUNDED_SEQUENCE_OFFSET;
        t
    }
    fn msg_type() -> String {
        format!("{}[]", T::msg_type())
    }
    fn collect_referenced(out: &mut BTreeMap<&'static str, IndividualTypeDescription>) {
        T::collect_referenced(out);
    }
    fn direct_dependencies(out: &mut Vec<&'static str>) {
        T::direct_dependencies(out);
    }
    fn collect_definitions(out: &mut DefinitionMap) {
        T::collect_definitions(out);
    }
}

impl<T: CdrField + Clone + std::fmt::Debug, const N: usize> CdrField for [T; N] {
    const MIN_WIRE_BYTES: usize = N * T::MIN_WIRE_BYTES;
    fn write(&self, w: &mut CdrWriter) {
        T::write_run(self, w);
    }
    fn read(r: &mut CdrReader<'_>, what: &'static str) -> Result<Self, CdrError> {
        let offset = r.offset();
        let items = T::read_run(r, N, what)?;
        items.try_into().map_err(|_| CdrError::InvalidValue {
            offset,
            what,
            reason: format!("expected exactly {N} elements"),
        })
    }
    fn field_type() -> FieldType {
        let mut t = T::field_type();
        t.type_id += type_id::ARRAY_OFFSET;
        t.capacity = N as u64;
        t
    }
    fn msg_type() -> String {
        format!("{}[{N}]", T::msg_type())
    }
    fn collect_referenced(out: &mut BTreeMap<&'static str, IndividualTypeDescription>) {
        T::collect_referenced(out);
    }
    fn direct_dependencies(out: &mut Vec<&'static str>) {
        T::direct_dependencies(out);
    }
    fn collect_definitions(out: &mut DefinitionMap) {
        T::collect_definitions(out);
    }
}
