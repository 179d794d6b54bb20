//! Config sections whose keys are the schema's: `[env.rewards]`, `[env.safety]`, `[env.events]`.
//!
//! `psc` hands most keys of these sections to the env without reading them, so they are written
//! nowhere in Rust: a [`schema_section!`] struct has a typed field for each key Rust reads and
//! carries every other key of its section in the schema (`config_schema.toml`) by name, in the
//! schema's order, as the value of its schema type ([`Value`]). A new key of such a section is its
//! schema entry alone (docs/contributing.md "Add a config key").
//!
//! Serde reads and writes the section as its derive would for the same fields in the schema's
//! order, each of the Rust type its schema type names ([`Kind`]): the same errors for an unknown,
//! missing, repeated or mistyped key (paths included, for `serde_path_to_error`), and the same
//! table or JSON object. A typed field must be of that type too ([`SectionValue`]); one that is
//! not, or a typed field the schema lacks, fails when the schema's defaults are typed, naming it.

use std::marker::PhantomData;
use std::sync::LazyLock;

use serde::de::{self, DeserializeSeed, MapAccess, SeqAccess, Visitor};
use serde::ser::{self, SerializeMap as _, SerializeStruct as _, SerializeTuple as _};
use serde::{Deserialize, Serialize};

use super::schema;

/// How a value of a schema type is read and held: the Rust type serde reads it as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `bool`: `bool`.
    Bool,
    /// `int`: `i64`.
    Int,
    /// `float`: `f64`.
    Float,
    /// `string`, `enum`: `String`.
    Str,
    /// `int[]`: `Vec<i64>`.
    Ints,
    /// `float[]`: `Vec<f64>`.
    Floats,
    /// `float[N]`: `[f64; N]`.
    FixedFloats(usize),
    /// `string[]`: `Vec<String>`.
    Strs,
    /// `float[3][]`: `Vec<[f64; 3]>`.
    Triples,
}

impl Kind {
    /// The kind of a schema type (`None`: a type the schema's parser does not know either).
    pub fn of(ty: &str) -> Option<Kind> {
        Some(match ty {
            "bool" => Kind::Bool,
            "int" => Kind::Int,
            "float" => Kind::Float,
            "string" | "enum" => Kind::Str,
            "int[]" => Kind::Ints,
            "float[]" => Kind::Floats,
            "string[]" => Kind::Strs,
            "float[3][]" => Kind::Triples,
            t => Kind::FixedFloats(t.strip_prefix("float[")?.strip_suffix(']')?.parse().ok()?),
        })
    }
}

/// A carried key's value, as its [`Kind`].
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Ints(Vec<i64>),
    Floats(Vec<f64>),
    /// `float[N]` (written as a tuple, as `[f64; N]` is).
    FixedFloats(Vec<f64>),
    Strs(Vec<String>),
    Triples(Vec<[f64; 3]>),
}

impl Serialize for Value {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Value::Bool(b) => b.serialize(s),
            Value::Int(i) => i.serialize(s),
            Value::Float(x) => x.serialize(s),
            Value::Str(t) => t.serialize(s),
            Value::Ints(v) => v.serialize(s),
            Value::Floats(v) => v.serialize(s),
            Value::FixedFloats(v) => {
                let mut t = s.serialize_tuple(v.len())?;
                for x in v {
                    t.serialize_element(x)?;
                }
                t.end()
            }
            Value::Strs(v) => v.serialize(s),
            Value::Triples(v) => v.serialize(s),
        }
    }
}

/// A value of `kind` read as its Rust type.
impl<'de> DeserializeSeed<'de> for Kind {
    type Value = Value;
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        Ok(match self {
            Kind::Bool => Value::Bool(bool::deserialize(d)?),
            Kind::Int => Value::Int(i64::deserialize(d)?),
            Kind::Float => Value::Float(f64::deserialize(d)?),
            Kind::Str => Value::Str(String::deserialize(d)?),
            Kind::Ints => Value::Ints(Vec::deserialize(d)?),
            Kind::Floats => Value::Floats(Vec::deserialize(d)?),
            Kind::FixedFloats(n) => Value::FixedFloats(d.deserialize_tuple(n, FixedFloats(n))?),
            Kind::Strs => Value::Strs(Vec::deserialize(d)?),
            Kind::Triples => Value::Triples(Vec::deserialize(d)?),
        })
    }
}

