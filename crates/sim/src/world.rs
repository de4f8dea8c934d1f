//! The simulated world: 2.5D geometry in one UTM zone, built from OpenStreetMap.
//!
//! Ground is flat (z = 0). Surfaces (roads, sidewalks, paved and vegetation areas, water) are
//! footprints; buildings are extruded footprints `[min_height, height]`; trees are a trunk plus
//! a crown of a given radius whose top is at `height`. The satellite renderer paints these from
//! above; a LiDAR simulator can intersect rays with the same shapes. The drivable road graph
//! (OSM nodes and segments in UTM) is kept for the drive simulator.
//!
//! Everything OSM does not say (widths, heights, sidewalks, street trees, gardens) is filled in
//! by documented defaults and seeded draws that are pure functions of `(seed, OSM id)`.

use super::draw::{self, bbox, P2};
use super::index::GridIndex;
use super::noise::{self, rng_for};
use super::osm::{OsmData, OsmRelation, Tags};
use l2rsi_core::geo::UtmCrs;
use l2rsi_core::raster::Bounds;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// Drivable road types (OSM `highway=*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoadKind {
    Motorway,
    Trunk,
    Primary,
    Secondary,
    Tertiary,
    Unclassified,
    Residential,
    LivingStreet,
    Service,
    Busway,
    Road,
}

impl RoadKind {
    /// `(kind, is_link)` of a `highway` value, or None when not drivable (tracks are unpaved
    /// and segment as terrain, so they are not roads here).
    pub fn from_highway(v: &str) -> Option<(Self, bool)> {
        let (base, link) = match v.strip_suffix("_link") {
            Some(b) => (b, true),
            None => (v, false),
        };
        let k = match base {
            "motorway" => Self::Motorway,
            "trunk" => Self::Trunk,
            "primary" => Self::Primary,
            "secondary" => Self::Secondary,
            "tertiary" => Self::Tertiary,
            "unclassified" if !link => Self::Unclassified,
            "residential" if !link => Self::Residential,
            "living_street" if !link => Self::LivingStreet,
            "service" if !link => Self::Service,
            "busway" if !link => Self::Busway,
            "road" if !link => Self::Road,
            _ => return None,
        };
        Some((k, link))
    }

    /// Carriageway width in metres when OSM gives neither `width` nor `lanes`.
    pub fn default_width_m(self, link: bool) -> f64 {
        if link {
            return 5.0;
        }
        match self {
            Self::Motorway => 10.0, // one carriageway: 2 lanes and a shoulder
            Self::Trunk => 8.0,
            Self::Primary => 7.5,
            Self::Secondary => 7.0,
            Self::Tertiary => 6.5,
            Self::Unclassified | Self::Residential | Self::Road => 5.5,
            Self::Busway => 6.5,
            Self::LivingStreet => 4.5,
            Self::Service => 3.5,
        }
    }

    /// Road types that get a plausible sidewalk band in built-up areas when OSM says nothing.
    pub fn urban_sidewalk(self) -> bool {
        matches!(self, Self::Primary | Self::Secondary | Self::Tertiary | Self::Residential)
    }

    /// Road types that may be lined with street trees in built-up areas.
    pub fn street_trees(self) -> bool {
        matches!(
            self,
            Self::Primary | Self::Secondary | Self::Tertiary | Self::Residential | Self::Unclassified
        )
    }
}

/// How an entity came to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    /// Mapped in OSM.
    Osm,
    /// Filled in by the simulator where OSM is silent (sidewalk bands, street trees).
    Synthetic,
    /// Added by the temporal gap between map and drive.
    GapAdded,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Road {
    pub osm_id: i64,
    pub kind: RoadKind,
    pub link: bool,
    /// Centreline, in way order.
    pub line: Vec<P2>,
    /// Carriageway width (kerb to kerb).
    pub width_m: f64,
    pub oneway: bool,
    pub layer: i8,
    pub bridge: bool,
    /// Tunnels and covered roads are in the graph but invisible from above.
    pub tunnel: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StripKind {
    /// A sidewalk along a road (tagged on the road, mapped separately, or synthetic).
    Sidewalk,
    Footway,
    Cycleway,
    Path,
    Steps,
    Pedestrian,
    /// Non-class linear surfaces (segment as unknown).
    River,
    Canal,
    Rail,
}

/// A linear surface of constant width (sidewalks, paths; rivers and rail beds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Strip {
    /// The OSM way (for sidewalks on a road: the road's id).
    pub osm_id: i64,
    pub kind: StripKind,
    pub line: Vec<P2>,
    pub width_m: f64,
    pub origin: Origin,
}

/// Rings under the even-odd rule (outer and inner rings alike), implicitly closed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Polygon {
    pub rings: Vec<Vec<P2>>,
}

impl Polygon {
    pub fn bbox(&self) -> Option<[f64; 4]> {
        bbox(self.rings.iter().flatten().copied())
    }

    pub fn contains(&self, p: P2) -> bool {
        draw::point_in_rings(&self.rings, p)
    }

    /// Area in m² (even-odd: inner rings subtract when nested once).
    pub fn area_m2(&self) -> f64 {
        let mut areas: Vec<f64> = self.rings.iter().map(|r| draw::ring_area(r).abs()).collect();
        areas.sort_by(|a, b| b.total_cmp(a));
        areas.first().copied().unwrap_or(0.0) - areas.iter().skip(1).sum::<f64>()
    }

