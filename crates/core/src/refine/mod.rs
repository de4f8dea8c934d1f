//! Sequence refinement of retrieval results (SPEC §5; paper § Spatial-Temporal Particle Estimation
//! and appendix "More details comparing with particle filtering").
//!
//! Pure and synchronous: no I/O, no clocks, no global randomness. A session is a [`SessionState`]
//! (serde; the caller persists it after each query), the map side is a [`MapIndex`] (built once
//! per map from the submap centres, cached by the caller, not serialised), and [`step`] is the one
//! entry point: it takes query `t`'s magnetometer yaw, odometry pose and top-C candidates and
//! returns the refined ranking while advancing the state. The same state and input always give
//! the same output and next state. (STPE's database scope reuses a per-thread scoring buffer of
//! 8 bytes per submap of the largest map seen; it is reset after each call and never affects
//! results.)
//!
//! Refiners ([`Refiner`]): `none` (the similarity ranking as is), `stpe` (module [`stpe`]), `pf`
//! (module [`pf`]) and `stpe-recover` (module [`recover`]: STPE with a window cut when its
//! estimate loses the support of the latest queries; not part of SPEC §5). All keep the
//! dead-reckoned track (module [`track`]).
//!
//! Equations are cited by their number in the paper, in order of appearance: (1) the retrieval
//! problem, (2) the contrastive loss, (3) the particle state transition, (4) a query's Gaussian
//! mixture, (5) `A_m`, (6) the centroid, (7) `σ`, (8) the propagated mixture `P̃_j`, (9) the
//! mixture `P_t`, (10) the square integral.
//!
//! **Trust rule.** `trusted` is true when all six hold:
//! - enough evidence: STPE uses at least `trust_min_used` (8) queries (with λ = 0.3 that takes a
//!   window of 24 queries, about 120 m at a query every 5 m; `stpe-recover`, which may use more
//!   of its window, `recover_lambda`, counts them as λ would, so it needs as long a window);
//!   PF's cloud has survived at least `trust_min_used` consecutive queries since its last
//!   (re)start;
//! - a clear winner: the top score is at least `trust_min_ratio` (1.5) times the best score of any
//!   submap more than `2r` from the top one (PF: particle counts and `2R`). Two submaps more than
//!   `2r` apart cannot both be within `r` of the truth (SPEC §6 counts a result as correct within
//!   30 m), so that rival is a different place, while the winner's overlapping neighbours share
//!   its mode and are not rivals;
//! - STPE only, a sharp estimate: its larger standard deviation is at most `trust_max_spread`
//!   (0.96) times `r/√3`, that of a uniform distribution over the top submap's square (the most
//!   an STPE estimate, restricted to that square, can have). Half of the wrong trusted answers of
//!   the benchmark were near misses (the truth just beyond 30 m, the correct submap ranked
//!   second) whose density was spread flat over the top square. With this check, 10 used
//!   queries and a ratio of 1.7 (the rule was 5 and 2 before it) were better on both precision
//!   and recall over drives they were not chosen on (`reports/accuracy/robust/`); with the
//!   stability check below, 8 and 1.5 are. PF's estimate
//!   (the particles in the top square plus the grid's quantisation) is not checked: there the
//!   check cost 15 points of trusted recall and gained no precision;
//! - STPE only, the vehicle is on the map (`trust_mode_on_map`): the mode of `P_t` that a mean
//!   shift from the estimate climbs to (`stpe::local_mode`) has a submap centre within `r`. A
//!   vehicle that has driven off the map still carries the mixtures of its queries on the map,
//!   which the track shifts onto where it now is; only submaps are scored, so the nearest one on
//!   the map can win clearly while the density's mode lies beyond it. On maps smaller than the
//!   drives (issue 17) STPE trusted answers 35–65 m off the map this way;
//! - every refiner, the current query looks like something on the map: its first candidate's
//!   cosine similarity is at least `trust_min_similarity` (0.7, chosen for `l2rsi-cnn-v3`; its
//!   distilled `l2rsi-cnn-v3-small` keeps v3's trusted precision with it). A vehicle far off the
//!   map for longer than the window carries only queries made off it, which can
//!   agree on a place on the map as a look-alike does; their similarities are low. On a ±250 m
//!   map it halved STPE's trusted answers off the map (130 → 65) for 0.1 point of trusted recall
//!   on the benchmark's 48 drives. It applies to the reported flag only: `stpe-recover`'s own
//!   rules (a trusted answer is not second-guessed) read the flag without it;
//! - every refiner, the answer moved with the vehicle: the first result of query
//!   `t − trust_stable_queries` (8), shifted by the track since, lies within `trust_stable_m`
//!   (30 m) of query `t`'s. A lock-in on a look-alike starts with a jump of the answer while the
//!   vehicle moves on by 5 m a query; the other checks can pass on the first query after it.
//!   Like the similarity floor it applies to the reported flag only. The session keeps the last
//!   8 answers for it ([`SessionState::recent_answers`]).
//!
//! A ratio rather than a threshold on `share`: the top submap's share is diluted by its own
//! overlapping neighbours (a perfectly concentrated density leaves it only about 1/9 of the total
//! on the 20 m grid with r = 30 m) and by the clutter of wrong candidates elsewhere, neither of
//! which says whether the top is right. On the synthetic drives of the tests, trusted answers are
//! right 99–100 % of the time, and a perfect alias (a parallel street seen as often as the true
//! one) is never trusted.
//!
//! `none` is never trusted: a single query is wrong most of the time at city scale (SPEC §7:
//! single-query Recall@1 of 20–30 %).

