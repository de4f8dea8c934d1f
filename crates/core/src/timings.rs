//! Per-stage wall time of one query, reported in answers and observed by the metrics.

use serde::{Deserialize, Serialize};

/// Per-stage wall time of one query in milliseconds.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StageTimings {
    /// Point cloud or PNG to a north-up BEV.
    pub bev_ms: f64,
    /// BEV to descriptor (the encoder).
    pub embed_ms: f64,
    /// Descriptor search over the map.
    pub search_ms: f64,
    /// Spatio-temporal refinement (0 for a single query).
    pub refine_ms: f64,
}
