use std::fmt;
use std::str::FromStr;

use crate::Error;

/// The seven MOTFront object classes.
///
/// Category ids follow MOTFront: 1..=7 in the order below. Id 0 is reserved
/// for background in detectors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Class {
    /// Chairs (id 1).
    Chair,
    /// Tables (id 2).
    Table,
    /// Sofas (id 3).
    Sofa,
    /// Beds (id 4).
    Bed,
    /// TV stands (id 5).
    TvStand,
    /// Wine coolers (id 6).
    WineCooler,
    /// Nightstands (id 7).
    Nightstand,
}

impl Class {
    /// All classes in category-id order.
    pub const ALL: [Class; 7] = [
        Class::Chair,
        Class::Table,
        Class::Sofa,
        Class::Bed,
        Class::TvStand,
        Class::WineCooler,
        Class::Nightstand,
    ];

    /// The MOTFront category id, 1..=7.
    pub fn id(self) -> u8 {
        self as u8 + 1
    }

    /// The class with MOTFront category id `id` (1..=7).
    pub fn from_id(id: u8) -> Option<Class> {
        Self::ALL.get(usize::from(id).checked_sub(1)?).copied()
    }

    /// Zero-based index, 0..7, for tables and tensors.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The snake_case name used in files (`tv_stand`).
    pub fn name(self) -> &'static str {
        match self {
            Class::Chair => "chair",
            Class::Table => "table",
            Class::Sofa => "sofa",
            Class::Bed => "bed",
            Class::TvStand => "tv_stand",
            Class::WineCooler => "wine_cooler",
            Class::Nightstand => "nightstand",
        }
    }

    /// Whether the class is, by default, treated as symmetric about the NOCS
    /// Y axis (the paper treats tables so: poses 180° apart are equivalent).
    pub fn default_symmetric(self) -> bool {
        matches!(self, Class::Table)
    }

    fn valid_names() -> String {
        Self::ALL
            .iter()
            .map(|c| c.name())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl fmt::Display for Class {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Class {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        Self::ALL
            .iter()
            .copied()
            .find(|c| c.name() == s)
            .ok_or_else(|| Error::UnknownClass {
                name: s.to_string(),
                valid: Self::valid_names(),
            })
    }
}

impl serde::Serialize for Class {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Class {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = <std::borrow::Cow<'de, str>>::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_names_roundtrip() {
        for (i, c) in Class::ALL.iter().enumerate() {
            assert_eq!(usize::from(c.id()), i + 1);
            assert_eq!(Class::from_id(c.id()), Some(*c));
            assert_eq!(c.name().parse::<Class>().unwrap(), *c);
        }
        assert_eq!(Class::from_id(0), None);
        assert_eq!(Class::from_id(8), None);
    }

    #[test]
    fn unknown_name_lists_valid_ones() {
        let e = "lamp".parse::<Class>().unwrap_err().to_string();
        assert!(
            e.contains("lamp") && e.contains("tv_stand") && e.contains("nightstand"),
            "{e}"
        );
    }
}