pub mod dbscan;
pub mod mixture;
pub mod pf;
mod rank;
pub mod recover;
pub mod spatial;
pub mod stpe;
#[cfg(any(test, feature = "testing"))]
pub mod synth;
pub mod track;

#[cfg(test)]
mod tests;

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

pub use mixture::Component;
pub use pf::PfState;
pub use recover::RecoverState;
pub use spatial::MapIndex;
pub use stpe::{StpeState, WindowQuery};
pub use track::{Alignment, Track};

/// Most mixture components an STPE step may sum: ⌈λ·L⌉ × K (see [`RefineParams::validate`]).
pub const MAX_WINDOW_COMPONENTS: usize = 20_000;

/// Which refinement a session runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum Refiner {
    /// The similarity ranking as it is.
    None,
    /// Spatial-temporal particle estimation.
    #[default]
    Stpe,
    /// Particle-filter baseline.
    Pf,
    /// STPE whose window is cut when its estimate loses the support of the latest queries and
    /// whose answer dead-reckons from its last trusted one through a blind stretch (module
    /// [`recover`]).
    #[serde(rename = "stpe-recover")]
    #[cfg_attr(feature = "openapi", schema(rename = "stpe-recover"))]
    StpeRecover,
}

impl std::fmt::Display for Refiner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Refiner::None => "none",
            Refiner::Stpe => "stpe",
            Refiner::Pf => "pf",
            Refiner::StpeRecover => "stpe-recover",
        })
    }
}

impl std::str::FromStr for Refiner {
    type Err = String;

    /// `none`, `stpe`, `pf` or `stpe-recover` (any case).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "none" => Ok(Refiner::None),
            "stpe" => Ok(Refiner::Stpe),
            "pf" => Ok(Refiner::Pf),
            "stpe-recover" => Ok(Refiner::StpeRecover),
            other => Err(format!("unknown refiner {other:?}; use none, stpe, pf or stpe-recover")),
        }
    }
}

/// Which submaps STPE scores.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[cfg_attr(feature = "openapi", schema(as = StpeScope))]
#[serde(rename_all = "lowercase")]
pub enum Scope {
    /// Every map submap within reach of a component.
    #[default]
    Database,
    /// Only the top-C candidates of the current query.
    Candidates,
}