/// `float[N]` as serde reads `[f64; N]` (its texts included).
struct FixedFloats(usize);

impl<'de> Visitor<'de> for FixedFloats {
    type Value = Vec<f64>;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "an array of length {}", self.0)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<f64>, A::Error> {
        let mut out = Vec::with_capacity(self.0);
        for i in 0..self.0 {
            match seq.next_element()? {
                Some(x) => out.push(x),
                None => return Err(de::Error::invalid_length(i, &self)),
            }
        }
        Ok(out)
    }
}

/// The Rust type of a typed field: the type its key's [`Kind`] is read as.
pub trait SectionValue: Sized {
    /// The field's value from its key's (`None`: the key has another schema type).
    fn from_value(value: Value) -> Option<Self>;
    /// The key's value from the field's.
    fn to_value(&self) -> Value;
}

macro_rules! section_value {
    ($($ty:ty => $variant:ident;)*) => {$(
        impl SectionValue for $ty {
            fn from_value(value: Value) -> Option<Self> {
                match value {
                    Value::$variant(v) => Some(v),
                    _ => None,
                }
            }
            fn to_value(&self) -> Value {
                Value::$variant(self.clone())
            }
        }
    )*};
}

section_value! {
    bool => Bool;
    i64 => Int;
    f64 => Float;
    String => Str;
    Vec<i64> => Ints;
    Vec<f64> => Floats;
    Vec<String> => Strs;
    Vec<[f64; 3]> => Triples;
}

impl<const N: usize> SectionValue for [f64; N] {
    fn from_value(value: Value) -> Option<Self> {
        match value {
            Value::FixedFloats(v) => v.try_into().ok(),
            _ => None,
        }
    }
    fn to_value(&self) -> Value {
        Value::FixedFloats(self.to_vec())
    }
}

/// A section's keys in the schema's order, each with its kind.
#[derive(Debug)]
pub struct Layout {
    /// The key names (also serde's list of the expected fields).
    pub names: Vec<&'static str>,
    pub kinds: Vec<Kind>,
}

impl Layout {
    /// The keys of section `prefix` (`env.safety`) in the schema. A key of a type that has no
    /// [`Kind`] panics, naming it (the schema's types are fixed, and tested).
    pub fn of(prefix: &str) -> Layout {
        let schema: &'static schema::Schema = LazyLock::force(&schema::SCHEMA);
        let (names, kinds) = schema
            .keys
            .iter()
            .filter_map(|k| {
                let name = k.name.strip_prefix(prefix)?.strip_prefix('.')?;
                let kind = Kind::of(&k.ty).unwrap_or_else(|| {
                    panic!(
                        "{}: {} has type {}, which no Kind holds",
                        schema::SCHEMA_PATH,
                        k.name,
                        k.ty
                    )
                });
                (!name.contains('.')).then_some((name, kind))
            })
            .unzip();
        Layout { names, kinds }
    }
}

