//! A controller's per-joint vector as written: an array with one value per joint, or one
//! number for every joint. The number is kept as written until the arm's joint count is known
//! ([`super::ControllerSpec::fit_to_joints`] broadcasts it), so a spec read back before that
//! (`torquelab resolve`) still shows it, and an array of one value on a two-joint arm stays
//! the mistake it is (refused by the validator as the wrong length).

use std::ops::{Deref, DerefMut};

use serde::de::{self, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Values per joint, or one value for every joint until [`PerJoint::broadcast`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PerJoint {
    values: Vec<f64>,
    /// Written as one number (not an array): every joint's value.
    every_joint: bool,
}

impl PerJoint {
    /// One number for every joint, as a spec may write it.
    pub fn every_joint(value: f64) -> Self {
        Self { values: vec![value], every_joint: true }
    }

    /// True while the vector is one number for every joint, not yet broadcast.
    pub fn is_every_joint(&self) -> bool {
        self.every_joint
    }

    /// Makes one number for every joint `n` values (a vector of values per joint is left as
    /// it is). Returns true when it broadcast.
    pub fn broadcast(&mut self, n: usize) -> bool {
        if !self.every_joint {
            return false;
        }
        self.values = vec![self.values[0]; n];
        self.every_joint = false;
        true
    }

    /// The values, one per joint (one for every joint before [`PerJoint::broadcast`]).
    pub fn into_vec(self) -> Vec<f64> {
        self.values
    }
}

impl From<Vec<f64>> for PerJoint {
    fn from(values: Vec<f64>) -> Self {
        Self { values, every_joint: false }
    }
}

impl<const N: usize> From<[f64; N]> for PerJoint {
    fn from(values: [f64; N]) -> Self {
        Self::from(values.to_vec())
    }
}

impl FromIterator<f64> for PerJoint {
    fn from_iter<I: IntoIterator<Item = f64>>(values: I) -> Self {
        Self::from(values.into_iter().collect::<Vec<f64>>())
    }
}

impl Deref for PerJoint {
    type Target = Vec<f64>;
    fn deref(&self) -> &Vec<f64> {
        &self.values
    }
}

impl DerefMut for PerJoint {
    fn deref_mut(&mut self) -> &mut Vec<f64> {
        &mut self.values
    }
}

impl<'a> IntoIterator for &'a PerJoint {
    type Item = &'a f64;
    type IntoIter = std::slice::Iter<'a, f64>;
    fn into_iter(self) -> Self::IntoIter {
        self.values.iter()
    }
}

impl<'a> IntoIterator for &'a mut PerJoint {
    type Item = &'a mut f64;
    type IntoIter = std::slice::IterMut<'a, f64>;
    fn into_iter(self) -> Self::IntoIter {
        self.values.iter_mut()
    }
}

impl Serialize for PerJoint {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self.values.as_slice() {
            [value] if self.every_joint => serializer.serialize_f64(*value),
            values => values.serialize(serializer),
        }
    }
}

impl<'de> Deserialize<'de> for PerJoint {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct NumberOrArray;
        impl<'de> Visitor<'de> for NumberOrArray {
            type Value = PerJoint;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("one number for every joint or an array of numbers, one per joint")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<PerJoint, E> {
                Ok(PerJoint::every_joint(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<PerJoint, E> {
                Ok(PerJoint::every_joint(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<PerJoint, E> {
                Ok(PerJoint::every_joint(v as f64))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<PerJoint, A::Error> {
                let mut values = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(64));
                while let Some(value) = seq.next_element::<f64>()? {
                    values.push(value);
                }
                Ok(PerJoint::from(values))
            }
        }
        deserializer.deserialize_any(NumberOrArray)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_number_is_kept_until_broadcast_and_an_array_of_one_is_not_a_number() {
        let mut number: PerJoint = serde_json::from_str("25").unwrap();
        assert!(number.is_every_joint());
        assert_eq!(serde_json::to_string(&number).unwrap(), "25.0");
        assert!(number.broadcast(3));
        assert_eq!(*number, vec![25.0; 3]);
        assert_eq!(serde_json::to_string(&number).unwrap(), "[25.0,25.0,25.0]");

        let mut one: PerJoint = serde_json::from_str("[25]").unwrap();
        assert!(!one.is_every_joint() && !one.broadcast(3));
        assert_eq!(*one, vec![25.0]);
        assert!(serde_json::from_str::<PerJoint>("\"25\"").is_err());
        assert!(serde_json::from_str::<PerJoint>("[1, \"2\"]").is_err());
    }
}