    pub fn centroid(&self) -> Option<P2> {
        let b = self.bbox()?;
        Some([(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0])
    }
}

/// A paved area: surface parking and `area:highway` (road), squares and pedestrian areas
/// (sidewalk).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PavedArea {
    pub osm_id: i64,
    pub kind: String,
    pub polygon: Polygon,
    /// [`l2rsi_core::semantics::ROAD`] or [`l2rsi_core::semantics::SIDEWALK`].
    pub class: u8,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VegetationArea {
    pub osm_id: i64,
    /// The OSM value (`forest`, `grass`, `park`, …).
    pub kind: String,
    pub polygon: Polygon,
    /// Typical canopy/top height of the cover (grass 0.1 m … forest 20 m).
    pub height_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeightSource {
    /// From the `height` tag.
    Height,
    /// From `building:levels` × 3 m.
    Levels,
    /// Drawn from a seeded distribution for the building type and footprint.
    Sampled,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Building {
    pub osm_id: i64,
    /// The `building` value (`yes`, `house`, …).
    pub kind: String,
    pub polygon: Polygon,
    /// Height of the top above ground.
    pub height_m: f64,
    /// Height of the bottom (overhangs, `min_height`), usually 0.
    pub min_height_m: f64,
    pub height_source: HeightSource,
    pub origin: Origin,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tree {
    pub pos: P2,
    pub crown_radius_m: f64,
    /// Top of the crown above ground.
    pub height_m: f64,
    pub trunk_radius_m: f64,
    /// The OSM node or way (0 for synthetic trees).
    pub osm_id: i64,
    pub origin: Origin,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraphNode {
    pub osm_id: i64,
    pub pos: P2,
}

/// One OSM segment of a drivable road.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraphEdge {
    pub from: u32,
    pub to: u32,
    pub length_m: f64,
    /// Index into [`World::roads`] (kind, width, oneway: traversal `from → to` only).
    pub road: u32,
}

/// The drivable road network: one node per OSM node, one edge per segment.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RoadGraph {
    pub nodes: Vec<GraphNode>,
    pub edges: Vec<GraphEdge>,
}

impl RoadGraph {
    /// Number of edges at each node.
    pub fn degrees(&self) -> Vec<u32> {
        let mut d = vec![0u32; self.nodes.len()];
        for e in &self.edges {
            d[e.from as usize] += 1;
            d[e.to as usize] += 1;
        }
        d
    }

    /// Adjacency lists `(neighbour, edge index)` honouring one-way roads.
    pub fn adjacency(&self, roads: &[Road]) -> Vec<Vec<(u32, u32)>> {
        let mut adj = vec![Vec::new(); self.nodes.len()];
        for (i, e) in self.edges.iter().enumerate() {
            adj[e.from as usize].push((e.to, i as u32));
            if !roads.get(e.road as usize).is_some_and(|r| r.oneway) {
                adj[e.to as usize].push((e.from, i as u32));
            }
        }
        adj
    }

    pub fn total_length_m(&self) -> f64 {
        self.edges.iter().map(|e| e.length_m).sum()
    }
}

/// Private gardens: unmapped vegetation inside residential land, as a seeded noise texture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gardens {
    /// `landuse=residential` areas.
    pub areas: Vec<Polygon>,
    /// Target share of garden area that is vegetation.
    pub share: f64,
    /// Feature size of the texture in metres.
    pub scale_m: f64,
    pub seed: u64,
    /// Noise threshold giving `share` (computed once, see [`Gardens::new`]).
    pub threshold: f64,
}

impl Gardens {
    pub fn new(areas: Vec<Polygon>, share: f64, scale_m: f64, seed: u64) -> Self {
        // The noise is not uniform: find the quantile empirically on a fixed sample.
        let mut s: Vec<f64> = (0..20_000u64)
            .map(|i| {
                let (x, y) =
                    (noise::unit(noise::hash3(7, 1, i)) * 997.0, noise::unit(noise::hash3(7, 2, i)) * 997.0);
                noise::fractal_noise(seed ^ GARDEN_SALT, x, y)
            })
            .collect();
        s.sort_by(f64::total_cmp);
        let share = share.clamp(0.0, 1.0);
        // The noise stays within [-1, 1]: 2 means "never" (and stays valid JSON, unlike ∞).
        let threshold =
            if share <= 0.0 { 2.0 } else { s[((1.0 - share) * (s.len() - 1) as f64).round() as usize] };
        Self { areas, share, scale_m, seed, threshold }
    }

