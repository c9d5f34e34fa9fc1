//! JSON as JSON Schema reads it, where serde's derives read it differently. Integers: `13` and `13.0` are the same integer, and clients in
//! languages without an integer type (JavaScript) or that build bodies from floats send the
//! latter. serde's integer types refuse a number with a fraction part, so the integer fields of
//! request bodies go through here; a real fraction (`13.5`) is still an error. Objects: serde's
//! derived structs also accept JSON arrays of their fields in order, which JSON Schema calls a
//! different type, so object fields and bodies go through [`object`].

use std::fmt;
use std::marker::PhantomData;

use serde::de::value::MapAccessDeserializer;
use serde::de::{self, Deserializer, MapAccess, Visitor};
use serde::Deserialize;

/// A whole number of type `T`, written with or without a zero fraction.
struct Whole<T>(T);

impl<'de, T: TryFrom<u64>> Deserialize<'de> for Whole<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_any(WholeVisitor(PhantomData))
    }
}

struct WholeVisitor<T>(PhantomData<T>);

impl<T: TryFrom<u64>> WholeVisitor<T> {
    fn fit<E: de::Error>(value: u64) -> Result<Whole<T>, E> {
        T::try_from(value)
            .map(Whole)
            .map_err(|_| E::custom(format!("{value} is out of range")))
    }
}

impl<T: TryFrom<u64>> Visitor<'_> for WholeVisitor<T> {
    type Value = Whole<T>;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a non-negative integer")
    }

    fn visit_u64<E: de::Error>(self, value: u64) -> Result<Self::Value, E> {
        Self::fit(value)
    }

    fn visit_i64<E: de::Error>(self, value: i64) -> Result<Self::Value, E> {
        u64::try_from(value)
            .map_err(|_| E::custom(format!("{value} is negative")))
            .and_then(Self::fit)
    }

    fn visit_f64<E: de::Error>(self, value: f64) -> Result<Self::Value, E> {
        // 2^64 is the first float past u64::MAX; every float below it with no fraction is exact.
        let whole = value.fract() == 0.0 && (0.0..18_446_744_073_709_551_616.0).contains(&value);
        if !whole {
            return Err(E::custom(format!("{value} is not a non-negative integer")));
        }
        Self::fit(value as u64)
    }
}

pub fn option<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: TryFrom<u64>,
{
    Ok(Option::<Whole<T>>::deserialize(deserializer)?.map(|w| w.0))
}

pub fn option_vec<'de, D, T>(deserializer: D) -> Result<Option<Vec<T>>, D::Error>
where
    D: Deserializer<'de>,
    T: TryFrom<u64>,
{
    Ok(Option::<Vec<Whole<T>>>::deserialize(deserializer)?
        .map(|values| values.into_iter().map(|w| w.0).collect()))
}

/// A bound that has no upper limit in the API (lengths and top-k, which the server holds to
/// what the model allows): any non-negative whole number, past `usize::MAX` held to it.
struct Count(usize);

impl<'de> Deserialize<'de> for Count {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_any(CountVisitor)
    }
}

struct CountVisitor;

impl Visitor<'_> for CountVisitor {
    type Value = Count;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a non-negative integer")
    }

    fn visit_u64<E: de::Error>(self, value: u64) -> Result<Count, E> {
        Ok(Count(usize::try_from(value).unwrap_or(usize::MAX)))
    }

    fn visit_i64<E: de::Error>(self, value: i64) -> Result<Count, E> {
        u64::try_from(value)
            .map_err(|_| E::custom(format!("{value} is negative")))
            .and_then(|v| self.visit_u64(v))
    }

    fn visit_f64<E: de::Error>(self, value: f64) -> Result<Count, E> {
        if value.fract() != 0.0 || value < 0.0 || value.is_nan() {
            return Err(E::custom(format!("{value} is not a non-negative integer")));
        }
        // `as` saturates, which is the meaning of a bound past every limit.
        Ok(Count(value as usize))
    }
}

pub fn count<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Option<usize>, D::Error> {
    Ok(Option::<Count>::deserialize(deserializer)?.map(|c| c.0))
}

/// A `T` that is written as a JSON object, never as an array of its fields.
#[derive(Debug)]
pub struct Object<T>(pub T);

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Object<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_map(ObjectVisitor(PhantomData))
    }
}

struct ObjectVisitor<T>(PhantomData<T>);

impl<'de, T: Deserialize<'de>> Visitor<'de> for ObjectVisitor<T> {
    type Value = Object<T>;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an object")
    }

    fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Object<T>, A::Error> {
        T::deserialize(MapAccessDeserializer::new(map)).map(Object)
    }
}

pub fn object<'de, D, T>(deserializer: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    Ok(Object::<T>::deserialize(deserializer)?.0)
}

pub fn option_object<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    Ok(Option::<Object<T>>::deserialize(deserializer)?.map(|o| o.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Deserialize)]
    struct Body {
        #[serde(default, deserialize_with = "option")]
        n: Option<u32>,
        #[serde(default, deserialize_with = "count")]
        limit: Option<usize>,
        #[serde(default, deserialize_with = "option_vec")]
        codes: Option<Vec<u8>>,
    }

    #[derive(Debug, Deserialize)]
    struct Pair {
        a: Option<u8>,
        b: Option<u8>,
    }

    #[test]
    fn objects_are_not_arrays() {
        let pair: Object<Pair> = serde_json::from_str(r#"{"a": 1}"#).unwrap();
        assert_eq!((pair.0.a, pair.0.b), (Some(1), None));
        let err = serde_json::from_str::<Object<Pair>>("[1, 2]").unwrap_err();
        assert!(err.to_string().contains("an object"), "{err}");
        assert!(
            serde_json::from_str::<Pair>("[1, 2]").is_ok(),
            "serde alone takes arrays"
        );
    }

    fn parse(json: &str) -> Result<Body, String> {
        serde_json::from_str(json).map_err(|e| e.to_string())
    }

    #[test]
    fn whole_numbers_are_integers_however_written() {
        let body = parse(r#"{"n": 13.0, "codes": [1, 2.0, 255]}"#).unwrap();
        assert_eq!(body.n, Some(13));
        assert_eq!(body.codes, Some(vec![1, 2, 255]));
        let body = parse(r#"{"limit": 3e40}"#).unwrap();
        assert_eq!(body.limit, Some(usize::MAX));
        let body = parse(r#"{"limit": 100000000000000000000000}"#).unwrap();
        assert_eq!(body.limit, Some(usize::MAX));
        let empty = parse(r#"{"n": null}"#).unwrap();
        assert_eq!((empty.n, empty.codes), (None, None));
    }

    #[test]
    fn fractions_negatives_and_overflow_are_refused() {
        for (json, needle) in [
            (r#"{"n": 13.5}"#, "not a non-negative integer"),
            (r#"{"n": -1}"#, "negative"),
            (r#"{"n": -0.5}"#, "not a non-negative integer"),
            (r#"{"n": 4294967296}"#, "out of range"),
            (r#"{"n": 1e300}"#, "not a non-negative integer"),
            (r#"{"codes": [256]}"#, "out of range"),
            (r#"{"limit": 2.5}"#, "not a non-negative integer"),
            (r#"{"limit": -3}"#, "negative"),
            (r#"{"n": "3"}"#, "non-negative integer"),
        ] {
            let err = parse(json).err().unwrap_or_default();
            assert!(err.contains(needle), "{json}: {err}");
        }
    }
}
