//! The world's types: roads, strips, areas, buildings, trees, the road graph, settings.

use crate::draw::{self, bbox, P2};
use crate::noise::{self};
use l2rsi_core::geo::UtmCrs;
use l2rsi_core::raster::Bounds;
use serde::{Deserialize, Serialize};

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