    /// Whether a ground point inside a garden area is vegetation.
    #[inline]
    pub fn is_vegetation(&self, e: f64, n: f64) -> bool {
        noise::fractal_noise(self.seed ^ GARDEN_SALT, e / self.scale_m, n / self.scale_m) > self.threshold
    }
}

const GARDEN_SALT: u64 = 0x6761_7264_656e;

/// The 2.5D world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    pub crs: UtmCrs,
    /// Extent of the world (the crop, or the extract's data).
    pub bounds: Bounds,
    pub seed: u64,
    pub roads: Vec<Road>,
    /// Sidewalks and foot/cycle paths (class sidewalk).
    pub paths: Vec<Strip>,
    /// Rivers, canals, rail beds (class unknown, painted over vegetation).
    pub bare_strips: Vec<Strip>,
    pub paved: Vec<PavedArea>,
    pub vegetation: Vec<VegetationArea>,
    pub water: Vec<Polygon>,
    pub gardens: Gardens,
    pub buildings: Vec<Building>,
    pub trees: Vec<Tree>,
    pub graph: RoadGraph,
}

/// World-building settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldConfig {
    pub seed: u64,
    /// Zone to project into; None = the zone of the data centre (or of the crop centre).
    pub crs: Option<UtmCrs>,
    /// Keep only what intersects this box (in `crs`); the world's bounds become the box.
    pub crop: Option<Bounds>,
    /// Add ~2 m sidewalk bands beside urban primary…residential roads where OSM is silent.
    pub synthetic_sidewalks: bool,
    pub sidewalk_width_m: f64,
    /// Share of untagged urban residential road sides that get a synthetic sidewalk (main
    /// roads always do): small residential streets often have none.
    pub residential_sidewalk_share: f64,
    /// Share of urban roads (per side) lined with synthetic street trees where OSM maps none.
    pub street_tree_share: f64,
    pub street_tree_spacing_m: f64,
    /// Vegetation share of unmapped gardens in residential land.
    pub garden_share: f64,
    /// A point is "urban" when the 300 m × 300 m around it hold this many buildings.
    pub urban_min_buildings: usize,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            crs: None,
            crop: None,
            synthetic_sidewalks: true,
            sidewalk_width_m: 2.0,
            residential_sidewalk_share: 0.6,
            street_tree_share: 0.35,
            street_tree_spacing_m: 11.0,
            garden_share: 0.4,
            urban_min_buildings: 12,
        }
    }
}

