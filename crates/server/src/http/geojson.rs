//! RFC 7946 GeoJSON answers (`Accept: application/geo+json`): ranked submap centres of a
//! localisation, and a session's answers (estimates and candidates) and track. Coordinates are
//! `[lon, lat]` in WGS84, rounded to 1e-7° (about 1 cm).

use crate::app::localize::{LocalizeResult, RankedSubmap, StageTimings};
use crate::app::sessions::QueryResult;
use serde::Serialize;
use utoipa::ToSchema;

/// Rounds a coordinate to 1e-7°.
pub fn round7(v: f64) -> f64 {
    (v * 1e7).round() / 1e7
}

/// A GeoJSON Point (`[lon, lat]`).
#[derive(Debug, Serialize, ToSchema)]
pub struct PointGeometry {
    /// Always `Point`.
    #[serde(rename = "type")]
    #[schema(example = "Point")]
    pub kind: &'static str,
    /// `[lon, lat]`, WGS84 degrees.
    pub coordinates: [f64; 2],
}

impl PointGeometry {
    pub fn new(lon: f64, lat: f64) -> Self {
        Self { kind: "Point", coordinates: [round7(lon), round7(lat)] }
    }
}

/// One ranked submap centre.
#[derive(Debug, Serialize, ToSchema)]
pub struct SubmapFeature {
    /// Always `Feature`.
    #[serde(rename = "type")]
    #[schema(example = "Feature")]
    pub kind: &'static str,
    pub geometry: PointGeometry,
    pub properties: RankedSubmap,
}

/// What a localisation's FeatureCollection says besides its features.
#[derive(Debug, Serialize, ToSchema)]
pub struct LocalizeSummary {
    pub map: String,
    pub model: String,
    pub timings: StageTimings,
}

/// The top-N submaps of a localisation as a FeatureCollection, best first.
#[derive(Debug, Serialize, ToSchema)]
pub struct LocalizeFeatureCollection {
    /// Always `FeatureCollection`.
    #[serde(rename = "type")]
    #[schema(example = "FeatureCollection")]
    pub kind: &'static str,
    pub features: Vec<SubmapFeature>,
    pub properties: LocalizeSummary,
}

impl From<LocalizeResult> for LocalizeFeatureCollection {
    fn from(r: LocalizeResult) -> Self {
        let features = r
            .candidates
            .into_iter()
            .map(|c| SubmapFeature {
                kind: "Feature",
                geometry: PointGeometry::new(c.lon, c.lat),
                properties: c,
            })
            .collect();
        Self {
            kind: "FeatureCollection",
            features,
            properties: LocalizeSummary { map: r.map, model: r.model, timings: r.timings },
        }
    }
}

/// Properties of a session answer's estimate feature.
#[derive(Debug, Serialize, ToSchema)]
pub struct EstimateProperties {
    pub seq: u64,
    pub timestamp: Option<f64>,
    pub trusted: bool,
    pub easting: f64,
    pub northing: f64,
    /// √ of the covariance's largest eigenvalue (m).
    pub sigma_major_m: f64,
    pub error_m: Option<f64>,
    pub replayed: bool,
}

/// One estimate of a session answer.
#[derive(Debug, Serialize, ToSchema)]
pub struct EstimateFeature {
    /// Always `Feature`.
    #[serde(rename = "type")]
    #[schema(example = "Feature")]
    pub kind: &'static str,
    pub geometry: PointGeometry,
    pub properties: EstimateProperties,
}

/// A session batch's answers as a FeatureCollection: one Point per answer that has an estimate,
/// in sequence order.
#[derive(Debug, Serialize, ToSchema)]
pub struct EstimateFeatureCollection {
    /// Always `FeatureCollection`.
    #[serde(rename = "type")]
    #[schema(example = "FeatureCollection")]
    pub kind: &'static str,
    pub features: Vec<EstimateFeature>,
}

