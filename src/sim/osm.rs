//! A minimal in-memory OpenStreetMap model: what the world builder needs, nothing more.
//!
//! Read from `.osm.pbf` with `osmpbf`, or built by hand in tests. Node coordinates are kept for
//! every node (16 bytes each, sorted by id); tags only for the nodes the world uses (trees).

use osmpbf::{BlobDecode, BlobReader, Element, RelMemberType};
use std::path::Path;

/// Tags as `(key, value)` pairs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tags(pub Vec<(String, String)>);

impl Tags {
    pub fn get(&self, key: &str) -> Option<&str> {
        self.0.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
    }

    pub fn is(&self, key: &str, value: &str) -> bool {
        self.get(key) == Some(value)
    }

    pub fn has(&self, key: &str) -> bool {
        self.get(key).is_some()
    }

    pub fn from_pairs<'a>(pairs: impl IntoIterator<Item = (&'a str, &'a str)>) -> Self {
        Self(pairs.into_iter().map(|(k, v)| (k.to_string(), v.to_string())).collect())
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct OsmWay {
    pub id: i64,
    pub nodes: Vec<i64>,
    pub tags: Tags,
}

#[derive(Debug, Clone, PartialEq)]
pub struct OsmRelation {
    pub id: i64,
    /// Way members only, with their role (`outer`, `inner`, …).
    pub ways: Vec<(i64, String)>,
    pub tags: Tags,
}

/// Parsed OpenStreetMap data.
#[derive(Debug, Clone, Default)]
pub struct OsmData {
    /// `(id, lon, lat)` for every node, sorted by id after [`OsmData::finish`].
    pub nodes: Vec<(i64, f64, f64)>,
    /// Tagged nodes the world uses (`natural=tree`), sorted by id.
    pub tagged_nodes: Vec<(i64, Tags)>,
    /// Ways, sorted by id.
    pub ways: Vec<OsmWay>,
    /// Relations of `type=multipolygon`.
    pub relations: Vec<OsmRelation>,
    /// The extract's bounding box from the file header `(min_lon, min_lat, max_lon, max_lat)`.
    pub header_bbox: Option<(f64, f64, f64, f64)>,
}

/// Nodes whose tags we keep.
fn node_is_interesting(tags: &Tags) -> bool {
    tags.is("natural", "tree")
}

impl OsmData {
    /// Reads an `.osm.pbf` extract; `on_progress(elements)` is called every 100,000 elements.
    pub fn read_pbf(path: &Path, mut on_progress: impl FnMut(u64)) -> anyhow::Result<Self> {
        let err = |e: osmpbf::Error| anyhow::anyhow!("cannot read OSM extract {}: {e}", path.display());
        let reader = BlobReader::from_path(path).map_err(err)?;
        let mut data = OsmData::default();
        let mut count = 0u64;
        for blob in reader {
            match blob.map_err(err)?.decode().map_err(err)? {
                BlobDecode::OsmHeader(h) => {
                    data.header_bbox = h.bbox().map(|b| (b.left, b.bottom, b.right, b.top));
                }
                BlobDecode::OsmData(block) => block.for_each_element(|el| {
                    data.push_element(el);
                    count += 1;
                    if count % 100_000 == 0 {
                        on_progress(count);
                    }
                }),
                BlobDecode::Unknown(_) => {}
            }
        }
        on_progress(count);
        data.finish();
        Ok(data)
    }

    fn push_element(&mut self, el: Element<'_>) {
        let tags_of = |it: &mut dyn Iterator<Item = (&str, &str)>| {
            Tags(it.map(|(k, v)| (k.into(), v.into())).collect())
        };
        match el {
            Element::Node(n) => {
                self.nodes.push((n.id(), n.lon(), n.lat()));
                let tags = tags_of(&mut n.tags());
                if node_is_interesting(&tags) {
                    self.tagged_nodes.push((n.id(), tags));
                }
            }
            Element::DenseNode(n) => {
                self.nodes.push((n.id(), n.lon(), n.lat()));
                // Cheap pre-check before allocating strings for every node's tags.
                if n.tags().any(|(k, v)| k == "natural" && v == "tree") {
                    self.tagged_nodes.push((n.id(), tags_of(&mut n.tags())));
                }
            }
            Element::Way(w) => {
                self.ways.push(OsmWay {
                    id: w.id(),
                    nodes: w.refs().collect(),
                    tags: tags_of(&mut w.tags()),
                });
            }
            Element::Relation(r) => {
                let tags = tags_of(&mut r.tags());
                if tags.is("type", "multipolygon") {
                    let ways = r
                        .members()
                        .filter(|m| m.member_type == RelMemberType::Way)
                        .map(|m| (m.member_id, m.role().unwrap_or("").to_string()))
                        .collect();
                    self.relations.push(OsmRelation { id: r.id(), ways, tags });
                }
            }
        }
    }

    /// Sorts the tables for lookups (call after building by hand).
    pub fn finish(&mut self) {
        self.nodes.sort_unstable_by_key(|n| n.0);
        self.nodes.dedup_by_key(|n| n.0);
        self.tagged_nodes.sort_unstable_by_key(|n| n.0);
        self.ways.sort_unstable_by_key(|w| w.id);
    }

    /// `(lon, lat)` of a node.
    pub fn node(&self, id: i64) -> Option<(f64, f64)> {
        self.nodes.binary_search_by_key(&id, |n| n.0).ok().map(|i| (self.nodes[i].1, self.nodes[i].2))
    }

    pub fn way(&self, id: i64) -> Option<&OsmWay> {
        self.ways.binary_search_by_key(&id, |w| w.id).ok().map(|i| &self.ways[i])
    }

    /// The area the extract covers, `(min_lon, min_lat, max_lon, max_lat)`: the header box
    /// clipped to the nodes that ways use. Without a header box, the 0.5–99.5 % quantiles of
    /// those nodes, because extracts keep whole ways and a few run far outside the area.
    pub fn data_extent(&self) -> Option<(f64, f64, f64, f64)> {
        let mut lons = Vec::new();
        let mut lats = Vec::new();
        for w in &self.ways {
            for &id in &w.nodes {
                if let Some((lon, lat)) = self.node(id) {
                    lons.push(lon);
                    lats.push(lat);
                }
            }
        }
        if lons.is_empty() {
            return None;
        }
        lons.sort_unstable_by(f64::total_cmp);
        lats.sort_unstable_by(f64::total_cmp);
        let n = lons.len() - 1;
        let full = (lons[0], lats[0], lons[n], lats[n]);
        match self.header_bbox {
            Some(h) if h.0 < h.2 && h.1 < h.3 => {
                let c = (h.0.max(full.0), h.1.max(full.1), h.2.min(full.2), h.3.min(full.3));
                (c.0 < c.2 && c.1 < c.3).then_some(c)
            }
            // Small (hand-built) data has no outliers worth trimming.
            _ if n < 2000 => Some(full),
            _ => {
                let q = |v: &[f64], f: f64| v[(f * n as f64).round() as usize];
                Some((q(&lons, 0.005), q(&lats, 0.005), q(&lons, 0.995), q(&lats, 0.995)))
            }
        }
    }
}