/// Refinement parameters, settable per session. Missing fields take the SPEC defaults; unknown
/// fields are refused (a misspelt parameter should not silently fall back to its default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct RefineParams {
    /// STPE scope.
    pub scope: Scope,
    /// C: candidates per query asked of the index. With scope `database` only `max(C, K)`
    /// matters; with scope `candidates` R@1 rose slowly with C on the development drive
    /// (30: 23.3 %, 50: 24.0 %, 100: 25.8 %, 200: 27.8 %), so 100 balances it against search time.
    pub top_c: usize,
    /// Entries in the returned ranking.
    pub top_n: usize,
    /// STPE K: candidates clustered per query.
    pub k: usize,
    /// L: window length in queries.
    pub window_len: usize,
    /// Window length in travelled metres.
    pub window_m: f64,
    /// λ: fraction of the window used.
    pub lambda: f64,
    /// r (m): half-side of the scoring square (eq. 10).
    pub r_m: f64,
    /// DBSCAN eps (m); the paper uses r for both.
    pub eps_m: f64,
    /// σ_min (m): floor of each component's standard deviations. 20 m by ablation on the
    /// development drive (Schaan, 400 queries; `reports/ablation/`): R@1 5 m 10.0 %, 10 m 10.5 %,
    /// 20 m 18.8 %, 25 m 18.8 %, 40 m 17.0 % with the baseline encoder.
    pub sigma_min_m: f64,
    /// A component reaches submaps within `r + reach_sigmas·σ` of its mean on each axis.
    pub reach_sigmas: f64,
    /// Alignment segment length (m) for `θ_align`.
    pub align_segment_m: f64,
    /// PF K: particles at a (re)start and candidates used per query.
    pub pf_k: usize,
    /// PF R (m): survival and counting radius.
    pub pf_r_m: f64,
    /// PF motion noise: standard deviation (m) per axis per query (provisional).
    pub pf_noise_m: f64,
    /// Trust rule: minimum STPE used queries / PF queries survived.
    pub trust_min_used: usize,
    /// Trust rule: minimum ratio of the top score to the best rival's.
    pub trust_min_ratio: f64,
    /// Trust rule (STPE, not PF): the estimate's larger standard deviation at most this times
    /// `r/√3`, that of a uniform distribution over the top submap's square (the widest an STPE
    /// estimate can be, so 1 turns the check off).
    pub trust_max_spread: f64,
    /// Trust rule (STPE, not PF): the mode of `P_t` that an ascent from the estimate reaches
    /// must lie on the map (a submap centre within `r`). Off: `false`.
    pub trust_mode_on_map: bool,
    /// Trust rule (every refiner): the current query's first candidate must have at least this
    /// cosine similarity (−1: no floor). Chosen for `l2rsi-cnn-v3` (its cosine scale; choose it
    /// again with `scripts/trust_sweep.py` for another encoder). Only the reported flag:
    /// `stpe-recover`'s own rules read the flag without it.
    pub trust_min_similarity: f64,
    /// Trust rule (every refiner): the answer must have moved with the vehicle over the last
    /// this many queries (0: no check): the answer of query `t − k`, shifted by the track from
    /// there, lies within `trust_stable_m` of the answer of `t`. Only the reported flag.
    pub trust_stable_queries: usize,
    /// Trust rule: the distance (m) of that check.
    pub trust_stable_m: f64,
    /// `stpe-recover`: its STPE window's K, the candidates clustered per query (in place of
    /// `k`, which stays the paper's 30 for `stpe`). 7 by the benchmark over every row
    /// (`reports/accuracy/robust/`): with this encoder a query's first few candidates hold most
    /// of its evidence, and the clusters of candidates 8–30 are mostly look-alikes whose mass
    /// the window accumulates.
    pub recover_k: usize,
    /// `stpe-recover`: λ of its window, the fraction of the window's queries whose mixtures it
    /// sums, on maps with room for a whole window (at least `(2·window_m / grid)²` submaps, the
    /// square a window's 250 m reach spans: 625 on the 20 m grid); smaller maps use `lambda`.
    /// 1 (all of them) by the benchmark over every row (`reports/accuracy/robust/`): with
    /// `recover_k` components per query it can afford them, and the more queries vote, the
    /// sooner a look-alike is outvoted. The trust rule still counts the used queries as
    /// `lambda` would (`⌈lambda·n⌉` of a window of `n`), so a trusted answer needs as long a
    /// window as with `lambda`.
    pub recover_lambda: f64,
    /// `stpe-recover`: the top submap is supported when it lies within `2r` of one of the
    /// current query's first this many candidates.
    pub recover_support_k: usize,
    /// `stpe-recover`: travel (m) with the top submap unsupported after which a cut is tried.
    pub recover_disagree_m: f64,
    /// `stpe-recover`: metres of the latest queries a cut window keeps.
    pub recover_keep_m: f64,
    /// `stpe-recover`: when the track puts some window queries off the map and fewer than this
    /// many on it, were the vehicle at the current query's first candidate, it has just driven
    /// onto the map (with `recover_entry_support`), and an untrusted step answers with the
    /// current query's own ranking (0: never). The default, the window's length, leaves the
    /// decision to the support check.
    pub recover_entry_queries: usize,
    /// `stpe-recover`: the entry rule also needs this share of the window queries it puts on the
    /// map (when 3 or more) to have a component of their own mixture within `2r` of their place
    /// under the first candidate (0: no check).
    pub recover_entry_support: f64,
    /// `stpe-recover`: an untrusted answer moves to the current query's first candidate when
    /// that lies within this many metres of it and among STPE's first `top_n` (0: never).
    pub recover_snap_m: f64,
    /// `stpe-recover`: for this many metres of travel after its last trusted answer, an
    /// untrusted answer farther than `recover_hold_radius_m` from that answer moved on by the
    /// track (dead reckoning) gives way to the submap there, unless it is steady (the trust
    /// rule's stability check) or the entry rule's (0: never).
    pub recover_hold_m: f64,
    /// `stpe-recover`: for this many metres of travel after its last trusted answer (the hold's
    /// fix, so not with the hold off), no answer is trusted while that answer moved on by the
    /// track has no submap within `r` (the vehicle is off the map by dead reckoning). 2 km by
    /// the tiny and small maps (`reports/accuracy/robust/`): the hold's 400 m left most of their
    /// wrong trusted answers, given off the map.
    pub recover_off_map_m: f64,
    /// `stpe-recover`, on maps with room for a window (see `recover_lambda`): within
    /// `recover_hold_m` of its last trusted answer, an answer farther than
    /// `recover_hold_radius_m` from that answer moved on by the track is not trusted (the fix is
    /// its rival) and is held like an untrusted one. Off: `false`.
    pub recover_fix_rival: bool,
    /// `stpe-recover`: how far (m) an untrusted answer may lie from the dead-reckoned last
    /// trusted answer before that is answered instead.
    pub recover_hold_radius_m: f64,
    /// `stpe-recover`, on maps with room for a window: once its trusted answers have agreed
    /// (each within `recover_hold_radius_m` of the one before, moved on by the track) over this
    /// many metres of travel, the hold's fix also outweighs a steady answer and holds wherever
    /// the map has a submap at its place; until they have agreed over half of it, the cut may
    /// second-guess a trusted answer and the fix gives way to an answer at the current query's
    /// own best match (0: none of these).
    pub recover_hold_confirmed_m: f64,
    /// `stpe-recover`, on maps with room for a window (see `recover_lambda`): a cluster of a
    /// query's candidates weighs the sum of `1/rank` over its members (the query's first
    /// candidate 1, its second ½, …) instead of their count (eq. 5, which `stpe` and smaller maps
    /// keep), so a street of look-alike submaps that fills a query's ranks 2–7 no longer
    /// outweighs the place the query ranks first (`reports/accuracy/robust/`). Off: `false`.
    pub recover_rank_weights: bool,
}

