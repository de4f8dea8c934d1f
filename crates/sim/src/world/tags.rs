//! What OSM tags say about widths, heights and kinds, with documented defaults where they are silent.

use super::*;
use crate::noise::rng_for;
use crate::osm::Tags;
use rand::Rng;

/// Parses an OSM length: `"12"`, `"12 m"`, `"12.5m"`, `"12,5"`, `"40'"`, `"40 ft"`, `"12'6\""`.
pub fn parse_length_m(s: &str) -> Option<f64> {
    let s = s.trim();
    if let Some((ft, rest)) = s.split_once('\'') {
        let ft: f64 = ft.trim().parse().ok()?;
        let inch: f64 = rest.trim().trim_end_matches('"').trim().parse().unwrap_or(0.0);
        return Some((ft * 12.0 + inch) * 0.0254).filter(|v| v.is_finite() && *v >= 0.0);
    }
    let lower = s.to_ascii_lowercase();
    let (num, factor) = if let Some(n) = lower.strip_suffix("ft") {
        (n, 0.3048)
    } else if let Some(n) = lower.strip_suffix("km") {
        (n, 1000.0)
    } else if let Some(n) = lower.strip_suffix('m') {
        (n, 1.0)
    } else {
        (lower.as_str(), 1.0)
    };
    let v: f64 = num.trim().replace(',', ".").parse().ok()?;
    Some(v * factor).filter(|v| v.is_finite() && *v >= 0.0)
}

/// First number of a possibly multi-valued tag (`"2;3"` → 2).
pub(super) fn parse_number(s: &str) -> Option<f64> {
    s.split(';').next()?.trim().replace(',', ".").parse().ok().filter(|v: &f64| v.is_finite() && *v >= 0.0)
}

/// Carriageway width: `width`, else `lanes` × 3.25 m, else the type's default.
pub fn road_width_m(tags: &Tags, kind: RoadKind, link: bool) -> f64 {
    if let Some(w) = tags.get("width").and_then(parse_length_m).filter(|w| (2.0..=40.0).contains(w)) {
        return w;
    }
    if let Some(l) = tags.get("lanes").and_then(parse_number).filter(|l| (1.0..=12.0).contains(l)) {
        return l * 3.25;
    }
    kind.default_width_m(link)
}

/// Building height from tags, else a seeded draw: `(height, min_height, source)`.
pub fn building_height(tags: &Tags, footprint_m2: f64, seed: u64, id: i64) -> (f64, f64, HeightSource) {
    let min_h = tags
        .get("min_height")
        .and_then(parse_length_m)
        .or_else(|| tags.get("building:min_level").and_then(parse_number).map(|l| l * 3.0))
        .unwrap_or(0.0);
    if let Some(h) = tags.get("height").and_then(parse_length_m).filter(|h| *h > 0.5 && *h < 1000.0) {
        return (h, min_h.min(h), HeightSource::Height);
    }
    if let Some(l) = tags.get("building:levels").and_then(parse_number).filter(|l| *l >= 0.5 && *l < 300.0) {
        let roof = tags.get("roof:levels").and_then(parse_number).unwrap_or(0.0).min(5.0);
        let h = (l + roof) * 3.0;
        return (h, min_h.min(h), HeightSource::Levels);
    }
    let kind = tags.get("building").unwrap_or("yes");
    let h = sample_building_height(kind, footprint_m2, &mut rng_for(seed, 0xb1d, id as u64));
    (h, min_h.min(h * 0.5), HeightSource::Sampled)
}

/// Plausible heights for untagged buildings (Central European towns), by type and footprint.
pub fn sample_building_height(kind: &str, footprint_m2: f64, rng: &mut impl Rng) -> f64 {
    let levels = |rng: &mut dyn rand::RngCore, lo: u32, hi: u32| rng.random_range(lo..=hi) as f64 * 3.0;
    let roof = |rng: &mut dyn rand::RngCore| rng.random_range(0.5..3.0);
    match kind {
        "garage" | "garages" | "shed" | "carport" | "hut" | "kiosk" | "cabin" | "toilets" | "roof"
        | "service" | "transformer_tower" | "bunker" => rng.random_range(2.5..4.0),
        _ if footprint_m2 < 30.0 => rng.random_range(2.5..4.0),
        "house" | "detached" | "semidetached_house" | "bungalow" | "terrace" | "farm" | "static_caravan" => {
            levels(rng, 1, 3) + roof(rng)
        }
        "apartments" | "residential" | "dormitory" => levels(rng, 3, 7) + roof(rng),
        "commercial" | "office" | "retail" | "hotel" | "public" | "civic" | "school" | "university"
        | "college" | "hospital" | "government" | "kindergarten" => levels(rng, 2, 6) + roof(rng),
        "industrial" | "warehouse" | "manufacture" | "barn" | "farm_auxiliary" | "stable" | "cowshed"
        | "greenhouse" | "hangar" | "sports_hall" => rng.random_range(5.0..12.0),
        "church" | "cathedral" => rng.random_range(12.0..30.0),
        "chapel" => rng.random_range(5.0..10.0),
        _ if footprint_m2 < 80.0 => rng.random_range(3.0..7.0),
        _ if footprint_m2 < 600.0 => levels(rng, 2, 4) + roof(rng),
        _ => rng.random_range(8.0..20.0),
    }
}

