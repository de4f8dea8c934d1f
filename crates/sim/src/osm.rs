//! A minimal in-memory OpenStreetMap model: what the world builder needs, nothing more.
//!
//! Read from `.osm.pbf` with `osmpbf`, from OpenStreetMap XML (`.osm`, `.osm.gz`) with
//! `quick-xml`, or built by hand in tests. Node coordinates are kept for every node (16 bytes
//! each, sorted by id); tags only for the nodes the world uses (trees). Both readers keep exactly
//! the same things, so a world built from either encoding of an extract is identical.

use anyhow::{anyhow, bail, Context};
use l2rsi_core::geo::UtmCrs;
use osmpbf::{BlobDecode, BlobReader, Element, RelMemberType};
use quick_xml::events::{BytesStart, Event};
use quick_xml::XmlVersion;
use std::borrow::Cow;
use std::io::BufRead;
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
#[derive(Debug, Clone, Default, PartialEq)]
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

/// Degrees as the PBF reader returns them: rounded to whole nanodegrees (the finest PBF
/// granularity) and computed as `1e-9 * nano`, so XML exported from a PBF reads back bit-identical.
fn nano_degrees(v: f64) -> f64 {
    1e-9 * (v * 1e9).round()
}

/// An OSM element being read from XML, until its end tag.
enum XmlElement {
    Node {
        id: i64,
        lon: f64,
        lat: f64,
        tags: Tags,
    },
    Way(OsmWay),
    Relation(OsmRelation),
    /// `visible="false"` (history or change files): read past, kept nowhere.
    Skipped,
}

/// The values of `keys` among `e`'s attributes (entities resolved), in the order of `keys`.
fn xml_attrs<'e, const N: usize>(
    e: &'e BytesStart<'_>,
    keys: [&str; N],
    pos: u64,
) -> anyhow::Result<[Option<Cow<'e, str>>; N]> {
    let mut out = [const { None }; N];
    for a in e.attributes() {
        let a = a.map_err(|err| anyhow!("malformed attribute at byte {pos}: {err}"))?;
        if let Some(i) = keys.iter().position(|k| k.as_bytes() == a.key.as_ref()) {
            let v = a
                .normalized_value(XmlVersion::Implicit1_0)
                .map_err(|err| anyhow!("malformed attribute value at byte {pos}: {err}"))?;
            out[i] = Some(v);
        }
    }
    Ok(out)
}

/// The attribute `key` of element `<el>` (from [`xml_attrs`]), required, parsed as a `T`.
fn xml_req<T: std::str::FromStr>(
    v: &Option<Cow<'_, str>>,
    el: &str,
    key: &str,
    pos: u64,
) -> anyhow::Result<T> {
    let v = v.as_deref().ok_or_else(|| anyhow!("<{el}> at byte {pos} has no {key} attribute"))?;
    v.trim().parse().map_err(|_| anyhow!("<{el}> at byte {pos}: bad {key}=\"{v}\""))
}

/// A required coordinate attribute, finite, in nanodegrees like the PBF reader.
fn xml_deg(v: &Option<Cow<'_, str>>, el: &str, key: &str, pos: u64) -> anyhow::Result<f64> {
    let d: f64 = xml_req(v, el, key, pos)?;
    if !d.is_finite() || d.abs() > 360.0 {
        bail!("<{el}> at byte {pos}: bad {key}=\"{d}\"");
    }
    Ok(nano_degrees(d))
}