impl Default for RefineParams {
    fn default() -> Self {
        Self {
            scope: Scope::Database,
            top_c: 100,
            top_n: 10,
            k: 30,
            window_len: 50,
            window_m: 250.0,
            lambda: 0.3,
            r_m: 30.0,
            eps_m: 30.0,
            sigma_min_m: 20.0,
            reach_sigmas: 5.0,
            align_segment_m: 20.0,
            pf_k: 120,
            pf_r_m: 30.0,
            pf_noise_m: 1.0,
            trust_min_used: 8,
            trust_min_ratio: 1.5,
            trust_max_spread: 0.96,
            trust_mode_on_map: true,
            trust_min_similarity: 0.7,
            trust_stable_queries: 8,
            trust_stable_m: 30.0,
            recover_k: 7,
            recover_lambda: 1.0,
            recover_support_k: 10,
            recover_disagree_m: 25.0,
            recover_keep_m: 60.0,
            recover_entry_queries: 50,
            recover_entry_support: 0.3,
            recover_snap_m: 30.0,
            recover_hold_m: 400.0,
            recover_off_map_m: 2000.0,
            recover_fix_rival: true,
            recover_hold_radius_m: 60.0,
            recover_hold_confirmed_m: 200.0,
            recover_rank_weights: true,
        }
    }
}

impl RefineParams {
    /// Checks every parameter. The upper bounds sit well beyond any useful setting and keep a
    /// session from buying unbounded work: DBSCAN is quadratic in K, and the scoring cost grows
    /// with K, L·λ and the square of a component's reach `r + reach_sigmas·σ`.
    pub fn validate(&self) -> Result<(), RefineError> {
        fn count(name: &'static str, v: usize, max: usize) -> Result<(), RefineError> {
            if (1..=max).contains(&v) {
                Ok(())
            } else {
                Err(RefineError::InvalidParam {
                    name,
                    reason: format!("must be between 1 and {max}, got {v}"),
                })
            }
        }
        fn real(name: &'static str, v: f64, lo: f64, lo_open: bool, hi: f64) -> Result<(), RefineError> {
            let ok = v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi;
            if ok {
                Ok(())
            } else {
                let l = if lo_open { '(' } else { '[' };
                Err(RefineError::InvalidParam { name, reason: format!("must be in {l}{lo}, {hi}], got {v}") })
            }
        }
        count("top_c", self.top_c, 5_000)?;
        count("top_n", self.top_n, 10_000)?;
        count("k", self.k, 500)?;
        count("window_len", self.window_len, 1_000)?;
        count("pf_k", self.pf_k, 5_000)?;
        count("trust_min_used", self.trust_min_used, 1_000)?;
        count("recover_k", self.recover_k, 500)?;
        count("recover_support_k", self.recover_support_k, 5_000)?;
        if self.trust_stable_queries > 1_000 {
            return Err(RefineError::InvalidParam {
                name: "trust_stable_queries",
                reason: format!("must be between 0 and 1000, got {}", self.trust_stable_queries),
            });
        }
        if self.recover_entry_queries > 1_000 {
            return Err(RefineError::InvalidParam {
                name: "recover_entry_queries",
                reason: format!("must be between 0 and 1000, got {}", self.recover_entry_queries),
            });
        }
        real("window_m", self.window_m, 0.0, false, 100_000.0)?;
        real("lambda", self.lambda, 0.0, true, 1.0)?;
        real("recover_lambda", self.recover_lambda, 0.0, true, 1.0)?;
        real("r_m", self.r_m, 0.0, true, 200.0)?;
        real("eps_m", self.eps_m, 0.0, true, 200.0)?;
        real("sigma_min_m", self.sigma_min_m, 0.0, true, 200.0)?;
        real("reach_sigmas", self.reach_sigmas, 1.0, false, 8.0)?;
        real("align_segment_m", self.align_segment_m, 0.0, true, 10_000.0)?;
        real("pf_r_m", self.pf_r_m, 0.0, true, 200.0)?;
        real("pf_noise_m", self.pf_noise_m, 0.0, false, 100.0)?;
        real("trust_min_ratio", self.trust_min_ratio, 1.0, false, 1e6)?;
        real("trust_max_spread", self.trust_max_spread, 0.0, true, 1e6)?;
        real("trust_min_similarity", self.trust_min_similarity, -1.0, false, 1.0)?;
        real("trust_stable_m", self.trust_stable_m, 0.0, false, 100_000.0)?;
        real("recover_disagree_m", self.recover_disagree_m, 0.0, false, 100_000.0)?;
        real("recover_keep_m", self.recover_keep_m, 0.0, false, 100_000.0)?;
        real("recover_entry_support", self.recover_entry_support, 0.0, false, 1.0)?;
        real("recover_snap_m", self.recover_snap_m, 0.0, false, 100_000.0)?;
        real("recover_hold_m", self.recover_hold_m, 0.0, false, 100_000.0)?;
        real("recover_off_map_m", self.recover_off_map_m, 0.0, false, 1e7)?;
        real("recover_hold_radius_m", self.recover_hold_radius_m, 0.0, false, 100_000.0)?;
        real("recover_hold_confirmed_m", self.recover_hold_confirmed_m, 0.0, false, 1e7)?;
        // A query's STPE cost grows with the mixture components it sums: at most ⌈λ·L⌉ used
        // queries × K components each. Bounding the product bounds every session's CPU per query
        // (defaults: `stpe` 15 × 30 = 450, `stpe-recover` 50 × 7 = 350).
        for (name, k, lambda_name, lambda) in [
            ("k", self.k, "lambda", self.lambda),
            ("recover_k", self.recover_k, "recover_lambda", self.recover_lambda),
        ] {
            let used = (lambda * self.window_len as f64).ceil();
            if used * k as f64 > MAX_WINDOW_COMPONENTS as f64 {
                return Err(RefineError::InvalidParam {
                    name,
                    reason: format!(
                        "⌈{lambda_name}·window_len⌉ × {name} = {used} × {k} exceeds {MAX_WINDOW_COMPONENTS} mixture components"
                    ),
                });
            }
        }
        Ok(())
    }