/// Vegetation cover of an area's tags: `(kind, height)`.
pub(super) fn vegetation_kind(tags: &Tags) -> Option<(String, f64)> {
    let pick = |k: &str, vals: &[(&str, f64)]| {
        let v = tags.get(k)?;
        vals.iter().find(|(n, _)| *n == v).map(|(n, h)| (n.to_string(), *h))
    };
    pick(
        "landuse",
        &[
            ("forest", 20.0),
            ("grass", 0.1),
            ("meadow", 0.3),
            ("village_green", 0.1),
            ("recreation_ground", 0.1),
            ("orchard", 4.0),
            ("vineyard", 1.8),
            ("allotments", 1.0),
            ("farmland", 0.5),
            ("plant_nursery", 1.0),
            ("cemetery", 1.0),
            ("greenfield", 0.3),
            ("flowerbed", 0.3),
        ],
    )
    .or_else(|| pick("leisure", &[("park", 0.1), ("garden", 0.5), ("golf_course", 0.1), ("dog_park", 0.1)]))
    .or_else(|| {
        pick(
            "natural",
            &[
                ("wood", 20.0),
                ("scrub", 2.0),
                ("grassland", 0.3),
                ("heath", 0.5),
                ("wetland", 0.5),
                ("fell", 0.2),
                ("tundra", 0.2),
            ],
        )
    })
    .or_else(|| (tags.is("leisure", "pitch") && tags.is("surface", "grass")).then(|| ("pitch".into(), 0.05)))
}

pub(super) fn is_water(tags: &Tags) -> bool {
    tags.is("natural", "water")
        || tags.is("waterway", "riverbank")
        || tags.is("landuse", "reservoir")
        || tags.is("landuse", "basin")
}

/// Paved area class and kind.
pub(super) fn paved_kind(tags: &Tags) -> Option<(String, u8)> {
    use l2rsi_core::semantics::{ROAD, SIDEWALK};
    if tags.is("amenity", "parking") {
        let p = tags.get("parking").unwrap_or("surface");
        if matches!(p, "underground" | "multi-storey" | "rooftop") || tags.has("building") {
            return None;
        }
        return Some(("parking".into(), ROAD));
    }
    if let Some(v) = tags.get("area:highway") {
        let class = if RoadKind::from_highway(v).is_some() { ROAD } else { SIDEWALK };
        return Some((format!("area:highway={v}"), class));
    }
    if tags.is("area", "yes") {
        if let Some(v) = tags.get("highway") {
            if RoadKind::from_highway(v).is_some() {
                return Some((v.into(), ROAD));
            }
            if matches!(v, "pedestrian" | "footway") {
                return Some((v.into(), SIDEWALK));
            }
        }
    }
    if tags.is("place", "square") {
        return Some(("square".into(), SIDEWALK));
    }
    None
}

pub(super) fn hidden_from_above(tags: &Tags) -> bool {
    tags.get("tunnel").is_some_and(|v| v != "no")
        || tags.get("covered").is_some_and(|v| v != "no")
        || tags.get("indoor").is_some_and(|v| v != "no")
        || tags.get("location").is_some_and(|v| v == "underground")
}

/// Foot/cycle path kind and width; None for what is not a visible paved path.
pub(super) fn path_kind(tags: &Tags, urban: bool) -> Option<(StripKind, f64)> {
    let hw = tags.get("highway")?;
    let unpaved = tags.get("surface").is_some_and(|s| {
        matches!(s, "ground" | "dirt" | "grass" | "earth" | "mud" | "sand" | "unpaved" | "woodchips" | "rock")
    });
    let (kind, default_w) = match hw {
        "footway" if tags.is("footway", "sidewalk") => (StripKind::Sidewalk, 2.0),
        // A crossing is painted road, not sidewalk.
        "footway" if tags.is("footway", "crossing") => return None,
        "footway" => (StripKind::Footway, 2.0),
        "cycleway" => (StripKind::Cycleway, 2.0),
        "pedestrian" => (StripKind::Pedestrian, 5.0),
        "steps" => (StripKind::Steps, 2.0),
        // Rural hiking paths are narrow, unpaved and under canopy: not visible as sidewalk.
        "path" | "bridleway" if urban && !unpaved => (StripKind::Path, 1.5),
        _ => return None,
    };
    if unpaved && kind != StripKind::Sidewalk {
        return None;
    }
    let w =
        tags.get("width").and_then(parse_length_m).filter(|w| (0.5..=20.0).contains(w)).unwrap_or(default_w);
    Some((kind, w))
}

/// Which sides of a road carry a sidewalk: `(left, right)`, None = unknown.
pub fn sidewalk_sides(tags: &Tags) -> (Option<bool>, Option<bool>) {
    let yes = |v: &str| matches!(v, "yes" | "both");
    let (mut l, mut r) = match tags.get("sidewalk") {
        Some("both" | "yes") => (Some(true), Some(true)),
        Some("left") => (Some(true), Some(false)),
        Some("right") => (Some(false), Some(true)),
        Some("no" | "none" | "separate") => (Some(false), Some(false)),
        _ => (None, None),
    };
    if let Some(v) = tags.get("sidewalk:both") {
        l = Some(yes(v));
        r = Some(yes(v));
    }
    if let Some(v) = tags.get("sidewalk:left") {
        l = Some(yes(v));
    }
    if let Some(v) = tags.get("sidewalk:right") {
        r = Some(yes(v));
    }
    (l, r)
}

pub(super) fn sidewalk_width(tags: &Tags, side: &str, default: f64) -> f64 {
    [format!("sidewalk:{side}:width"), "sidewalk:both:width".into(), "sidewalk:width".into()]
        .iter()
        .find_map(|k| tags.get(k).and_then(parse_length_m))
        .filter(|w| (0.5..=10.0).contains(w))
        .unwrap_or(default)
}