/// A section's values while it is typed: every key of its [`Layout`], in its order.
pub struct Values(Vec<(&'static str, Value)>);

impl Values {
    /// The value of the typed field `name`, as its type.
    pub fn take<T: SectionValue, E: de::Error>(
        &mut self,
        prefix: &str,
        name: &'static str,
    ) -> Result<T, E> {
        let Some(i) = self.0.iter().position(|(n, _)| *n == name) else {
            return Err(E::missing_field(name));
        };
        let (_, value) = self.0.remove(i);
        T::from_value(value).ok_or_else(|| {
            E::custom(format!(
                "{prefix}.{name}: the typed field is not of the Rust type its schema type is read \
                 as (cli/src/config/section.rs `Kind`)"
            ))
        })
    }

    /// The values no typed field took: the carried keys.
    pub fn rest(self) -> Vec<(&'static str, Value)> {
        self.0
    }
}

/// A section of [`schema_section!`]: its place in the schema, its typed fields and what it
/// carries. The serde impls are [`serialize`] and [`deserialize`].
pub trait SchemaSection: Sized {
    /// The section's dotted name (`env.safety`).
    const PREFIX: &'static str;
    /// The struct's name (serde's `deserialize_struct` and the texts of its errors).
    const NAME: &'static str;
    /// `Some(expecting)`: read as a map, and a wrong type is "expected {expecting}"; `None`: read
    /// as serde's derive reads a struct ("expected struct {NAME}", and also from an array of the
    /// values in the schema's order).
    const TABLE: Option<&'static str>;
    /// The keys, from the schema, built once.
    fn layout() -> &'static Layout;
    /// The section from every key's value (each present, in the layout's order).
    fn from_values<E: de::Error>(values: Values) -> Result<Self, E>;
    /// The value of key `name` if it is a typed field.
    fn typed_value(&self, name: &str) -> Option<Value>;
    /// The carried keys, by name in the schema's order.
    fn carried(&self) -> &[(&'static str, Value)];

    /// The value of carried key `name`.
    fn get(&self, name: &str) -> Option<&Value> {
        self.carried().iter().find(|(n, _)| *n == name).map(|(_, v)| v)
    }
}

/// Write `section` as its derive would: every key in the schema's order.
pub fn serialize<T: SchemaSection, S: serde::Serializer>(
    section: &T,
    s: S,
) -> Result<S::Ok, S::Error> {
    let names = &T::layout().names;
    let value = |name: &'static str| -> Result<Value, S::Error> {
        match section.typed_value(name) {
            Some(v) => Ok(v),
            None => section.get(name).cloned().ok_or_else(|| {
                ser::Error::custom(format!("{}.{name} has no value (a bug of psc)", T::PREFIX))
            }),
        }
    };
    if T::TABLE.is_some() {
        let mut map = s.serialize_map(Some(names.len()))?;
        for name in names {
            map.serialize_entry(name, &value(name)?)?;
        }
        map.end()
    } else {
        let mut out = s.serialize_struct(T::NAME, names.len())?;
        for name in names {
            out.serialize_field(name, &value(name)?)?;
        }
        out.end()
    }
}

/// Read a section as its derive would (see [`SchemaSection::TABLE`]).
pub fn deserialize<'de, T: SchemaSection, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<T, D::Error> {
    let visitor = Section::<T>(PhantomData);
    if T::TABLE.is_some() {
        d.deserialize_map(visitor)
    } else {
        d.deserialize_struct(T::NAME, T::layout().names.as_slice(), visitor)
    }
}

struct Section<T>(PhantomData<T>);

impl<'de, T: SchemaSection> Visitor<'de> for Section<T> {
    type Value = T;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        match T::TABLE {
            Some(text) => f.write_str(text),
            None => write!(f, "struct {}", T::NAME),
        }
    }

    // The values in the schema's order, as serde's derive reads a struct from an array.
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<T, A::Error> {
        if T::TABLE.is_some() {
            return Err(de::Error::invalid_type(de::Unexpected::Seq, &self));
        }
        let layout = T::layout();
        let expected = format!("struct {} with {} elements", T::NAME, layout.names.len());
        let mut values = Vec::with_capacity(layout.names.len());
        for (i, (name, kind)) in layout.names.iter().zip(&layout.kinds).enumerate() {
            let value = seq
                .next_element_seed(*kind)?
                .ok_or_else(|| de::Error::invalid_length(i, &expected.as_str()))?;
            values.push((*name, value));
        }
        T::from_values(Values(values))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<T, A::Error> {
        let layout = T::layout();
        let mut values: Vec<Option<Value>> = vec![None; layout.names.len()];
        while let Some(i) = map.next_key_seed(Key(layout))? {
            if values[i].is_some() {
                return Err(de::Error::duplicate_field(layout.names[i]));
            }
            values[i] = Some(map.next_value_seed(layout.kinds[i])?);
        }
        let values = layout
            .names
            .iter()
            .zip(values)
            .map(|(name, v)| v.map(|v| (*name, v)).ok_or_else(|| de::Error::missing_field(name)))
            .collect::<Result<_, _>>()?;
        T::from_values(Values(values))
    }
}

/// A key of a section as its index in the [`Layout`]; an unknown one is an error while the key
/// is read, as the derive's field identifier gives it (so the error's path names the key).
struct Key(&'static Layout);

impl<'de> DeserializeSeed<'de> for Key {
    type Value = usize;
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<usize, D::Error> {
        d.deserialize_identifier(self)
    }
}

impl<'de> Visitor<'de> for Key {
    type Value = usize;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("field identifier")
    }
    fn visit_str<E: de::Error>(self, name: &str) -> Result<usize, E> {
        let names = self.0.names.as_slice();
        names.iter().position(|k| *k == name).ok_or_else(|| E::unknown_field(name, names))
    }
}

/// A struct for the config section `$prefix` of the schema: the typed fields given (keys Rust
/// reads; each of its key's [`Kind`]'s type) and every other key of the section carried
/// ([`SchemaSection`]), with serde impls that read and write it in the schema's order. `table
/// "text"`: read as a map whose wrong type is "expected text"; without it, as serde's derive
/// reads a struct.
macro_rules! schema_section {
    (
        $(#[$meta:meta])*
        pub struct $name:ident($prefix:literal $(, table $table:literal)?) {
            $($(#[$fmeta:meta])* pub $field:ident: $ty:ty,)*
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, PartialEq)]
        pub struct $name {
            $($(#[$fmeta])* pub $field: $ty,)*
            /// The section's other keys, by name in the schema's order, each as its schema type.
            carried: Vec<(&'static str, $crate::config::section::Value)>,
        }

        impl $crate::config::section::SchemaSection for $name {
            const PREFIX: &'static str = $prefix;
            const NAME: &'static str = stringify!($name);
            const TABLE: Option<&'static str> = $crate::config::section::schema_section!(@table $($table)?);

            fn layout() -> &'static $crate::config::section::Layout {
                static LAYOUT: std::sync::LazyLock<$crate::config::section::Layout> =
                    std::sync::LazyLock::new(|| $crate::config::section::Layout::of($prefix));
                &LAYOUT
            }

            #[allow(unused_mut)]
            fn from_values<E: serde::de::Error>(
                mut values: $crate::config::section::Values,
            ) -> Result<Self, E> {
                Ok($name {
                    $($field: values.take($prefix, stringify!($field))?,)*
                    carried: values.rest(),
                })
            }

            fn typed_value(&self, name: &str) -> Option<$crate::config::section::Value> {
                $(if name == stringify!($field) {
                    return Some($crate::config::section::SectionValue::to_value(&self.$field));
                })*
                let _ = name;
                None
            }

            fn carried(&self) -> &[(&'static str, $crate::config::section::Value)] {
                &self.carried
            }
        }

        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                $crate::config::section::serialize(self, s)
            }
        }

        impl<'de> serde::Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                $crate::config::section::deserialize(d)
            }
        }
    };
    (@table) => { None };
    (@table $table:literal) => { Some($table) };
}

pub(crate) use schema_section;

#[cfg(test)]
mod tests {
    use super::*;

    /// Every type the schema uses has a kind, and every key's default reads as its kind.
    #[test]
    fn every_schema_type_is_carried() {
        for k in &schema::SCHEMA.keys {
            let kind = Kind::of(&k.ty).unwrap_or_else(|| panic!("{}: {}", k.name, k.ty));
            let value = kind.deserialize(k.default.clone()).expect(&k.name);
            assert_eq!(toml::Value::try_from(&value).expect("writes"), k.default, "{}", k.name);
        }
        assert_eq!(Kind::of("float[8]"), Some(Kind::FixedFloats(8)));
        assert_eq!(Kind::of("float[3][]"), Some(Kind::Triples));
        assert_eq!(Kind::of("table"), None);
    }

    /// A carried key's errors are those of a field of its kind's Rust type.
    #[test]
    fn a_carried_value_reads_as_its_rust_type() {
        #[derive(Deserialize)]
        struct Typed {
            #[allow(dead_code)]
            x: [f64; 2],
        }
        struct Carried;
        impl<'de> Deserialize<'de> for Carried {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                struct V;
                impl<'de> Visitor<'de> for V {
                    type Value = Carried;
                    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                        f.write_str("struct Typed")
                    }
                    fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Carried, A::Error> {
                        while m.next_key::<String>()?.is_some() {
                            m.next_value_seed(Kind::FixedFloats(2))?;
                        }
                        Ok(Carried)
                    }
                }
                d.deserialize_map(V)
            }
        }
        // As the config is typed: from its value tree.
        let tree = |text: &str| toml::Value::Table(toml::from_str(text).expect("toml"));
        for text in ["x = [1.0]", "x = [1.0, 2.0, 3.0]", "x = \"a\"", "x = [1.0, true]", "x = {}"] {
            let typed = Typed::deserialize(tree(text)).err().map(|e| e.to_string());
            let carried = Carried::deserialize(tree(text)).err().map(|e| e.to_string());
            assert!(typed.is_some(), "{text}");
            assert_eq!(carried, typed, "{text}");
        }
        assert!(Carried::deserialize(tree("x = [1, 2.5]")).is_ok());
    }
}