    /// λ of `refiner`'s STPE window on a map of `submaps` submaps on a `grid_m` grid: `lambda`,
    /// or for `stpe-recover` `recover_lambda` where the map has room for a whole window (see
    /// that field). What STPE sums (eq. 9) and what the density map draws.
    pub fn window_lambda(&self, refiner: Refiner, submaps: usize, grid_m: f64) -> f64 {
        match refiner {
            Refiner::StpeRecover if self.room_for_window(submaps, grid_m) => self.recover_lambda,
            _ => self.lambda,
        }
    }

    /// Whether a map of `submaps` submaps on a `grid_m` grid has room for a whole window: at
    /// least as many as the square of side `2·window_m` holds (625 at the defaults). On a
    /// smaller map a vehicle leaves and re-enters the map within a window.
    pub fn room_for_window(&self, submaps: usize, grid_m: f64) -> bool {
        submaps as f64 >= (2.0 * self.window_m / grid_m).powi(2)
    }

    /// How many candidates per query to ask of the index for `refiner`: C, or the refiner's K if
    /// larger (PF's default K = 120 exceeds the provisional C = 100).
    pub fn candidates_needed(&self, refiner: Refiner) -> usize {
        match refiner {
            Refiner::None => self.top_c,
            Refiner::Stpe => self.top_c.max(self.k),
            Refiner::StpeRecover => self.top_c.max(self.recover_k),
            Refiner::Pf => self.top_c.max(self.pf_k),
        }
    }
}

/// Errors of [`step`], [`RefineParams::validate`] and [`MapIndex::new`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RefineError {
    /// A [`RefineParams`] field is out of its bounds.
    #[error("invalid refinement parameter `{name}`: {reason}")]
    InvalidParam {
        /// The field's name.
        name: &'static str,
        /// The bound it breaks and the value given.
        reason: String,
    },
    /// A non-finite yaw or pose, or candidates that are unsorted, repeated or off their map centres.
    #[error("invalid query: {0}")]
    InvalidInput(String),
    /// The query's sequence number is not above the session's last one.
    #[error("query sequence number {got} does not follow the session's last one, {last}")]
    SeqNotIncreasing {
        /// The session's last sequence number.
        last: u64,
        /// The query's.
        got: u64,
    },
    /// A candidate names a submap the map does not have.
    #[error("candidate submap {id} is not in the map ({len} submaps)")]
    UnknownSubmap {
        /// The candidate's submap id.
        id: u32,
        /// Submaps in the map.
        len: usize,
    },
    /// Submap centres off the grid, a bad grid step or too many submaps ([`MapIndex::new`]).
    #[error("invalid map: {0}")]
    InvalidMap(String),
}

/// Pose of `base_link` in the vehicle's `odom` frame (SPEC §2): metres, radians.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OdomPose {
    /// `odom` x, metres.
    pub x: f64,
    /// `odom` y, metres.
    pub y: f64,
    /// Yaw in `odom`, radians (0 = odom x, counter-clockwise positive).
    pub yaw: f64,
}

/// One retrieval result of the index.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Index into the map's submap array.
    pub submap: u32,
    /// Submap centre (easting, northing), m, map CRS.
    pub centre: [f64; 2],
    /// Descriptor similarity (dot product).
    pub similarity: f32,
}

/// Query `t` as the refiners see it.
#[derive(Clone, Copy, Debug)]
pub struct QueryInput<'a> {
    /// Strictly increasing within a session; the window's `t − j < L` counts in these numbers.
    pub seq: u64,
    /// Magnetometer yaw, ENU (0 = east, counter-clockwise), radians.
    pub mag_yaw: f64,
    /// Odometry pose.
    pub odom: OdomPose,
    /// The index's top candidates, sorted by similarity, descending, no submap twice.
    pub candidates: &'a [Candidate],
}