/// Counts of what went into a world (for reports and tests).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WorldStats {
    pub roads: usize,
    pub road_km: f64,
    pub paths: usize,
    pub synthetic_sidewalk_km: f64,
    pub buildings: usize,
    pub buildings_height_tag: usize,
    pub buildings_levels: usize,
    pub vegetation_areas: usize,
    pub paved_areas: usize,
    pub water_areas: usize,
    pub garden_areas: usize,
    pub trees_osm: usize,
    pub trees_synthetic: usize,
    pub graph_nodes: usize,
    pub graph_edges: usize,
}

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
fn parse_number(s: &str) -> Option<f64> {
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
fn vegetation_kind(tags: &Tags) -> Option<(String, f64)> {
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

fn is_water(tags: &Tags) -> bool {
    tags.is("natural", "water")
        || tags.is("waterway", "riverbank")
        || tags.is("landuse", "reservoir")
        || tags.is("landuse", "basin")
}

/// Paved area class and kind.
fn paved_kind(tags: &Tags) -> Option<(String, u8)> {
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

fn hidden_from_above(tags: &Tags) -> bool {
    tags.get("tunnel").is_some_and(|v| v != "no")
        || tags.get("covered").is_some_and(|v| v != "no")
        || tags.get("indoor").is_some_and(|v| v != "no")
        || tags.get("location").is_some_and(|v| v == "underground")
}

/// Foot/cycle path kind and width; None for what is not a visible paved path.
fn path_kind(tags: &Tags, urban: bool) -> Option<(StripKind, f64)> {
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

fn sidewalk_width(tags: &Tags, side: &str, default: f64) -> f64 {
    [format!("sidewalk:{side}:width"), "sidewalk:both:width".into(), "sidewalk:width".into()]
        .iter()
        .find_map(|k| tags.get(k).and_then(parse_length_m))
        .filter(|w| (0.5..=10.0).contains(w))
        .unwrap_or(default)
}

/// Joins member ways into closed rings of node ids (first != last); open leftovers are dropped.
pub fn assemble_rings(ways: &[&[i64]]) -> Vec<Vec<i64>> {
    let mut rings = Vec::new();
    let mut open: Vec<Vec<i64>> = Vec::new();
    for w in ways {
        if w.len() < 2 {
            continue;
        }
        if w.len() >= 4 && w.first() == w.last() {
            rings.push(w[..w.len() - 1].to_vec());
        } else {
            open.push(w.to_vec());
        }
    }
    while let Some(mut chain) = open.pop() {
        loop {
            let (first, last) = (chain[0], chain[chain.len() - 1]);
            if first == last && chain.len() >= 4 {
                chain.pop();
                rings.push(chain);
                break;
            }
            let Some(i) = open.iter().position(|o| o[0] == last || o[o.len() - 1] == last) else {
                break; // cannot close (member outside the extract): drop it
            };
            let mut next = open.swap_remove(i);
            if next[0] != last {
                next.reverse();
            }
            chain.extend_from_slice(&next[1..]);
        }
    }
    rings
}

/// Rounds to millimetres (compact JSON, no false precision).
#[inline]
fn mm(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

fn intersects(b: [f64; 4], c: &Bounds, margin: f64) -> bool {
    b[2] >= c.min_e - margin
        && b[0] <= c.max_e + margin
        && b[3] >= c.min_n - margin
        && b[1] <= c.max_n + margin
}

impl World {
    /// An empty world (for hand-built tests and tools).
    pub fn empty(crs: UtmCrs, bounds: Bounds, seed: u64) -> Self {
        Self {
            crs,
            bounds,
            seed,
            roads: Vec::new(),
            paths: Vec::new(),
            bare_strips: Vec::new(),
            paved: Vec::new(),
            vegetation: Vec::new(),
            water: Vec::new(),
            gardens: Gardens::new(Vec::new(), 0.0, 6.0, seed),
            buildings: Vec::new(),
            trees: Vec::new(),
            graph: RoadGraph::default(),
        }
    }

    /// Builds the world from parsed OSM data.
    pub fn from_osm(osm: &OsmData, cfg: &WorldConfig) -> anyhow::Result<Self> {
        let Some(ext) = osm.data_extent() else {
            anyhow::bail!("the OSM data holds no ways with known nodes");
        };
        let crs = match cfg.crs {
            Some(c) => c,
            None => UtmCrs::for_lon_lat((ext.0 + ext.2) / 2.0, (ext.1 + ext.3) / 2.0),
        };
        // Project every node once; index parallel to osm.nodes.
        let proj: Vec<P2> = osm
            .nodes
            .iter()
            .map(|&(_, lon, lat)| {
                let (e, n) = crs.from_lon_lat(lon, lat);
                [mm(e), mm(n)]
            })
            .collect();
        let pt = |id: i64| osm.nodes.binary_search_by_key(&id, |n| n.0).ok().map(|i| proj[i]);
        let line_of = |ids: &[i64]| -> Vec<P2> { ids.iter().filter_map(|&id| pt(id)).collect() };
        let ring_of = |ids: &[i64]| -> Option<Vec<P2>> {
            let mut r: Vec<P2> = ids.iter().filter_map(|&id| pt(id)).collect();
            if r.len() >= 2 && r.first() == r.last() {
                r.pop();
            }
            (r.len() >= 3).then_some(r)
        };
        let closed_polygon = |ids: &[i64]| -> Option<Polygon> {
            (ids.len() >= 4 && ids.first() == ids.last())
                .then(|| ring_of(ids))
                .flatten()
                .map(|r| Polygon { rings: vec![r] })
        };
        let relation_polygon = |rel: &OsmRelation| -> Option<Polygon> {
            let members: Vec<&[i64]> =
                rel.ways.iter().filter_map(|(id, _)| osm.way(*id)).map(|w| &w.nodes[..]).collect();
            let rings: Vec<Vec<P2>> = assemble_rings(&members).iter().filter_map(|r| ring_of(r)).collect();
            (!rings.is_empty()).then_some(Polygon { rings })
        };

        let data_bounds = {
            let (min_e, min_n, max_e, max_n) =
                [(ext.0, ext.1), (ext.2, ext.1), (ext.0, ext.3), (ext.2, ext.3)]
                    .iter()
                    .map(|&(lon, lat)| crs.from_lon_lat(lon, lat))
                    .fold((f64::MAX, f64::MAX, f64::MIN, f64::MIN), |b, (e, n)| {
                        (b.0.min(e), b.1.min(n), b.2.max(e), b.3.max(n))
                    });
            Bounds { min_e, min_n, max_e, max_n }
        };
        // Without a crop the extract's own area crops: whole ways reaching far out are dropped.
        let bounds = cfg.crop.unwrap_or(data_bounds);
        let keep = |b: Option<[f64; 4]>| b.is_some_and(|b| intersects(b, &bounds, 50.0));

        let mut w = World::empty(crs, bounds, cfg.seed);
        let mut gardens = Vec::new();

        // Areas: closed ways and multipolygon relations.
        let mut area_sources: Vec<(i64, &Tags, Polygon)> = Vec::new();
        for way in &osm.ways {
            let t = &way.tags;
            if t.0.is_empty() || t.has("highway") && !t.is("area", "yes") && !t.has("area:highway") {
                continue;
            }
            if let Some(p) = closed_polygon(&way.nodes) {
                area_sources.push((way.id, t, p));
            }
        }
        for rel in &osm.relations {
            if let Some(p) = relation_polygon(rel) {
                area_sources.push((-rel.id, &rel.tags, p));
            }
        }
        for (id, t, poly) in area_sources {
            if !keep(poly.bbox()) {
                continue;
            }
            if let Some(b) = t.get("building").filter(|b| *b != "no") {
                if !t.has("building:part") && !t.is("location", "underground") && !t.is("layer", "-1") {
                    let (height_m, min_height_m, height_source) =
                        building_height(t, poly.area_m2(), cfg.seed, id);
                    w.buildings.push(Building {
                        osm_id: id,
                        kind: b.to_string(),
                        polygon: poly.clone(),
                        height_m,
                        min_height_m,
                        height_source,
                        origin: Origin::Osm,
                    });
                }
            }
            if let Some((kind, height_m)) = vegetation_kind(t) {
                w.vegetation.push(VegetationArea { osm_id: id, kind, polygon: poly.clone(), height_m });
            }
            if is_water(t) {
                w.water.push(poly.clone());
            }
            if let Some((kind, class)) = paved_kind(t) {
                if !hidden_from_above(t) {
                    w.paved.push(PavedArea { osm_id: id, kind, polygon: poly.clone(), class });
                }
            }
            if t.is("landuse", "residential") {
                gardens.push(poly);
            }
        }

        // Urban density from building footprints.
        let mut urban_grid = GridIndex::new(100.0);
        for (i, b) in w.buildings.iter().enumerate() {
            if let Some(c) = b.polygon.centroid() {
                urban_grid.insert_point(c, i as u32);
            }
        }
        let urban = |p: P2| urban_grid.count_3x3(p) >= cfg.urban_min_buildings;

        // Linear features.
        let mut road_tags: Vec<&Tags> = Vec::new();
        let mut road_nodes: Vec<Vec<i64>> = Vec::new();
        for way in &osm.ways {
            let t = &way.tags;
            if t.0.is_empty() {
                continue;
            }
            let line = || line_of(&way.nodes);
            if let Some((kind, link)) = t.get("highway").and_then(RoadKind::from_highway) {
                if t.is("area", "yes") {
                    continue; // painted as a paved area
                }
                let l = line();
                if l.len() < 2 || !keep(bbox(l.iter().copied())) {
                    continue;
                }
                let oneway = matches!(t.get("oneway"), Some("yes" | "true" | "1" | "-1"))
                    || (kind == RoadKind::Motorway && !t.is("oneway", "no"))
                    || t.is("junction", "roundabout");
                let mut l = l;
                let mut ids = way.nodes.clone();
                if t.is("oneway", "-1") {
                    // Store one-way roads in their direction of travel.
                    l.reverse();
                    ids.reverse();
                }
                road_nodes.push(ids);
                w.roads.push(Road {
                    osm_id: way.id,
                    kind,
                    link,
                    line: l,
                    width_m: road_width_m(t, kind, link),
                    oneway,
                    layer: t.get("layer").and_then(|v| v.trim().parse().ok()).unwrap_or(0),
                    bridge: t.get("bridge").is_some_and(|v| v != "no"),
                    tunnel: hidden_from_above(t),
                });
                road_tags.push(t);
                continue;
            }
            if t.is("natural", "tree_row") {
                let l = line();
                if !keep(bbox(l.iter().copied())) {
                    continue;
                }
                for (k, (p, _)) in draw::sample_polyline(&l, 0.0, 7.0).into_iter().enumerate() {
                    let id = (way.id as u64).wrapping_mul(1024).wrapping_add(k as u64);
                    w.trees.push(sample_tree(p, None, cfg.seed, id, way.id, Origin::Osm));
                }
                continue;
            }
            if t.has("highway") && !hidden_from_above(t) && !t.is("area", "yes") {
                let l = line();
                if l.len() < 2 || !keep(bbox(l.iter().copied())) {
                    continue;
                }
                let mid = l[l.len() / 2];
                if let Some((kind, width_m)) = path_kind(t, urban(mid)) {
                    w.paths.push(Strip { osm_id: way.id, kind, line: l, width_m, origin: Origin::Osm });
                }
                continue;
            }
            let bare = match (t.get("waterway"), t.get("railway")) {
                (Some("river"), _) => Some((StripKind::River, 15.0)),
                (Some("canal"), _) => Some((StripKind::Canal, 8.0)),
                (_, Some("rail" | "light_rail" | "narrow_gauge")) => Some((StripKind::Rail, 3.5)),
                _ => None,
            };
            if let Some((kind, default_w)) = bare {
                if hidden_from_above(t) {
                    continue;
                }
                let l = line();
                if l.len() < 2 || !keep(bbox(l.iter().copied())) {
                    continue;
                }
                let width_m = t
                    .get("width")
                    .and_then(parse_length_m)
                    .filter(|v| (0.5..=300.0).contains(v))
                    .unwrap_or(default_w);
                w.bare_strips.push(Strip { osm_id: way.id, kind, line: l, width_m, origin: Origin::Osm });
            }
        }

        // Trees mapped as nodes.
        for (id, t) in &osm.tagged_nodes {
            if let Some(p) = pt(*id) {
                if keep(Some([p[0], p[1], p[0], p[1]])) {
                    w.trees.push(sample_tree(p, Some(t), cfg.seed, *id as u64, *id, Origin::Osm));
                }
            }
        }

        w.add_sidewalks(&road_tags, cfg, &urban);
        w.add_street_trees(cfg, &urban);
        w.graph = build_graph(&road_nodes, &pt);
        w.gardens = Gardens::new(gardens, cfg.garden_share, 8.0, cfg.seed);
        Ok(w)
    }

    /// Sidewalks tagged on roads, plus synthetic bands beside urban roads where OSM is silent
    /// and no separately mapped sidewalk runs alongside.
    fn add_sidewalks(&mut self, road_tags: &[&Tags], cfg: &WorldConfig, urban: &dyn Fn(P2) -> bool) {
        let mut mapped = GridIndex::new(25.0);
        let mapped_paths: Vec<usize> = (0..self.paths.len())
            .filter(|&i| {
                matches!(self.paths[i].kind, StripKind::Sidewalk | StripKind::Footway | StripKind::Cycleway)
            })
            .collect();
        let mut segs: Vec<(P2, P2)> = Vec::new();
        for &i in &mapped_paths {
            for s in self.paths[i].line.windows(2) {
                mapped.insert(bbox([s[0], s[1]]).unwrap_or([0.0; 4]), segs.len() as u32);
                segs.push((s[0], s[1]));
            }
        }
        let near_mapped = |p: P2, r: f64| {
            mapped.any_near(p, r, |i| draw::dist_to_segment(p, segs[i as usize].0, segs[i as usize].1) < r)
        };

        let mut new = Vec::new();
        for (road, tags) in self.roads.iter().zip(road_tags) {
            if road.tunnel {
                continue;
            }
            let (l, r) = sidewalk_sides(tags);
            for (side, known, sign) in [("left", l, 1.0), ("right", r, -1.0)] {
                let sw = sidewalk_width(tags, side, cfg.sidewalk_width_m);
                let off = sign * (road.width_m / 2.0 + sw / 2.0);
                match known {
                    Some(true) => new.push(Strip {
                        osm_id: road.osm_id,
                        kind: StripKind::Sidewalk,
                        line: draw::offset_polyline(&road.line, off),
                        width_m: sw,
                        origin: Origin::Osm,
                    }),
                    Some(false) => {}
                    None if cfg.synthetic_sidewalks
                        && road.kind.urban_sidewalk()
                        && !road.link
                        && (road.kind != RoadKind::Residential
                            || noise::unit(noise::hash3(
                                cfg.seed,
                                0x51de,
                                road.osm_id as u64 * 2 + (sign < 0.0) as u64,
                            )) < cfg.residential_sidewalk_share) =>
                    {
                        // Decide per ≤ 20 m piece so bands stop where the town or a mapped sidewalk does.
                        let dense = densify(&road.line, 20.0);
                        let offset = draw::offset_polyline(&dense, off);
                        let mut run: Vec<P2> = Vec::new();
                        for i in 0..offset.len().saturating_sub(1) {
                            let mid = [
                                (offset[i][0] + offset[i + 1][0]) / 2.0,
                                (offset[i][1] + offset[i + 1][1]) / 2.0,
                            ];
                            let ok = urban(mid) && !near_mapped(mid, sw / 2.0 + 3.0);
                            if ok {
                                if run.is_empty() {
                                    run.push(offset[i]);
                                }
                                run.push(offset[i + 1]);
                            } else if run.len() >= 2 {
                                new.push(synthetic_sidewalk(road.osm_id, std::mem::take(&mut run), sw));
                            } else {
                                run.clear();
                            }
                        }
                        if run.len() >= 2 {
                            new.push(synthetic_sidewalk(road.osm_id, run, sw));
                        }
                    }
                    None => {}
                }
            }
        }
        self.paths.extend(new);
    }

    /// Rows of synthetic street trees beside urban roads, away from mapped trees, junctions,
    /// roads and buildings.
    fn add_street_trees(&mut self, cfg: &WorldConfig, urban: &dyn Fn(P2) -> bool) {
        if cfg.street_tree_share <= 0.0 {
            return;
        }
        let mut tree_grid = GridIndex::new(20.0);
        for (i, t) in self.trees.iter().enumerate() {
            tree_grid.insert_point(t.pos, i as u32);
        }
        let road_grid = self.road_segment_grid();
        let building_grid = self.building_grid();
        // Junction points (OSM nodes shared by several roads): keep trees out of the corners.
        let mut ends: HashMap<(i64, i64), u32> = HashMap::new();
        for r in self.roads.iter().filter(|r| !r.tunnel) {
            for p in [r.line[0], r.line[r.line.len() - 1]] {
                *ends.entry(((p[0] * 10.0) as i64, (p[1] * 10.0) as i64)).or_default() += 1;
            }
        }
        let mut junctions = GridIndex::new(30.0);
        let jpts: Vec<P2> = ends.keys().map(|&(e, n)| [e as f64 / 10.0, n as f64 / 10.0]).collect();
        for (i, p) in jpts.iter().enumerate() {
            junctions.insert_point(*p, i as u32);
        }
        let mut placed: Vec<Tree> = Vec::new();
        for (ri, road) in self.roads.iter().enumerate() {
            if road.tunnel || road.bridge || !road.kind.street_trees() || road.link {
                continue;
            }
            for (si, sign) in [(0u64, 1.0), (1u64, -1.0)] {
                let h =
                    noise::hash3(cfg.seed, 0x57ee7, (road.osm_id as u64).wrapping_mul(2).wrapping_add(si));
                if noise::unit(h) >= cfg.street_tree_share {
                    continue;
                }
                let off = sign * (road.width_m / 2.0 + cfg.sidewalk_width_m + 1.0);
                let line = draw::offset_polyline(&road.line, off);
                let start = 4.0 + noise::unit(noise::mix64(h)) * cfg.street_tree_spacing_m;
                for (k, (p, _)) in
                    draw::sample_polyline(&line, start, cfg.street_tree_spacing_m).into_iter().enumerate()
                {
                    let id = noise::mix64(h ^ k as u64);
                    // Jitter along and across the row.
                    let p = [
                        p[0] + (noise::unit(id) - 0.5) * 2.0,
                        p[1] + (noise::unit(noise::mix64(id)) - 0.5) * 2.0,
                    ];
                    if !urban(p) {
                        continue;
                    }
                    let near_tree =
                        tree_grid.any_near(p, 12.0, |i| dist(self.trees[i as usize].pos, p) < 12.0);
                    let near_junction = junctions.any_near(p, 12.0, |i| dist(jpts[i as usize], p) < 12.0);
                    let on_road = road_grid.0.any_near(p, 15.0, |i| {
                        let (a, b, half, r) = road_grid.1[i as usize];
                        r as usize != ri && draw::dist_to_segment(p, a, b) < half + 1.5
                            || r as usize == ri && draw::dist_to_segment(p, a, b) < half + 0.5
                    });
                    let in_building = building_grid.any_near(p, 1.0, |i| {
                        let b = &self.buildings[i as usize].polygon;
                        b.contains(p) || b.rings.iter().flatten().any(|q| dist(*q, p) < 2.0)
                    });
                    if near_tree || near_junction || on_road || in_building {
                        continue;
                    }
                    placed.push(sample_tree(p, None, cfg.seed, id, 0, Origin::Synthetic));
                }
            }
        }
        self.trees.extend(placed);
    }

    /// Grid over the visible road segments: `(index, [(a, b, half width, road index)])`.
    pub fn road_segment_grid(&self) -> (GridIndex, Vec<(P2, P2, f64, u32)>) {
        let mut g = GridIndex::new(25.0);
        let mut segs = Vec::new();
        for (ri, r) in self.roads.iter().enumerate().filter(|(_, r)| !r.tunnel) {
            for s in r.line.windows(2) {
                if let Some(b) = bbox([s[0], s[1]]) {
                    g.insert(b, segs.len() as u32);
                    segs.push((s[0], s[1], r.width_m / 2.0, ri as u32));
                }
            }
        }
        (g, segs)
    }

    /// Grid over building bounding boxes (ids index [`World::buildings`]).
    pub fn building_grid(&self) -> GridIndex {
        let mut g = GridIndex::new(50.0);
        for (i, b) in self.buildings.iter().enumerate() {
            if let Some(bb) = b.polygon.bbox() {
                g.insert(bb, i as u32);
            }
        }
        g
    }

    pub fn stats(&self) -> WorldStats {
        WorldStats {
            roads: self.roads.len(),
            road_km: self.roads.iter().map(|r| draw::polyline_length(&r.line)).sum::<f64>() / 1000.0,
            paths: self.paths.len(),
            synthetic_sidewalk_km: self
                .paths
                .iter()
                .filter(|p| p.origin == Origin::Synthetic)
                .map(|p| draw::polyline_length(&p.line))
                .sum::<f64>()
                / 1000.0,
            buildings: self.buildings.len(),
            buildings_height_tag: self
                .buildings
                .iter()
                .filter(|b| b.height_source == HeightSource::Height)
                .count(),
            buildings_levels: self
                .buildings
                .iter()
                .filter(|b| b.height_source == HeightSource::Levels)
                .count(),
            vegetation_areas: self.vegetation.len(),
            paved_areas: self.paved.len(),
            water_areas: self.water.len(),
            garden_areas: self.gardens.areas.len(),
            trees_osm: self.trees.iter().filter(|t| t.origin == Origin::Osm).count(),
            trees_synthetic: self.trees.iter().filter(|t| t.origin != Origin::Osm).count(),
            graph_nodes: self.graph.nodes.len(),
            graph_edges: self.graph.edges.len(),
        }
    }

    /// Writes the world as JSON.
    pub fn save_json(&self, path: &Path) -> anyhow::Result<()> {
        let f = std::fs::File::create(path)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", path.display()))?;
        let mut out = std::io::BufWriter::with_capacity(1 << 20, f);
        serde_json::to_writer(&mut out, self)?;
        std::io::Write::flush(&mut out)?;
        Ok(())
    }

    pub fn load_json(path: &Path) -> anyhow::Result<Self> {
        let f =
            std::fs::File::open(path).map_err(|e| anyhow::anyhow!("cannot open {}: {e}", path.display()))?;
        Ok(serde_json::from_reader(std::io::BufReader::new(f))?)
    }
}

fn synthetic_sidewalk(osm_id: i64, line: Vec<P2>, width_m: f64) -> Strip {
    Strip { osm_id, kind: StripKind::Sidewalk, line, width_m, origin: Origin::Synthetic }
}

#[inline]
fn dist(a: P2, b: P2) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Inserts points so no segment is longer than `max_m`.
pub fn densify(line: &[P2], max_m: f64) -> Vec<P2> {
    let mut out = Vec::with_capacity(line.len());
    for w in line.windows(2) {
        out.push(w[0]);
        let n = (dist(w[0], w[1]) / max_m).ceil() as usize;
        for k in 1..n {
            let t = k as f64 / n as f64;
            out.push([w[0][0] + t * (w[1][0] - w[0][0]), w[0][1] + t * (w[1][1] - w[0][1])]);
        }
    }
    if let Some(l) = line.last() {
        out.push(*l);
    }
    out
}

/// A tree at `p`: tags (`height`, `diameter_crown`, `circumference`) where given, else seeded.
pub fn sample_tree(p: P2, tags: Option<&Tags>, seed: u64, id: u64, osm_id: i64, origin: Origin) -> Tree {
    let mut rng = rng_for(seed, 0x7733, id);
    let tag_len = |k: &str| tags.and_then(|t| t.get(k)).and_then(parse_length_m);
    let height_m =
        tag_len("height").filter(|h| (1.0..=80.0).contains(h)).unwrap_or_else(|| rng.random_range(7.0..17.0));
    let crown_radius_m = tag_len("diameter_crown")
        .filter(|d| (0.5..=40.0).contains(d))
        .map(|d| d / 2.0)
        .unwrap_or_else(|| (0.28 * height_m * rng.random_range(0.8..1.2)).clamp(1.5, 7.0));
    let trunk_radius_m = tag_len("circumference")
        .filter(|c| (0.1..=15.0).contains(c))
        .map(|c| c / (2.0 * std::f64::consts::PI))
        .unwrap_or(0.02 * height_m);
    Tree { pos: p, crown_radius_m, height_m, trunk_radius_m, osm_id, origin }
}

/// The road graph over all drivable roads (tunnels included): one node per OSM node.
fn build_graph(road_nodes: &[Vec<i64>], pt: &dyn Fn(i64) -> Option<P2>) -> RoadGraph {
    let mut g = RoadGraph::default();
    let mut index: HashMap<i64, u32> = HashMap::new();
    for (ri, ids) in road_nodes.iter().enumerate() {
        let mut prev: Option<(u32, P2)> = None;
        for &id in ids.iter() {
            let Some(p) = pt(id) else {
                prev = None;
                continue;
            };
            let n = *index.entry(id).or_insert_with(|| {
                g.nodes.push(GraphNode { osm_id: id, pos: p });
                (g.nodes.len() - 1) as u32
            });
            if let Some((pn, pp)) = prev {
                if pn != n {
                    g.edges.push(GraphEdge { from: pn, to: n, length_m: mm(dist(pp, p)), road: ri as u32 });
                }
            }
            prev = Some((n, p));
        }
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lengths_parse_in_osm_units() {
        assert_eq!(parse_length_m("12"), Some(12.0));
        assert_eq!(parse_length_m("12.5 m"), Some(12.5));
        assert_eq!(parse_length_m("7,5m"), Some(7.5));
        assert!((parse_length_m("10'6\"").unwrap() - 3.2004).abs() < 1e-9);
        assert!((parse_length_m("20 ft").unwrap() - 6.096).abs() < 1e-9);
        assert_eq!(parse_length_m("tall"), None);
        assert_eq!(parse_length_m("-3"), None);
    }

    #[test]
    fn sidewalk_tags_resolve_per_side() {
        let t = |pairs: &[(&str, &str)]| sidewalk_sides(&Tags::from_pairs(pairs.iter().copied()));
        assert_eq!(t(&[("sidewalk", "both")]), (Some(true), Some(true)));
        assert_eq!(t(&[("sidewalk", "right")]), (Some(false), Some(true)));
        assert_eq!(t(&[("sidewalk", "separate")]), (Some(false), Some(false)));
        assert_eq!(t(&[("sidewalk:left", "yes")]), (Some(true), None));
        assert_eq!(t(&[("sidewalk:both", "no"), ("sidewalk:right", "yes")]), (Some(false), Some(true)));
        assert_eq!(t(&[]), (None, None));
    }

    #[test]
    fn rings_assemble_from_open_members() {
        let (a, b, c) = ([1i64, 2, 3][..].to_vec(), vec![3i64, 4, 5], vec![1i64, 6, 5]);
        let closed = vec![10i64, 11, 12, 10];
        let dangling = vec![20i64, 21];
        let rings = assemble_rings(&[&a, &b, &c, &closed, &dangling]);
        assert_eq!(rings.len(), 2);
        assert!(rings.iter().any(|r| r == &vec![10, 11, 12]));
        let big = rings.iter().find(|r| r.len() == 6).unwrap();
        let mut sorted = big.clone();
        sorted.sort();
        assert_eq!(sorted, vec![1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn widths_follow_width_then_lanes_then_defaults() {
        let t = |pairs: &[(&str, &str)]| Tags::from_pairs(pairs.iter().copied());
        assert_eq!(road_width_m(&t(&[("width", "8.5")]), RoadKind::Residential, false), 8.5);
        assert_eq!(road_width_m(&t(&[("lanes", "2")]), RoadKind::Primary, false), 6.5);
        assert_eq!(road_width_m(&t(&[("width", "0.3")]), RoadKind::Service, false), 3.5);
        assert_eq!(RoadKind::from_highway("primary_link"), Some((RoadKind::Primary, true)));
        assert_eq!(RoadKind::from_highway("track"), None);
        assert_eq!(RoadKind::from_highway("footway"), None);
    }

    #[test]
    fn gardens_hit_their_share() {
        let g = Gardens::new(Vec::new(), 0.4, 8.0, 3);
        let n = 40_000;
        let hits = (0..n)
            .filter(|&i| {
                let (e, n) = ((i % 200) as f64 * 3.1, (i / 200) as f64 * 3.1);
                g.is_vegetation(e, n)
            })
            .count();
        let share = hits as f64 / n as f64;
        assert!((share - 0.4).abs() < 0.08, "share {share}");
        assert!(!Gardens::new(Vec::new(), 0.0, 8.0, 3).is_vegetation(1.0, 2.0));
    }
}