impl OsmData {
    /// Reads an extract, choosing the format by the file name: `.pbf` (`.osm.pbf`), `.osm`
    /// (OpenStreetMap XML) or `.gz` (`.osm.gz`, gzip-compressed XML). `on_progress` as in
    /// [`OsmData::read_pbf`].
    pub fn read_path(path: &Path, on_progress: impl FnMut(u64)) -> anyhow::Result<Self> {
        let name = path.file_name().map(|n| n.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
        let open = || {
            std::fs::File::open(path).with_context(|| format!("cannot open OSM extract {}", path.display()))
        };
        let xml_err = || format!("cannot read OSM extract {}", path.display());
        if name.ends_with(".pbf") {
            Self::read_pbf(path, on_progress)
        } else if name.ends_with(".osm") {
            let f = std::io::BufReader::with_capacity(1 << 16, open()?);
            Self::read_xml(f, on_progress).with_context(xml_err)
        } else if name.ends_with(".gz") {
            // Multi-member: pigz and bgzip write several gzip members.
            let gz = flate2::read::MultiGzDecoder::new(std::io::BufReader::new(open()?));
            let f = std::io::BufReader::with_capacity(1 << 16, gz);
            Self::read_xml(f, on_progress).with_context(xml_err)
        } else {
            bail!(
                "cannot read OSM extract {}: unknown format; accepted are .osm.pbf (.pbf), .osm \
                 (XML) and .osm.gz (gzip-compressed XML)",
                path.display()
            )
        }
    }

    /// Reads OpenStreetMap XML (`<osm>` with `<bounds>`, `<node>`, `<way>`, `<relation>`),
    /// streaming; keeps what [`OsmData::read_pbf`] keeps. Elements with `visible="false"` are
    /// skipped. Malformed XML, a missing or bad attribute, or a truncated file is an error naming
    /// the byte position (in the decompressed stream). `on_progress(elements)` as in `read_pbf`.
    pub fn read_xml<R: BufRead>(reader: R, mut on_progress: impl FnMut(u64)) -> anyhow::Result<Self> {
        let mut xml = quick_xml::Reader::from_reader(reader);
        xml.config_mut().check_end_names = true;
        let mut data = OsmData::default();
        let mut buf = Vec::new();
        let mut count = 0u64;
        let mut depth = 0usize;
        let mut seen_root = false;
        let mut current: Option<XmlElement> = None;
        loop {
            buf.clear();
            let pos = xml.buffer_position();
            let ev = xml
                .read_event_into(&mut buf)
                .map_err(|e| anyhow!("malformed OSM XML at byte {}: {e}", xml.error_position()))?;
            let (e, empty) = match ev {
                Event::Start(e) => (e, false),
                Event::Empty(e) => (e, true),
                Event::End(e) => {
                    depth = depth.saturating_sub(1);
                    if matches!(e.name().as_ref(), b"node" | b"way" | b"relation") {
                        data.push_xml(current.take());
                    }
                    continue;
                }
                Event::Eof => break,
                _ => continue,
            };
            if !seen_root {
                if e.name().as_ref() != b"osm" {
                    let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
                    bail!("not OpenStreetMap XML: root element <{name}> at byte {pos}, expected <osm>");
                }
                seen_root = true;
            }
            if !empty {
                depth += 1;
            }
            let name = e.name();
            match name.as_ref() {
                el @ (b"node" | b"way" | b"relation") => {
                    let el = std::str::from_utf8(el).unwrap_or_default();
                    if current.is_some() {
                        bail!("malformed OSM XML at byte {pos}: <{el}> inside another element");
                    }
                    let [id, visible, lat, lon] = xml_attrs(&e, ["id", "visible", "lat", "lon"], pos)?;
                    let new = if visible.as_deref() == Some("false") {
                        XmlElement::Skipped
                    } else {
                        let id: i64 = xml_req(&id, el, "id", pos)?;
                        let tags = Tags::default();
                        match el {
                            "node" => XmlElement::Node {
                                id,
                                lon: xml_deg(&lon, el, "lon", pos)?,
                                lat: xml_deg(&lat, el, "lat", pos)?,
                                tags,
                            },
                            "way" => XmlElement::Way(OsmWay { id, nodes: Vec::new(), tags }),
                            _ => XmlElement::Relation(OsmRelation { id, ways: Vec::new(), tags }),
                        }
                    };
                    count += 1;
                    if count % 100_000 == 0 {
                        on_progress(count);
                    }
                    if empty {
                        data.push_xml(Some(new));
                    } else {
                        current = Some(new);
                    }
                }
                b"tag" => {
                    let tags = match &mut current {
                        Some(XmlElement::Node { tags, .. }) => tags,
                        Some(XmlElement::Way(w)) => &mut w.tags,
                        Some(XmlElement::Relation(r)) => &mut r.tags,
                        // Tags of changesets or skipped elements.
                        Some(XmlElement::Skipped) | None => continue,
                    };
                    let [k, v] = xml_attrs(&e, ["k", "v"], pos)?;
                    let k = k.ok_or_else(|| anyhow!("<tag> at byte {pos} has no k attribute"))?;
                    let v = v.ok_or_else(|| anyhow!("<tag> at byte {pos} has no v attribute"))?;
                    tags.0.push((k.into_owned(), v.into_owned()));
                }
                b"nd" => {
                    if let Some(XmlElement::Way(w)) = &mut current {
                        let [r] = xml_attrs(&e, ["ref"], pos)?;
                        w.nodes.push(xml_req(&r, "nd", "ref", pos)?);
                    }
                }
                b"member" => {
                    if let Some(XmlElement::Relation(rel)) = &mut current {
                        let [t, r, role] = xml_attrs(&e, ["type", "ref", "role"], pos)?;
                        let t = t.ok_or_else(|| anyhow!("<member> at byte {pos} has no type attribute"))?;
                        let r: i64 = xml_req(&r, "member", "ref", pos)?;
                        if t == "way" {
                            rel.ways.push((r, role.map(Cow::into_owned).unwrap_or_default()));
                        }
                    }
                }
                b"bounds" if current.is_none() => {
                    let [a, b, c, d] = xml_attrs(&e, ["minlon", "minlat", "maxlon", "maxlat"], pos)?;
                    data.header_bbox = Some((
                        xml_deg(&a, "bounds", "minlon", pos)?,
                        xml_deg(&b, "bounds", "minlat", pos)?,
                        xml_deg(&c, "bounds", "maxlon", pos)?,
                        xml_deg(&d, "bounds", "maxlat", pos)?,
                    ));
                }
                _ => {}
            }
        }
        let end = xml.buffer_position();
        if !seen_root {
            bail!("not OpenStreetMap XML: no <osm> element (ended at byte {end})");
        }
        if depth > 0 || current.is_some() {
            bail!("truncated OSM XML: the file ends at byte {end} inside {depth} unclosed element(s)");
        }
        on_progress(count);
        data.finish();
        Ok(data)
    }

    /// Adds an element read from XML, with the same filtering as [`OsmData::push_element`].
    fn push_xml(&mut self, el: Option<XmlElement>) {
        match el {
            Some(XmlElement::Node { id, lon, lat, tags }) => {
                self.nodes.push((id, lon, lat));
                if node_is_interesting(&tags) {
                    self.tagged_nodes.push((id, tags));
                }
            }
            Some(XmlElement::Way(w)) => self.ways.push(w),
            Some(XmlElement::Relation(r)) if r.tags.is("type", "multipolygon") => self.relations.push(r),
            Some(XmlElement::Relation(_) | XmlElement::Skipped) | None => {}
        }
    }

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

    /// For an extract without a header box: drops the nodes that lie more than `margin_m`
    /// outside the dense core of the data (the 1–99 % quantile box of the way nodes of the
    /// dominant UTM zone), and the parts of ways that run there. Such extracts can hold a few
    /// nodes on another continent, which would otherwise stretch the raster across the globe.
    /// A way keeps its longest run of remaining nodes (never a chord across the gap), and is
    /// dropped when fewer than two remain. With a header box nothing changes (the box bounds
    /// the world). Returns how many nodes were dropped.
    pub fn drop_stray_nodes(&mut self, margin_m: f64) -> usize {
        if self.header_bbox.is_some_and(|h| h.0 < h.2 && h.1 < h.3) {
            return 0;
        }
        let Some((min_lon, min_lat, max_lon, max_lat)) = self.core_box() else { return 0 };
        let lat_m = 111_320.0;
        let lon_m = lat_m * ((min_lat + max_lat) / 2.0).to_radians().cos().max(0.05);
        let (dlon, dlat) = (margin_m / lon_m, margin_m / lat_m);
        let inside = |lon: f64, lat: f64| {
            lon >= min_lon - dlon && lon <= max_lon + dlon && lat >= min_lat - dlat && lat <= max_lat + dlat
        };
        let before = self.nodes.len();
        self.nodes.retain(|&(_, lon, lat)| inside(lon, lat));
        let dropped = before - self.nodes.len();
        if dropped > 0 {
            let nodes = &self.nodes;
            let known = |id: &i64| nodes.binary_search_by_key(id, |n| n.0).is_ok();
            for w in &mut self.ways {
                let (mut best, mut start) = (0..0, 0);
                for i in 0..=w.nodes.len() {
                    if i == w.nodes.len() || !known(&w.nodes[i]) {
                        if i - start > best.len() {
                            best = start..i;
                        }
                        start = i + 1;
                    }
                }
                if best.len() < w.nodes.len() {
                    w.nodes = w.nodes[best].to_vec();
                }
            }
            self.ways.retain(|w| w.nodes.len() >= 2);
            self.tagged_nodes.retain(|(id, _)| known(id));
        }
        dropped
    }

    /// The 1–99 % quantile box of the way nodes in the dominant UTM zone.
    fn core_box(&self) -> Option<(f64, f64, f64, f64)> {
        let (lons, lats) = self.sorted_way_coords(Some(self.dominant_zone()?))?;
        let n = lons.len() - 1;
        let q = |v: &[f64], f: f64| v[(f * n as f64).round() as usize];
        Some((q(&lons, 0.01), q(&lats, 0.01), q(&lons, 0.99), q(&lats, 0.99)))
    }

    /// Longitudes and latitudes (each sorted) of the nodes that ways use, only those in `zone`
    /// when one is given; `None` when there are none.
    fn sorted_way_coords(&self, zone: Option<UtmCrs>) -> Option<(Vec<f64>, Vec<f64>)> {
        let (mut lons, mut lats) = (Vec::new(), Vec::new());
        for w in &self.ways {
            for (lon, lat) in w.nodes.iter().filter_map(|&id| self.node(id)) {
                if zone.is_none_or(|z| UtmCrs::for_lon_lat(lon, lat) == z) {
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
        Some((lons, lats))
    }

    /// `(lon, lat)` of a node.
    pub fn node(&self, id: i64) -> Option<(f64, f64)> {
        self.nodes.binary_search_by_key(&id, |n| n.0).ok().map(|i| (self.nodes[i].1, self.nodes[i].2))
    }

    pub fn way(&self, id: i64) -> Option<&OsmWay> {
        self.ways.binary_search_by_key(&id, |w| w.id).ok().map(|i| &self.ways[i])
    }

    /// The UTM zone (and hemisphere) that holds the most way nodes: where the data is, even
    /// when a few of its ways lie somewhere else entirely.
    pub fn dominant_zone(&self) -> Option<UtmCrs> {
        let mut counts: std::collections::HashMap<UtmCrs, usize> = std::collections::HashMap::new();
        for w in &self.ways {
            for &id in &w.nodes {
                if let Some((lon, lat)) = self.node(id) {
                    *counts.entry(UtmCrs::for_lon_lat(lon, lat)).or_default() += 1;
                }
            }
        }
        // Ties go to the lower EPSG code, so the choice does not depend on hash order.
        counts.into_iter().max_by_key(|&(z, n)| (n, std::cmp::Reverse(z.epsg()))).map(|(z, _)| z)
    }

    /// The area the extract covers, `(min_lon, min_lat, max_lon, max_lat)`: the header box
    /// clipped to the nodes that ways use. Without a header box, the 0.5–99.5 % quantiles of
    /// those nodes, because extracts keep whole ways and a few run far outside the area.
    pub fn data_extent(&self) -> Option<(f64, f64, f64, f64)> {
        // Without a header box, stray data far away (another zone, another continent) must not
        // stretch the extent: only the way nodes of the dominant UTM zone count.
        let zone = if self.header_bbox.is_none() { self.dominant_zone() } else { None };
        let (lons, lats) = self.sorted_way_coords(zone)?;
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

fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\n' => out.push_str("&#10;"),
            '\r' => out.push_str("&#13;"),
            '\t' => out.push_str("&#9;"),
            c => out.push(c),
        }
    }
    out
}

fn write_tags(out: &mut String, tags: &Tags) {
    for (k, v) in &tags.0 {
        out.push_str(&format!("    <tag k=\"{}\" v=\"{}\"/>\n", escape(k), escape(v)));
    }
}

/// This extract as OpenStreetMap XML (what [`OsmData`] holds: nodes, their tags, ways and
/// way members of relations). Tests read it back to check the XML reader against the PBF one.
pub fn to_xml(data: &OsmData) -> String {
    let mut out = String::from("<?xml version='1.0' encoding='UTF-8'?>\n<osm version=\"0.6\">\n");
    if let Some((a, b, c, d)) = data.header_bbox {
        out.push_str(&format!("  <bounds minlon=\"{a}\" minlat=\"{b}\" maxlon=\"{c}\" maxlat=\"{d}\"/>\n"));
    }
    for &(id, lon, lat) in &data.nodes {
        let tags = data.tagged_nodes.binary_search_by_key(&id, |t| t.0).ok().map(|i| &data.tagged_nodes[i].1);
        match tags {
            Some(tags) => {
                out.push_str(&format!("  <node id=\"{id}\" lat=\"{lat}\" lon=\"{lon}\">\n"));
                write_tags(&mut out, tags);
                out.push_str("  </node>\n");
            }
            None => out.push_str(&format!("  <node id=\"{id}\" lat=\"{lat}\" lon=\"{lon}\"/>\n")),
        }
    }
    for w in &data.ways {
        out.push_str(&format!("  <way id=\"{}\">\n", w.id));
        for n in &w.nodes {
            out.push_str(&format!("    <nd ref=\"{n}\"/>\n"));
        }
        write_tags(&mut out, &w.tags);
        out.push_str("  </way>\n");
    }
    for r in &data.relations {
        out.push_str(&format!("  <relation id=\"{}\">\n", r.id));
        for (id, role) in &r.ways {
            out.push_str(&format!("    <member type=\"way\" ref=\"{id}\" role=\"{}\"/>\n", escape(role)));
        }
        write_tags(&mut out, &r.tags);
        out.push_str("  </relation>\n");
    }
    out.push_str("</osm>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    const HAND_XML: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6" generator="hand">
  <bounds minlat="43.72" minlon="7.40" maxlat="43.75" maxlon="7.44"/>
  <node id="3" lat="43.731" lon="7.421"/>
  <node id="1" lat="43.730" lon="7.420" version="2">
    <tag k="natural" v="tree"/>
    <tag k="leaf_type" v="broadleaved"/>
  </node>
  <node id="2" lat="43.7305" lon="-7.4205"><tag k="amenity" v="bench"/></node>
  <node id="4" lat='43.7315' lon='7.4215'></node>
  <node id="5" visible="false" version="3"/>
  <way id="12"><nd ref="3"/><nd ref="4"/></way>
  <way id="10">
    <nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="1"/>
    <tag k="building" v="yes"/>
    <tag k="name" v="Caf&#233; &quot;L&apos;Ouest&quot;&#10;&#x2764;"/>
  </way>
  <way id="11" visible="false"><nd ref="1"/><tag k="building" v="no"/></way>
  <relation id="21"><member type="way" ref="10" role=""/><tag k="type" v="route"/></relation>
  <relation id="20">
    <member type="way" ref="10" role="outer"/>
    <member type="node" ref="1" role="label"/>
    <member type="way" ref="12" role="inner"/>
    <member type="way" ref="13"/>
    <tag k="type" v="multipolygon"/>
    <tag k="name" v="Jardin &amp; Parc &lt;Ouest&gt;"/>
  </relation>
  <changeset id="99"><tag k="comment" v="ignored"/></changeset>
</osm>
"#;

    fn hand_expected() -> OsmData {
        let d = nano_degrees;
        let mut data = OsmData {
            nodes: vec![
                (3, d(7.421), d(43.731)),
                (1, d(7.420), d(43.730)),
                (2, d(-7.4205), d(43.7305)),
                (4, d(7.4215), d(43.7315)),
            ],
            tagged_nodes: vec![(1, Tags::from_pairs([("natural", "tree"), ("leaf_type", "broadleaved")]))],
            ways: vec![
                OsmWay { id: 12, nodes: vec![3, 4], tags: Tags::default() },
                OsmWay {
                    id: 10,
                    nodes: vec![1, 2, 3, 1],
                    tags: Tags::from_pairs([("building", "yes"), ("name", "Café \"L'Ouest\"\n❤")]),
                },
            ],
            relations: vec![OsmRelation {
                id: 20,
                ways: vec![(10, "outer".into()), (12, "inner".into()), (13, String::new())],
                tags: Tags::from_pairs([("type", "multipolygon"), ("name", "Jardin & Parc <Ouest>")]),
            }],
            header_bbox: Some((d(7.40), d(43.72), d(7.44), d(43.75))),
        };
        data.finish();
        data
    }

    #[test]
    fn xml_reader_keeps_what_the_pbf_reader_keeps() {
        let mut calls = Vec::new();
        let data = OsmData::read_xml(HAND_XML.as_bytes(), |n| calls.push(n)).unwrap();
        assert_eq!(data, hand_expected());
        assert_eq!(calls, vec![10], "one final progress call with the element count");
        assert!((data.node(2).unwrap().0 + 7.4205).abs() < 1e-12);
        assert_eq!(data.way(10).unwrap().tags.get("name"), Some("Café \"L'Ouest\"\n❤"));
    }
    fn gzip(s: &str) -> Vec<u8> {
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        gz.write_all(s.as_bytes()).unwrap();
        gz.finish().unwrap()
    }

    #[test]
    fn monaco_pbf_written_as_xml_reads_back_identical() {
        // The shared data folder: L2RSI_SHARED_DIR, else `shared` beside the repository.
        let dir = std::env::var("L2RSI_SHARED_DIR")
            .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared").to_string());
        let path = &format!("{dir}/data/osm/monaco-2016.osm.pbf");
        if !Path::new(path).exists() {
            assert!(
                std::env::var("L2RSI_TEST_DATA").as_deref() != Ok("require"),
                "L2RSI_TEST_DATA=require but the shared data is missing"
            );
            eprintln!("SKIPPED monaco_pbf_written_as_xml_reads_back_identical: {path} is missing");
            return;
        }
        let pbf = OsmData::read_path(Path::new(path), |_| {}).unwrap();
        assert!(pbf.nodes.len() > 10_000 && pbf.ways.len() > 1000 && !pbf.relations.is_empty());
        assert!(!pbf.tagged_nodes.is_empty() && pbf.header_bbox.is_some());
        let xml = to_xml(&pbf);
        let back = OsmData::read_xml(xml.as_bytes(), |_| {}).unwrap();
        assert_eq!(back.nodes.len(), pbf.nodes.len());
        assert_eq!(back.ways.len(), pbf.ways.len());
        assert_eq!(back.relations.len(), pbf.relations.len());
        assert!(back == pbf, "XML round trip of the Monaco extract differs");

        let dir = tempfile::tempdir().unwrap();
        let gz = dir.path().join("monaco.osm.gz");
        std::fs::write(&gz, gzip(&xml)).unwrap();
        assert!(OsmData::read_path(&gz, |_| {}).unwrap() == pbf);
    }

    #[test]
    fn read_path_picks_the_format_by_extension() {
        let dir = tempfile::tempdir().unwrap();
        let expected = hand_expected();
        let osm = dir.path().join("hand.osm");
        std::fs::write(&osm, HAND_XML).unwrap();
        assert_eq!(OsmData::read_path(&osm, |_| {}).unwrap(), expected);

        // Gzip, also with two concatenated members (pigz, bgzip).
        let (a, b) = HAND_XML.split_at(HAND_XML.len() / 2);
        let mut two = gzip(a);
        two.extend(gzip(b));
        for (name, bytes) in [("hand.osm.gz", gzip(HAND_XML)), ("HAND.OSM.GZ", two)] {
            let p = dir.path().join(name);
            std::fs::write(&p, bytes).unwrap();
            assert_eq!(OsmData::read_path(&p, |_| {}).unwrap(), expected, "{name}");
        }

        let txt = dir.path().join("hand.txt");
        std::fs::write(&txt, HAND_XML).unwrap();
        let e = OsmData::read_path(&txt, |_| {}).unwrap_err().to_string();
        assert!(e.contains(".osm.pbf") && e.contains(".osm.gz") && e.contains("hand.txt"), "{e}");

        let e = format!("{:#}", OsmData::read_path(&dir.path().join("missing.osm"), |_| {}).unwrap_err());
        assert!(e.contains("missing.osm"), "{e}");
        // Not gzip at all, and XML passed off as PBF.
        let plain = dir.path().join("plain.osm.gz");
        std::fs::write(&plain, HAND_XML).unwrap();
        let e = format!("{:#}", OsmData::read_path(&plain, |_| {}).unwrap_err());
        assert!(e.contains("plain.osm.gz"), "{e}");
        let fake = dir.path().join("fake.osm.pbf");
        std::fs::write(&fake, HAND_XML).unwrap();
        assert!(OsmData::read_path(&fake, |_| {}).is_err());
    }

    #[test]
    fn malformed_xml_is_an_error_with_a_byte_position() {
        let el = |body: &str| format!("<osm version=\"0.6\">\n{body}\n</osm>\n");
        let cases = [
            ("truncated", HAND_XML[..HAND_XML.len() / 2].to_string()),
            ("no closing root", "<osm><node id=\"1\" lat=\"1\" lon=\"2\"/>".to_string()),
            ("mismatched end", el("<way id=\"1\"><nd ref=\"1\"/></node>")),
            ("missing lat", el("<node id=\"1\" lon=\"2\"/>")),
            ("missing id", el("<way><nd ref=\"1\"/></way>")),
            ("bad id", el("<node id=\"x1\" lat=\"1\" lon=\"2\"/>")),
            ("bad lon", el("<node id=\"1\" lat=\"1\" lon=\"NaN\"/>")),
            ("missing ref", el("<way id=\"1\"><nd/></way>")),
            ("missing member type", el("<relation id=\"1\"><member ref=\"1\"/></relation>")),
            ("missing tag v", el("<node id=\"1\" lat=\"1\" lon=\"2\"><tag k=\"a\"/></node>")),
            ("unknown entity", el("<way id=\"1\"><tag k=\"a\" v=\"&eacute;\"/></way>")),
            ("unquoted attribute", el("<node id=1 lat=\"1\" lon=\"2\"/>")),
            ("nested", el("<way id=\"1\"><node id=\"1\" lat=\"1\" lon=\"2\"/></way>")),
            ("other root", "<gpx><trk/></gpx>".to_string()),
            ("empty", String::new()),
            ("binary", "\u{1}\u{2}garbage<<>>".to_string()),
        ];
        for (what, xml) in cases {
            let r = OsmData::read_xml(xml.as_bytes(), |_| {});
            let e = format!("{:#}", r.expect_err(what));
            eprintln!("{what}: {e}");
            assert!(e.contains("byte"), "{what}: {e}");
        }
    }

    /// An extract without a header box whose data sits in one place, plus a few ways on another
    /// continent (2 % of the way nodes): the zone and the extent are those of the data.
    #[test]
    fn stray_ways_far_away_move_neither_the_zone_nor_the_extent() {
        let mut d = OsmData::default();
        let road = Tags::from_pairs([("highway", "residential")]);
        let mut id = 0i64;
        let mut way = |d: &mut OsmData, lon0: f64, lat0: f64, n: usize| {
            let first = id + 1;
            for k in 0..n {
                id += 1;
                d.nodes.push((id, lon0 + k as f64 * 1e-4, lat0));
            }
            d.ways.push(OsmWay { id: first, nodes: (first..=id).collect(), tags: road.clone() });
        };
        for r in 0..60 {
            way(&mut d, 7.40, 43.72 + r as f64 * 2e-4, 50); // Monaco: EPSG:32632
        }
        way(&mut d, 174.76, -36.85, 30); // Auckland: EPSG:32760
        way(&mut d, -122.42, 37.77, 30); // San Francisco: EPSG:32610
        assert_eq!(d.dominant_zone().map(|z| z.epsg()), Some(32632));
        let (min_lon, min_lat, max_lon, max_lat) = d.data_extent().unwrap();
        assert!((7.39..=7.41).contains(&min_lon) && max_lon < 7.41, "{min_lon} {max_lon}");
        assert!((43.71..=43.74).contains(&min_lat) && max_lat < 43.74, "{min_lat} {max_lat}");
        // With a header box the header decides, as before.
        d.header_bbox = Some((-180.0, -90.0, 180.0, 90.0));
        assert!(d.data_extent().unwrap().0 < -122.0);
        // Dropping the strays (no header box): the two far ways go, and a Monaco way with one
        // node misplaced far away keeps its longest part (nodes 11..=50), not a chord over it.
        d.header_bbox = None;
        let misplaced = d.nodes.iter().position(|n| n.0 == 10).unwrap();
        d.nodes[misplaced] = (10, 151.2, -33.9); // Sydney
        let (nodes, ways) = (d.nodes.len(), d.ways.len());
        assert_eq!(d.drop_stray_nodes(5_000.0), 61);
        assert_eq!((d.nodes.len(), d.ways.len()), (nodes - 61, ways - 2));
        assert_eq!(d.ways[0].nodes, (11..=50).collect::<Vec<i64>>());
        assert!(d.ways[1..].iter().all(|w| w.nodes.len() == 50));
        assert_eq!(d.drop_stray_nodes(5_000.0), 0, "idempotent");
    }
}