/// One entry of a refined ranking.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RankedSubmap {
    /// Index into the map's submap array.
    pub submap: u32,
    /// Submap centre (easting, northing), m, map CRS.
    pub centre: [f64; 2],
    /// STPE: mean of `P_t` over the submap's square (eq. 10); PF: particles within R;
    /// none: the similarity.
    pub score: f64,
    /// `score / Σ score` over every scored submap; `None` for `none`.
    pub share: Option<f64>,
    /// Similarity when the submap is among the current query's top-C candidates.
    pub similarity: Option<f32>,
}

/// Best position estimate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// (easting, northing), m.
    pub position: [f64; 2],
    /// 2×2 covariance, m². STPE: of `P_t` restricted to the top submap's square; PF: of the
    /// particles in that square plus the grid quantisation; none: a uniform distribution over
    /// the top submap's square (`r²/3` per axis).
    pub cov: [[f64; 2]; 2],
}

/// Result of one [`step`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepOutput {
    /// The query's sequence number.
    pub seq: u64,
    /// The refiner that produced this ranking.
    pub refiner: Refiner,
    /// At most `top_n` entries, best first.
    pub ranking: Vec<RankedSubmap>,
    /// `None` only when nothing could be ranked (no candidates).
    pub estimate: Option<Estimate>,
    /// See the trust rule in the module documentation.
    pub trusted: bool,
    /// Top score / best rival's score (rival: more than `2r` away); `None` when no rival scored
    /// above zero, and for `none`.
    pub margin: Option<f64>,
    /// STPE refiners: whether the mode of `P_t` near the estimate lies on the map (the trust
    /// rule's fourth check; `Some(true)` when the check is off); `None` for the other refiners.
    pub mode_on_map: Option<bool>,
    /// How far (m) the answer of query `t − trust_stable_queries`, shifted by the track since,
    /// lies from this answer (the trust rule's stability check); `None` while there is no such
    /// answer to compare (the session's first queries, after an empty ranking, the check off).
    pub answer_drift_m: Option<f64>,
    /// Dead-reckoned track position `p̂_t` (ENU, origin at the session's first query).
    pub track: [f64; 2],
    /// `θ_align` used for this query's increment (rad).
    pub theta_align: f64,
    /// STPE: queries in the window / used after subsampling (0 for other refiners).
    pub window_queries: usize,
    /// STPE: queries used after subsampling, `⌈λ·n⌉` (0 for other refiners).
    pub used_queries: usize,
    /// The trust rule's evidence: STPE refiners' used queries as the rule counts them
    /// (`stpe-recover` counts what `lambda` would use of its window), PF's queries survived.
    pub trust_evidence: usize,
    /// PF: particles after this query / queries survived since the last (re)start.
    pub particles: usize,
    /// PF: queries survived since the last (re)start (0 for other refiners).
    pub pf_age: u32,
    /// Submaps that received a score.
    pub scored: usize,
}

/// Refiner-specific session state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FilterState {
    /// Refiner `none`: nothing to keep but the track.
    None,
    /// STPE: the window of recent queries.
    Stpe(StpeState),
    /// PF: the particle cloud.
    Pf(PfState),
    /// `stpe-recover`: the STPE window and its support check.
    #[serde(rename = "stpe-recover")]
    StpeRecover(RecoverState),
}

impl FilterState {
    /// The STPE window of `stpe` and `stpe-recover` sessions (what the density map draws).
    pub fn stpe_window(&self) -> Option<&StpeState> {
        match self {
            FilterState::Stpe(st) => Some(st),
            FilterState::StpeRecover(st) => Some(&st.stpe),
            FilterState::None | FilterState::Pf(_) => None,
        }
    }

    /// [`Self::stpe_window`], to change (the stores split the window off into rows).
    pub fn stpe_window_mut(&mut self) -> Option<&mut StpeState> {
        match self {
            FilterState::Stpe(st) => Some(st),
            FilterState::StpeRecover(st) => Some(&mut st.stpe),
            FilterState::None | FilterState::Pf(_) => None,
        }
    }
}

/// Everything a session carries from one query to the next. Compact: STPE keeps only the window
/// (sequence number, track position, travelled distance, mixture components per query), PF its
/// particles; both keep the track and alignment estimator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionState {
    /// Session seed for PF noise (derive per-query streams from it; fixed at creation).
    pub seed: u64,
    /// Sequence number of the last query taken.
    pub last_seq: Option<u64>,
    /// Dead-reckoned track and `θ_align` estimator (contracts §5).
    pub track: Track,
    /// The refiner's own state; it also fixes the session's [`Refiner`].
    pub filter: FilterState,
    /// The answers of the last `trust_stable_queries` queries, oldest first (the trust rule's
    /// stability check; empty for `none`). Missing in states of earlier versions: empty.
    #[serde(default)]
    pub recent_answers: VecDeque<RecentAnswer>,
}

/// A past query's answer as the stability check of the trust rule compares it (its sequence
/// number follows from its place: sessions take consecutive numbers).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecentAnswer {
    /// Its track position `p̂_j`.
    pub pos: [f64; 2],
    /// Its first result's submap centre.
    pub answer: [f64; 2],
}

