//! Semantic classes shared by the map and the query side (SPEC §1).

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Number of classes, including `0 = unknown/empty`.
pub const NUM_CLASSES: usize = 5;
/// Class 0: unknown or empty; a point label mapped to it is ignored.
pub const UNKNOWN: u8 = 0;
/// Class 1: road.
pub const ROAD: u8 = 1;
/// Class 2: sidewalk.
pub const SIDEWALK: u8 = 2;
/// Class 3: vegetation.
pub const VEGETATION: u8 = 3;
/// Class 4: building.
pub const BUILDING: u8 = 4;
/// Class names in index order; also written into model metadata (`l2rsi.classes`).
pub const CLASS_NAMES: [&str; NUM_CLASSES] = ["unknown", "road", "sidewalk", "vegetation", "building"];

/// The `l2rsi.classes` metadata value every model must carry.
pub fn classes_metadata() -> String {
    CLASS_NAMES.join(",")
}

/// Maps raw point labels (e.g. SemanticKITTI ids, low 16 bits) to our classes.
/// Labels not in the map are ignored (the point is dropped).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LabelMap {
    /// raw label id -> class index (1..=4)
    pub map: BTreeMap<u16, u8>,
}

impl Default for LabelMap {
    fn default() -> Self {
        Self::semantic_kitti()
    }
}

impl LabelMap {
    /// SPEC §1 default: road 40, parking 44, lane-marking 60 → road; sidewalk 48 → sidewalk;
    /// building 50 → building; vegetation 70, trunk 71, terrain 72 → vegetation.
    pub fn semantic_kitti() -> Self {
        let pairs = [
            (40u16, ROAD),
            (44, ROAD),
            (60, ROAD),
            (48, SIDEWALK),
            (50, BUILDING),
            (70, VEGETATION),
            (71, VEGETATION),
            (72, VEGETATION),
        ];
        Self { map: pairs.into_iter().collect() }
    }

    /// Builds a map from `(raw, class)` pairs, refusing classes outside 1..=4.
    pub fn from_pairs(pairs: impl IntoIterator<Item = (u16, u8)>) -> Result<Self, String> {
        let mut map = BTreeMap::new();
        for (raw, class) in pairs {
            if class == UNKNOWN || class as usize >= NUM_CLASSES {
                return Err(format!("label {raw} maps to class {class}; classes must be 1..=4"));
            }
            map.insert(raw, class);
        }
        Ok(Self { map })
    }

    /// Class of a raw uint32 label (class id in the low 16 bits), or `None` when ignored.
    #[inline]
    pub fn class_of(&self, raw_label: u32) -> Option<u8> {
        self.map.get(&((raw_label & 0xFFFF) as u16)).copied()
    }

    /// A dense 65,536-entry lookup table (0 = ignored) for hot loops.
    pub fn lookup_table(&self) -> Vec<u8> {
        let mut lut = vec![UNKNOWN; 1 << 16];
        for (&raw, &class) in &self.map {
            lut[raw as usize] = class;
        }
        lut
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_defaults_follow_spec() {
        let m = LabelMap::semantic_kitti();
        assert_eq!(m.class_of(40), Some(ROAD));
        assert_eq!(m.class_of(60), Some(ROAD));
        assert_eq!(m.class_of(48), Some(SIDEWALK));
        assert_eq!(m.class_of(50), Some(BUILDING));
        assert_eq!(m.class_of(72), Some(VEGETATION));
        // instance id in the upper 16 bits is ignored
        assert_eq!(m.class_of((7 << 16) | 50), Some(BUILDING));
        assert_eq!(m.class_of(10), None); // car
        assert_eq!(m.lookup_table()[71], VEGETATION);
    }

    #[test]
    fn from_pairs_refuses_bad_classes() {
        assert!(LabelMap::from_pairs([(1, 0)]).is_err());
        assert!(LabelMap::from_pairs([(1, 5)]).is_err());
        assert!(LabelMap::from_pairs([(1, 4)]).is_ok());
    }
}
