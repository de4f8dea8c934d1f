//! `stpe-recover`: STPE (module [`super::stpe`], unchanged) with a consistency check that
//! shortens the window when the estimate and the evidence of the latest queries disagree
//! (issue 17). Not part of the paper or SPEC §5; a separate refiner, so `stpe` stays the
//! verified method.
//!
//! **Why.** STPE averages the mixtures of the last `L` queries (eq. 9). Once a look-alike place
//! has collected more mass than the true one, the window keeps it on top for most of its 250 m,
//! even after the vehicle has reached streets whose candidates point only at the truth.
//!
//! **The check.** After each STPE step the top submap is *supported* when it lies within `2r` of
//! one of the current query's first `k` candidates (the candidates that formed its mixture,
//! eqs. 4–7). Travel since the last supported query accumulates; once it exceeds
//! `recover_disagree_m` the window is cut to the queries of the last `recover_keep_m` metres
//! (those that disagreed) and the query is scored again on that window, which then grows back
//! as usual. A correct estimate is rarely unsupported for long: the truth is among a query's
//! top-30 candidates most of the time, and single misses do not add up.
//!
//! **Small maps.** With `k` a large share of the map, every query's candidates cover most of it
//! and DBSCAN chains them into a few wide clusters that say little. Here `k` is capped at a tenth
//! of the map's submaps (at least 3), so a 71-submap map clusters 7 candidates per query.

use serde::{Deserialize, Serialize};

use super::stpe::{self, StpeOutcome, StpeState};
use super::{Candidate, MapIndex, RefineParams};

/// `stpe-recover` session state: the STPE window and the travel since the estimate was last
/// supported by the current query's candidates.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RecoverState {
    /// The STPE window (same rules as `stpe`).
    pub stpe: StpeState,
    /// Travelled metres since the top submap was last within `2r` of a current candidate.
    pub unsupported_m: f64,
    /// Travelled distance at the previous query (for the increment).
    pub last_dist: Option<f64>,
    /// Times the window was cut (diagnostics).
    pub cuts: u32,
}

/// `k` for a map of `submaps`: the session's `k`, at most a tenth of the map, at least 3.
pub fn effective_k(k: usize, submaps: usize) -> usize {
    k.min((submaps / 10).max(3))
}

/// One `stpe-recover` step; returns the STPE outcome of the (possibly cut) window.
pub(crate) fn step(
    st: &mut RecoverState,
    map: &MapIndex,
    p: &RefineParams,
    seq: u64,
    cands: &[Candidate],
    (pos, dist): ([f64; 2], f64),
) -> StpeOutcome {
    let k = effective_k(p.k, map.len());
    let params = RefineParams { k, ..p.clone() };
    let out = stpe::step(&mut st.stpe, map, &params, seq, cands, (pos, dist));
    let travelled = st.last_dist.map_or(0.0, |d| (dist - d).max(0.0));
    st.last_dist = Some(dist);
    let supported = out.top.first().is_none_or(|t| {
        let reach = 2.0 * p.r_m;
        cands.iter().take(k).any(|c| (c.centre[0] - t.centre[0]).hypot(c.centre[1] - t.centre[1]) <= reach)
    });
    if supported {
        st.unsupported_m = 0.0;
        return out;
    }
    st.unsupported_m += travelled;
    if st.unsupported_m <= p.recover_disagree_m {
        return out;
    }
    // Cut: take query t out again, keep the queries of the last `recover_keep_m` metres and
    // score t on that window (the trimming of the first step only dropped older queries).
    st.stpe.window.pop_back();
    st.stpe.window.retain(|q| dist - q.dist <= p.recover_keep_m);
    let out = stpe::step(&mut st.stpe, map, &params, seq, cands, (pos, dist));
    st.unsupported_m = 0.0;
    st.cuts = st.cuts.saturating_add(1);
    out
}