impl SessionState {
    /// A fresh session.
    pub fn new(refiner: Refiner, seed: u64) -> Self {
        let filter = match refiner {
            Refiner::None => FilterState::None,
            Refiner::Stpe => FilterState::Stpe(StpeState::default()),
            Refiner::Pf => FilterState::Pf(PfState::default()),
            Refiner::StpeRecover => FilterState::StpeRecover(RecoverState::default()),
        };
        Self { seed, last_seq: None, track: Track::default(), filter, recent_answers: VecDeque::new() }
    }

    /// The session's refiner.
    pub fn refiner(&self) -> Refiner {
        match self.filter {
            FilterState::None => Refiner::None,
            FilterState::Stpe(_) => Refiner::Stpe,
            FilterState::Pf(_) => Refiner::Pf,
            FilterState::StpeRecover(_) => Refiner::StpeRecover,
        }
    }
}

/// Tolerance (m) between a candidate's centre and the map's centre for its id.
const CENTRE_TOL_M: f64 = 0.01;

fn validate_input(state: &SessionState, map: &MapIndex, q: &QueryInput<'_>) -> Result<(), RefineError> {
    if let Some(last) = state.last_seq {
        if q.seq <= last {
            return Err(RefineError::SeqNotIncreasing { last, got: q.seq });
        }
    }
    for (name, v) in [
        ("magnetometer yaw", q.mag_yaw),
        ("odometry x", q.odom.x),
        ("odometry y", q.odom.y),
        ("odometry yaw", q.odom.yaw),
    ] {
        if !v.is_finite() {
            return Err(RefineError::InvalidInput(format!("{name} is {v}")));
        }
    }
    let mut prev = f32::INFINITY;
    for (i, c) in q.candidates.iter().enumerate() {
        if !c.similarity.is_finite() {
            return Err(RefineError::InvalidInput(format!(
                "candidate {i} (submap {}) has similarity {}",
                c.submap, c.similarity
            )));
        }
        if c.similarity > prev {
            return Err(RefineError::InvalidInput(format!(
                "candidates must be sorted by similarity, descending: candidate {i} has {} after {prev}",
                c.similarity
            )));
        }
        prev = c.similarity;
        let m = map.centre(c.submap).ok_or(RefineError::UnknownSubmap { id: c.submap, len: map.len() })?;
        if !((c.centre[0] - m[0]).abs() <= CENTRE_TOL_M && (c.centre[1] - m[1]).abs() <= CENTRE_TOL_M) {
            return Err(RefineError::InvalidInput(format!(
                "candidate {i}: submap {} centre ({}, {}) differs from the map's ({}, {})",
                c.submap, c.centre[0], c.centre[1], m[0], m[1]
            )));
        }
    }
    let mut ids: Vec<u32> = q.candidates.iter().map(|c| c.submap).collect();
    ids.sort_unstable();
    if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
        return Err(RefineError::InvalidInput(format!("submap {} appears twice among the candidates", w[0])));
    }
    Ok(())
}

/// Uniform distribution over the `2r × 2r` square at `c`.
fn square_estimate(c: [f64; 2], r: f64) -> Estimate {
    let v = r * r / 3.0;
    Estimate { position: c, cov: [[v, 0.0], [0.0, v]] }
}

/// The estimate's larger standard deviation over `r/√3`, that of a uniform distribution over
/// the top submap's square (the trust rule's spread). `None` (no mass of `P_t` in the top
/// square) counts as that uniform distribution: 1.
pub fn spread(p: &RefineParams, e: Option<&Estimate>) -> f64 {
    e.map_or(1.0, |e| e.cov[0][0].max(e.cov[1][1]).max(0.0).sqrt() / (p.r_m / 3f64.sqrt()))
}

/// The trust rule of the module documentation; `spread` is STPE's estimate's ([`spread`]), 0
/// for PF, whose estimate the rule does not check; `mode_on_map` is STPE's
/// (`stpe::local_mode`), `true` for PF.
fn trust(
    p: &RefineParams,
    evidence: usize,
    top: f64,
    rival: f64,
    spread: f64,
    mode_on_map: bool,
) -> (bool, Option<f64>) {
    let margin = (rival > 0.0).then(|| top / rival);
    let clear = top > 0.0 && margin.is_none_or(|m| m >= p.trust_min_ratio);
    let sharp = spread <= p.trust_max_spread;
    let on_map = mode_on_map || !p.trust_mode_on_map;
    (evidence >= p.trust_min_used && clear && sharp && on_map, margin)
}

