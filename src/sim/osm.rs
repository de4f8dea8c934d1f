//! A minimal in-memory OpenStreetMap model: what the world builder needs, nothing more.
//!
//! Read from `.osm.pbf` with `osmpbf`, or built by hand in tests. Node coordinates are kept for
//! every node (16 bytes each, sorted by id); tags only for the nodes the world uses (trees).

use osmpbf::{Element, ElementReader, RelMemberType};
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
}

/// Nodes whose tags we keep.
fn node_is_interesting(tags: &Tags) -> bool {
    tags.is("natural", "tree")
}

impl OsmData {
    /// Reads an `.osm.pbf` extract; `on_element` is called every 100,000 elements (progress).
    pub fn read_pbf(path: &Path, mut on_progress: impl FnMut(u64)) -> anyhow::Result<Self> {
        let reader = ElementReader::from_path(path)
            .map_err(|e| anyhow::anyhow!("cannot open OSM extract {}: {e}", path.display()))?;
        let mut data = OsmData::default();
        let mut count = 0u64;
        let tags_of = |it: &mut dyn Iterator<Item = (&str, &str)>| {
            Tags(it.map(|(k, v)| (k.into(), v.into())).collect())
        };
        reader
            .for_each(|el| {
                match el {
                    Element::Node(n) => {
                        data.nodes.push((n.id(), n.lon(), n.lat()));
                        let tags = tags_of(&mut n.tags());
                        if node_is_interesting(&tags) {
                            data.tagged_nodes.push((n.id(), tags));
                        }
                    }
                    Element::DenseNode(n) => {
                        data.nodes.push((n.id(), n.lon(), n.lat()));
                        // Cheap pre-check before allocating strings for every node's tags.
                        if n.tags().any(|(k, v)| k == "natural" && v == "tree") {
                            data.tagged_nodes.push((n.id(), tags_of(&mut n.tags())));
                        }
                    }
                    Element::Way(w) => {
                        data.ways.push(OsmWay {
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
                            data.relations.push(OsmRelation { id: r.id(), ways, tags });
                        }
                    }
                }
                count += 1;
                if count % 100_000 == 0 {
                    on_progress(count);
                }
            })
            .map_err(|e| anyhow::anyhow!("cannot read OSM extract {}: {e}", path.display()))?;
        on_progress(count);
        data.finish();
        Ok(data)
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

    /// `(lon, lat)` extent `(min_lon, min_lat, max_lon, max_lat)` of the nodes ways use.
    pub fn way_node_extent(&self) -> Option<(f64, f64, f64, f64)> {
        let mut ext: Option<(f64, f64, f64, f64)> = None;
        for w in &self.ways {
            for &id in &w.nodes {
                if let Some((lon, lat)) = self.node(id) {
                    let e = ext.get_or_insert((lon, lat, lon, lat));
                    *e = (e.0.min(lon), e.1.min(lat), e.2.max(lon), e.3.max(lat));
                }
            }
        }
        ext
    }
}