impl EstimateFeatureCollection {
    pub fn from_results<'a>(results: impl IntoIterator<Item = &'a QueryResult>) -> Self {
        let features = results
            .into_iter()
            .filter_map(|r| {
                let e = r.estimate.as_ref()?;
                Some(EstimateFeature {
                    kind: "Feature",
                    geometry: PointGeometry::new(e.lon, e.lat),
                    properties: EstimateProperties {
                        seq: r.seq,
                        timestamp: r.timestamp,
                        trusted: r.trusted,
                        easting: e.easting,
                        northing: e.northing,
                        sigma_major_m: e.sigma_major_m,
                        error_m: r.error_m,
                        replayed: r.replayed,
                    },
                })
            })
            .collect();
        Self { kind: "FeatureCollection", features }
    }
}

/// A GeoJSON LineString (`[[lon, lat], …]`).
#[derive(Debug, Serialize, ToSchema)]
pub struct LineStringGeometry {
    /// Always `LineString`.
    #[serde(rename = "type")]
    #[schema(example = "LineString")]
    pub kind: &'static str,
    /// `[lon, lat]` pairs, WGS84 degrees.
    pub coordinates: Vec<[f64; 2]>,
}

/// Properties of a session's track feature.
#[derive(Debug, Serialize, ToSchema)]
pub struct TrackProperties {
    /// Sequence numbers of the first and the last point.
    pub first_seq: u64,
    pub last_seq: u64,
    /// What fixes the track's position: its last point is the last estimate.
    #[schema(example = "last_estimate")]
    pub placed_at: &'static str,
}

/// The dead-reckoned track placed at the last estimate.
#[derive(Debug, Serialize, ToSchema)]
pub struct TrackFeature {
    /// Always `Feature`.
    #[serde(rename = "type")]
    #[schema(example = "Feature")]
    pub kind: &'static str,
    pub geometry: LineStringGeometry,
    pub properties: TrackProperties,
}

/// A feature of a session: its last estimate or its track.
#[derive(Debug, Serialize, ToSchema)]
#[serde(untagged)]
pub enum SessionFeature {
    Estimate(EstimateFeature),
    Track(TrackFeature),
}

/// What a session's FeatureCollection says besides its features.
#[derive(Debug, Serialize, ToSchema)]
pub struct SessionSummaryProperties {
    pub id: String,
    pub map: String,
    pub query_count: u64,
    pub last_seq: Option<u64>,
}

/// A session as a FeatureCollection: the last answer's estimate (a Point) and, with
/// `?track=true`, the dead-reckoned track placed at that estimate (a LineString).
#[derive(Debug, Serialize, ToSchema)]
pub struct SessionFeatureCollection {
    /// Always `FeatureCollection`.
    #[serde(rename = "type")]
    #[schema(example = "FeatureCollection")]
    pub kind: &'static str,
    pub features: Vec<SessionFeature>,
    pub properties: SessionSummaryProperties,
}

impl SessionFeatureCollection {
    pub fn new(info: &crate::app::sessions::SessionInfo, track: Option<Vec<(u64, f64, f64)>>) -> Self {
        let mut features: Vec<SessionFeature> = EstimateFeatureCollection::from_results(info.last.iter())
            .features
            .into_iter()
            .map(SessionFeature::Estimate)
            .collect();
        if let Some(track) = track.filter(|t| !t.is_empty()) {
            features.push(SessionFeature::Track(TrackFeature {
                kind: "Feature",
                properties: TrackProperties {
                    first_seq: track[0].0,
                    last_seq: track[track.len() - 1].0,
                    placed_at: "last_estimate",
                },
                geometry: LineStringGeometry {
                    kind: "LineString",
                    coordinates: track.iter().map(|&(_, lon, lat)| [round7(lon), round7(lat)]).collect(),
                },
            }));
        }
        Self {
            kind: "FeatureCollection",
            features,
            properties: SessionSummaryProperties {
                id: info.id.clone(),
                map: info.map.clone(),
                query_count: info.query_count,
                last_seq: info.last_seq,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coordinates_are_lon_lat_rounded_to_1e7() {
        let p = PointGeometry::new(11.575_123_456_78, 48.137_987_654_32);
        assert_eq!(p.coordinates, [11.575_123_5, 48.137_987_7]);
        let v = serde_json::to_value(&p).unwrap();
        assert_eq!(v["type"], "Point");
    }
}