/// Takes query `t` into the session and returns its refined ranking.
///
/// `map` must be the index of the map the candidates come from. On error the state is left
/// unchanged (every check runs before anything is modified).
pub fn step(
    state: &mut SessionState,
    map: &MapIndex,
    params: &RefineParams,
    input: &QueryInput<'_>,
) -> Result<StepOutput, RefineError> {
    params.validate()?;
    validate_input(state, map, input)?;
    let inc = state.track.advance(input.odom, input.mag_yaw, params.align_segment_m);
    state.last_seq = Some(input.seq);
    let cands = input.candidates;
    let mut out = StepOutput {
        seq: input.seq,
        refiner: state.refiner(),
        ranking: Vec::new(),
        estimate: None,
        trusted: false,
        margin: None,
        mode_on_map: None,
        answer_drift_m: None,
        track: state.track.pos,
        theta_align: state.track.align.theta,
        window_queries: 0,
        used_queries: 0,
        trust_evidence: 0,
        particles: 0,
        pf_age: 0,
        scored: 0,
    };
    match &mut state.filter {
        FilterState::None => {
            let c = &cands[..cands.len().min(params.top_c)];
            out.ranking = c
                .iter()
                .take(params.top_n)
                .map(|c| RankedSubmap {
                    submap: c.submap,
                    centre: c.centre,
                    score: f64::from(c.similarity),
                    share: None,
                    similarity: Some(c.similarity),
                })
                .collect();
            out.estimate = c.first().map(|c| square_estimate(c.centre, params.r_m));
            out.scored = c.len();
        }
        FilterState::Stpe(st) => {
            let query = (input.seq, cands, mixture::MemberWeights::Count);
            let s = stpe::step(st, map, params, query, (state.track.pos, state.track.dist));
            stpe_output(&mut out, params, s);
        }
        FilterState::StpeRecover(st) => {
            let s = recover::step(st, map, params, input.seq, cands, (state.track.pos, state.track.dist));
            stpe_output(&mut out, params, s);
        }
        FilterState::Pf(st) => {
            let s = pf::step(st, params, cands, inc, (state.seed, input.seq), map.grid_m());
            let top = s.top.first().map(|t| (t.centre, t.score));
            out.ranking = rank::to_ranked(&s.top, s.total, true);
            (out.trusted, out.margin) =
                trust(params, st.age as usize, top.map_or(0.0, |t| t.1), s.rival, 0.0, true);
            out.estimate = s.estimate.or_else(|| top.map(|(c, _)| square_estimate(c, params.r_m)));
            (out.particles, out.pf_age, out.scored) = (st.particles.len(), st.age, s.scored);
            out.trust_evidence = st.age as usize;
        }
    }
    // The similarity floor and the stability check, after the refiner: `stpe-recover`'s own
    // rules read the flag without them.
    out.trusted &= cands.first().is_some_and(|c| f64::from(c.similarity) >= params.trust_min_similarity);
    let answer = out.ranking.first().map(|r| r.centre);
    out.answer_drift_m = answer_drift(state, params.trust_stable_queries, answer);
    if params.trust_stable_queries > 0 {
        out.trusted &= out.answer_drift_m.is_some_and(|d| d <= params.trust_stable_m);
    }
    Ok(out)
}

/// The stability check's distance for answer `answer` of the query just taken, and its entry in
/// `state.recent_answers` (which keeps the last `k`). A query without an answer empties them:
/// there is nothing to follow from it.
fn answer_drift(state: &mut SessionState, k: usize, answer: Option<[f64; 2]>) -> Option<f64> {
    let recent = &mut state.recent_answers;
    if k == 0 || matches!(state.filter, FilterState::None) {
        recent.clear();
        return None;
    }
    let Some(answer) = answer else {
        recent.clear();
        return None;
    };
    follow_answer(recent, k, state.track.pos, answer)
}

/// `place` moved on by the track from `from` to `to` (`place + p̂_to − p̂_from`): where an answer
/// given at track position `from` lies now, were it right.
pub(crate) fn moved_on(place: [f64; 2], from: [f64; 2], to: [f64; 2]) -> [f64; 2] {
    [place[0] + to[0] - from[0], place[1] + to[1] - from[1]]
}

/// How far `answer`, given at track position `pos`, lies from the answer `k` queries back in
/// `recent` moved as the track moved since (where the vehicle is now if that one was right;
/// `None` until `recent` holds `k`); then `answer` joins `recent`, which keeps the last `k`.
pub(crate) fn follow_answer(
    recent: &mut VecDeque<RecentAnswer>,
    k: usize,
    pos: [f64; 2],
    answer: [f64; 2],
) -> Option<f64> {
    let drift = (k > 0 && recent.len() == k).then(|| {
        let old = recent[0];
        let expected = moved_on(old.answer, old.pos, pos);
        (answer[0] - expected[0]).hypot(answer[1] - expected[1])
    });
    recent.push_back(RecentAnswer { pos, answer });
    while recent.len() > k {
        recent.pop_front();
    }
    drift
}

/// Fills a step's output from an STPE outcome (`stpe` and `stpe-recover`).
fn stpe_output(out: &mut StepOutput, params: &RefineParams, s: stpe::StpeOutcome) {
    let top = s.top.first().map(|t| (t.centre, t.score));
    out.ranking = rank::to_ranked(&s.top, s.total, true);
    let spread = spread(params, s.estimate.as_ref());
    (out.trusted, out.margin) =
        trust(params, s.evidence, top.map_or(0.0, |t| t.1), s.rival, spread, s.mode_on_map);
    out.mode_on_map = Some(s.mode_on_map);
    out.estimate = s.estimate.or_else(|| top.map(|(c, _)| square_estimate(c, params.r_m)));
    (out.window_queries, out.used_queries, out.scored) = (s.window_len, s.used, s.scored);
    out.trust_evidence = s.evidence;
}
