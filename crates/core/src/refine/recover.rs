//! `stpe-recover`: STPE (module [`super::stpe`], unchanged) with a consistency check that
//! shortens the window when the estimate and the evidence of the latest queries disagree
//! (issue 17). Not part of the paper or SPEC §5; a separate refiner, so `stpe` stays the
//! verified method. Since 2026-12-24 it is the default refiner of a session that names none:
//! the benchmark decided (`reports/accuracy/robust/`), with its own K below.
//!
//! **Why.** STPE averages the mixtures of the last `L` queries (eq. 9). Once a look-alike place
//! has collected more mass than the true one, the window keeps it on top for most of its 250 m,
//! even after the vehicle has reached streets whose candidates point only at the truth.
//!
//! **The check.** After each STPE step the top submap is *supported* when it lies within `2r` of
//! one of the current query's first `recover_support_k` candidates (10: a look-alike that STPE
//! has settled on is often somewhere among a query's top 30, far less often among its top 10).
//! Travel since the last supported query accumulates; once it exceeds `recover_disagree_m`,
//! the query is scored again on the queries of the last `recover_keep_m` metres only. If that
//! short window's top is supported, it replaces the window (a *cut*), which then grows back as
//! usual; if not, nothing better is on offer and the full window stays. A correct estimate is
//! rarely unsupported for long (the truth is among a query's top 10 most of the time), a trusted
//! answer is not second-guessed (but see "A trusted look-alike"), and a cut needs a supported
//! alternative, so a hard stretch where nothing is supported does not throw the window away.
//!
//! **Parameters** (`recover_support_k` 10, `recover_disagree_m` 25 m, `recover_keep_m` 60 m)
//! were chosen over four 5 km route drives around Vaduz on the S and G maps (int8 v2 encoder):
//! mean Recall@1 over S and G 92.8 % against STPE's 91.3 %; support 5 / 30 and keep 25 / 40 m
//! gave 91.3–92.5 % (`reports/accuracy/robust/`).
//!
//! **Off the map.** Before the check, the window is pruned of the queries that the track puts
//! off the map if the vehicle is at the estimate now (see [`prune_off_map`]). On a map much
//! larger than the window nothing is pruned; on a map not much larger than the window a
//! vehicle that drove onto it carries 250 m of queries made off it, whose candidates are
//! noise, and STPE sat on that noise for the first 100 m on the map (the tiny map of
//! `scripts/bench_robust.sh`, ±90 m: Recall@1 of reachable queries 67.9 % → 82.8 %, mean of
//! four seeds; S, G and the cross-scene cities unchanged within 0.7 points, issue 17).
//!
//! **Driving onto the map.** Were the vehicle at the current query's first candidate `c₁`, the
//! track would put the window queries before it on or off the map. When some are off, fewer
//! than `recover_entry_queries` (50, the window's length, so no limit by default) are on, and at
//! least `recover_entry_support` (0.3) of those on it (when there are 3 or more) have a component
//! of their own mixture within `2r` of where the track puts them, the vehicle has just driven onto
//! the map if it is at `c₁`, and the window's other queries saw no part of it. Unless STPE's
//! answer is trusted, the step then answers with the current query's own ranking (what `none`
//! answers, never trusted), and the window goes on as STPE's. On a map not much larger than the
//! window a vehicle enters often, and STPE's estimate is wrong for its first 20–40 queries on the
//! map while single queries are right for most of them (issue 17: every refiner fell below
//! `none` on a tiny map). The support check keeps the rule from firing on a large map where a
//! wrong `c₁` lies near its edge: there the queries it leaves on the map saw other places. It
//! replaced a limit of 15 queries on the map, which ended the rule too early on a ±250 m map.
//! On `scripts/bench_robust.sh`'s maps, reachable Recall@1 over four route seeds (limit 15
//! without support → now): tiny (±90 m) 90.5 → 90.7 % (`none` 88.2), ±250 m 80.5 → 85.9 %
//! (`none` 79.1; every seed above it now, three were below), S 97.9 → 97.7, G 95.1 → 95.2, the
//! cross-scene cities and Andorra −0.6 … +0.2 (`reports/accuracy/robust/`).
//!
//! **Snapping an untrusted answer.** STPE's top is the submap where the window's mixtures
//! peak; when they disagree by a submap or two (odometry drift over the window, the map's edge),
//! that peak lies 20–40 m from where the current query matches best, while single queries are
//! right within 30 m about three times in four. So an untrusted answer moves to the current
//! query's first candidate when that lies within `recover_snap_m` (30 m: the eight neighbouring
//! submaps) of it and STPE ranks it among its first `top_n` ([`snap_to_query`]). Only the answer
//! moves: the window, the cut and the entry rule see STPE's outcome as before. Recall@1 of
//! `stpe-recover` over route seeds 1–4 (int8 v3-small, `reports/accuracy/robust/`), before → with
//! it: ±250 m map 88.0 → 90.1 % (each seed at or above `none` now; one was 2.5 points below),
//! ±90 m 93.4 → 93.4, S 97.8 → 98.0, G 97.3 → 97.4, Porto 82.4 → 82.0, Monaco 91.1 → 91.0,
//! Munich 89.0 → 90.3, Andorra 94.6 → 94.6. A radius of 60 m (`2r`) was worse on S (−1.4 points
//! on one seed); letting any of the query's candidates near the top answer, not only its first,
//! was worse on all three Liechtenstein maps.
//!
//! **Dead reckoning through a blind stretch.** Where the queries do not see the true place for
//! a few hundred metres (its submaps are not among their top 30), STPE's window fills with
//! their noise, and its answer jumps between look-alikes a kilometre away, while the track
//! alone would have kept the vehicle where it last was sure of. So after each step the last
//! trusted answer is the session's *fix*; for `recover_hold_m` (400 m) of travel after it, an
//! untrusted answer farther than `recover_hold_radius_m` (60 m) from the fix moved on by the
//! track (`c_fix + p̂_t − p̂_fix`) gives way to the submap at that place ([`hold_dead_reckoned`]).
//! It stands when it is *steady* (the trust rule's stability check on the answers before the
//! hold: the one `trust_stable_queries` back, moved on by the track, within `trust_stable_m` of
//! it), a coherent alternative rather than a jump, and when it is the entry rule's. Only the
//! answer moves, never trusted; the window and the estimate stay STPE's.
//!
//! **Off the map by dead reckoning.** For `recover_off_map_m` (2 km) of travel after the fix,
//! while the fix moved on by the track has no submap within `r`, no answer is trusted (the
//! outcome's mode is reported off the map, as STPE's own check would, already inside the window
//! step, so the entry rule and the cut treat the outcome as untrusted): a vehicle that drives off
//! a map not much larger than the window carries mixtures that the track shifts to the map's
//! edge, where the nearest submaps win clearly. Over the tiny and small maps' four seeds the
//! trusted answers were right 80.3 % of the time without the check, almost all the wrong ones
//! off the map (388 of 399); with it for the hold's 400 m, 86.2 %; for 2 km, 96.3 % (recall 68.1
//! → 66.8 %), and every tiny-map seed at or above single queries (one was 1.6 points below).
//! The bound stays: a fix that dead reckoning (or a wrong fix) puts off the map must not block
//! trust for good (unbounded: 97.0 %). On the larger maps it changed nothing.
//!
//! **Its own K.** The window clusters each query's first `recover_k` (7) candidates, not
//! STPE's `k` (30, the paper's and SPEC §5's, which `stpe` keeps). With this project's encoders
//! the first candidate is right for half (the cross-scene cities) to three quarters (S) of the
//! queries, and the later ones add recall slowly (one Porto drive: R@1 40, R@5 56, R@30 72 %)
//! but a look-alike cluster of weight `1/K` each, whose mass the window accumulates and
//! follows. Every row of the benchmark improved with a smaller K, monotonically from 30 down to
//! 7 (5 was level with 7), over eight drive seeds: the cities
//! 87.3 → 93.4 %, S 98.3 → 99.8, G 98.4 → 99.2, the HDL-64E 96.1 → 98.8, the south 91.1 → 97.1,
//! the ±250 m map 85.8 → 96.5 (reachable), gap severity 1 84.9 → 87.1 %; the longest wrong
//! stretch in the cities 500 → 170 m and the trust flag's recall 70 → 87 % there, its precision
//! 99.2 → 99.5 % (`reports/accuracy/robust/`).
//!
//! **All of the window.** On a map with room for a whole window (at least `(2·window_m/grid)²`
//! submaps, 625 at the defaults) the window sums every query's mixture, `recover_lambda` = 1,
//! not STPE's subsample of `λ` = 0.3: with 7 components per query it can afford them (50 × 7 =
//! 350 against STPE's 15 × 30), and the more queries vote, the sooner a look-alike that only some
//! of them saw is outvoted. The trust rule still counts the used queries as `λ` would
//! (`⌈λ·n⌉` of a window of `n`), so an answer is trusted after as long a window as before; counted
//! as used, 8 queries were enough and precision fell by 0.4 points. On a smaller map the vehicle
//! leaves and re-enters the map within a window, and λ = 1 cost the tiny map 10 points.
//!
//! **The fix as a rival.** On those maps, within the hold's 400 m, an answer farther than
//! `recover_hold_radius_m` from the fix moved on by the track is not trusted even when the rule
//! would trust it, and is held like an untrusted one (`recover_fix_rival`): it contradicts the
//! last trusted answer, which dead reckoning still vouches for. On the gap maps a look-alike
//! 480 m away took the flag for 20–30 queries at a time; with this rule the trusted answers of
//! the 64 large-map drives were right 99.72 % of the time instead of 99.08 (gap severity 1 94.9 →
//! 98.4 %, 2 94.1 → 98.6), with 93.3 % of the right answers trusted (94.1), and Recall@1 rose
//! too (Porto 93.3 → 94.5 %). Not on the smaller maps, where a vehicle re-entering the map
//! meets a fix it made before leaving (the ±250 m map lost 1.2 points and a quarter of its
//! trusted answers with it).
//!
//! **A confirmed fix.** On those maps a fix whose trusted answers have agreed (each within
//! `recover_hold_radius_m` of the one before, moved on by the track) over
//! `recover_hold_confirmed_m` (200 m) of travel also holds against a *steady* answer, and
//! wherever the map has a submap at its place, not only where the whole window would have been
//! made on the map. Where the map no longer shows the road (a way built since the imagery, gap
//! severity 1 and 2) the truth is not among a query's 30 best for about 150 m; the window fills
//! with a look-alike street that moves with the vehicle, steady, 450–500 m away, and crosses
//! ground without submaps, so before this the hold let go of a fix its trusted answers had
//! agreed on for hundreds of metres. A fresh fix (Monaco seed 3: trusted twice, wrongly, in the
//! first 170 m) must not outweigh a steady answer: without the 200 m Monaco lost 2 points (seed
//! 3 91.5 → 74.8 %). Over eight seeds Porto 94.5 → 97.3 %, gap severity 1 / 2 88.2 → 90.8 /
//! 84.1 → 87.4 %, no drive below before; 100 m was between (gap severity 1 89.8 %), 400 m the
//! same as 200 but for Porto's 97.2.
//!
//! **A hole in the map.** On maps with room for a window, where the fix moved on by the track
//! falls on a grid node without a submap (the road the vehicle drives is missing from the map)
//! but a submap lies within `r`, the hold answers the nearest one instead of giving way to
//! STPE's answer; on a smaller map a missing node near the place is mostly its edge, which the
//! vehicle is leaving (the tiny and small maps lost a query each without this condition). And
//! against a confirmed fix the entry rule's answer stands no more than a steady one: on such a
//! map a vehicle that seems to drive onto it comes out of a hole, and its first queries there
//! still match a look-alike (430 m away on gap route 1, Porto's look-alike streets likewise).
//! Over every row (`reports/accuracy/robust/stpe-recover-holes.md`): gap severity 0.5 / 1 / 2
//! 97.5 / 90.8 / 87.4 → 97.8 / 91.7 / 89.6 %, the longest recovery at severity 1 120 → 99 m,
//! Porto 97.3 → 98.1 %, the south 97.6 → 97.8 %, every other row unchanged, no drive below
//! before, the same wrong trusted answers.
//!
//! **A trusted look-alike.** On maps with room for a window, a trusted answer is second-guessed
//! by the cut like an untrusted one while its trusted answers have agreed over less than half of
//! `recover_hold_confirmed_m` (100 m), provided the short window's top is the current query's own
//! first candidate (within `2r`); a trusted answer so cut takes its fix with it, or the hold would
//! answer the look-alike the cut has just left. At a drive's start on the gap maps the truth is
//! not among a query's 30 best for 140 m (a road the map lacks), a look-alike 500 m away collects
//! the window and is trusted, and it was kept, trusted, until 55 m after single queries had found
//! the truth (gap route 1, seed 1: 30 wrong trusted answers). Over every row
//! (`reports/accuracy/robust/stpe-recover-second-guess.md`): gap severity 1 / 2 91.6 / 90.3 →
//! 92.0 / 90.4 %, the longest wrong stretch of the gap table 275 → 245 m, 186 → 157 wrong trusted
//! answers over the 96 drives, and Porto seed 7 −2.0 points (a right answer trusted over less
//! than 100 m meets a stretch the queries do not see and is cut for a look-alike that happens to
//! be a query's first candidate); every other drive identical. With the whole 200 m as the bound
//! Munich seed 8 and gap severity 2 seed 3 lost 6 and 8 queries the same way; with it and without
//! the first-candidate condition Monaco seed 3 lost 8.
//!
//! **A fresh fix.** On maps with room for a window, a fix whose trusted answers have agreed over
//! less than half of `recover_hold_confirmed_m` (100 m, the same bound) does not hold an answer
//! that lies within `2r` of the current query's own first candidate when that answer is the top
//! of a window of at least `trust_min_used` queries: the window and the query agree against the
//! fix, and it is dropped (kept, it would hold the next query whose first candidate is
//! elsewhere). At the start of Monaco route 3 the queries do not see the truth for most of the
//! first 100 m, a look-alike 1.8 km away that moves with the vehicle is trusted twice (queries 23
//! and 24), and from query 26 the window ranks the truth first, yet the hold answered the
//! look-alike until the window's answer was steady, at query 34: now from query 26 (91.5 →
//! 93.5 %, its wrong stretch from the start 170 → 130 m). The window's length matters: a window
//! just cut to its last 60 m is chosen for agreeing with the current candidates, and on Monaco
//! route 7, where a right fix carried the vehicle through a stretch the queries do not see, such a
//! window's look-alike 2.5 km away took over for three queries (95.5 → 94.8 %) without it.
//! Over every row (`reports/accuracy/robust/stpe-recover-fresh-fix.md`): Monaco 94.9 → 95.2 %
//! over eight seeds, every other drive identical, the same wrong trusted answers.
//!
//! **Clusters weighed by rank.** On maps with room for a window, a cluster of a query's
//! `recover_k` candidates weighs the sum of `1/i` over its members of rank `i` (normalised to
//! sum to 1) instead of their count (eq. 5, which `stpe` keeps; [`member_weights`]). A street of
//! look-alike submaps 20 m apart fills several of a query's ranks and forms one cluster, so by
//! count it outweighs the single submap the query ranks first: at the start of Monaco route 8
//! query 3 ranks the truth first and places 3.6–3.8 km away at four of its other six ranks,
//! and from there the window answered a look-alike for 160 m; by rank (the first candidate
//! weighs as much as the next two together) queries 3–6 are right, and the wrong stretch after
//! them is 140 m. Over every row
//! (`reports/accuracy/robust/stpe-recover-rank-weights.md`, 108 drives): Monaco 95.2 → 95.9 %,
//! Porto 97.8 → 98.7 %, the cities' longest wrong stretch 160 → 140 m, the whole country
//! roads-only 98.8 → 99.0 %, gap severity 0.5 / 2 +0.4 / +0.9 points, severity 1 −0.2, 127 more
//! right answers in all (42 drives better, 15 worse by 1–7 queries), 159 → 152 wrong trusted
//! answers. Not on smaller maps, where `recover_k` is capped (4 on the ±90 m map) and one seed
//! of that map lost 5.6 points of its reachable queries.
//!
//! Figures of the last eight, every row: `reports/accuracy/robust/README.md`.
//!
//! **Small maps.** With `k` a large share of the map, every query's candidates cover most of it
//! and DBSCAN chains them into a few wide clusters that say little. Here `k` is capped at a tenth
//! of the map's submaps (at least 3), so a 49-submap map clusters 4 candidates per query.

use serde::{Deserialize, Serialize};

use std::collections::VecDeque;

use super::mixture::MemberWeights;
use super::rank::Scored;
use super::stpe::{self, StpeOutcome, StpeState, WindowQuery};
use super::{Candidate, MapIndex, RecentAnswer, RefineParams};

/// `stpe-recover` session state: the STPE window, the travel since the estimate was last
/// supported by the current query's candidates, and what the hold dead-reckons from.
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
    /// The last trusted answer, which [`hold_dead_reckoned`] moves on by the track.
    #[serde(default)]
    pub fix: Option<Fix>,
    /// The answers before the hold of the last `trust_stable_queries` queries, oldest first.
    #[serde(default)]
    pub unheld: VecDeque<RecentAnswer>,
}

/// A trusted answer and where the track was when it was given.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fix {
    /// The answer's submap centre.
    pub centre: [f64; 2],
    /// Track position `p̂` at that query.
    pub pos: [f64; 2],
    /// Travelled distance at that query.
    pub dist: f64,
    /// Travelled distance at the first of the trusted answers that led up to this one, each
    /// within `recover_hold_radius_m` of the one before moved on by the track: the fix has been
    /// confirmed over `dist − agreed_since` metres ([`Fix::confirmed_m`]).
    pub agreed_since: f64,
}

impl Fix {
    /// Metres of travel over which trusted answers agreed with this fix (0 for a fresh one).
    pub fn confirmed_m(&self) -> f64 {
        self.dist - self.agreed_since
    }
}

/// `k` for a map of `submaps`: the session's `recover_k`, at most a tenth of the map, at least 3.
pub fn effective_k(k: usize, submaps: usize) -> usize {
    k.min((submaps / 10).max(3))
}

/// How the members of a query's clusters weigh in its window: by rank with
/// `recover_rank_weights` on a map with room for a window, else by count (eq. 5). On the ±90 m
/// map, where `recover_k` is capped at 4, ranks cost one route seed 5.6 points of its reachable
/// queries (module doc, "Clusters weighed by rank").
fn member_weights(p: &RefineParams, map: &MapIndex) -> MemberWeights {
    if p.recover_rank_weights && p.room_for_window(map.len(), map.grid_m()) {
        MemberWeights::Rank
    } else {
        MemberWeights::Count
    }
}

/// Query `t` scored again on the window queries before it that `keep` keeps (the trimming of
/// the first step dropped only older queries, so taking `t` out leaves the window as it was;
/// the rescoring step pushes `t` back). The trial window and its outcome.
fn rescore_keeping(
    st: &RecoverState,
    map: &MapIndex,
    p: &RefineParams,
    (seq, cands): (u64, &[Candidate]),
    (pos, dist): ([f64; 2], f64),
    keep: impl Fn(&WindowQuery) -> bool,
) -> (StpeState, StpeOutcome) {
    let before_t = st.stpe.window.len().saturating_sub(1);
    let window = st.stpe.window.iter().take(before_t).filter(|q| keep(q)).cloned().collect();
    let mut trial = StpeState { window };
    let alt = stpe::step(&mut trial, map, p, (seq, cands, member_weights(p, map)), (pos, dist));
    (trial, alt)
}

/// Whether the track puts window query `q` on the map (a submap centre within `r_m`) if the
/// vehicle, now at track position `cur`, is at `h`: at `h − (p̂_t − p̂_j)`.
fn on_map_if_at(map: &MapIndex, r_m: f64, h: [f64; 2], cur: [f64; 2], q: &WindowQuery) -> bool {
    let [e, n] = place_if_at(h, cur, q);
    map.any_within(e, n, r_m)
}

/// Where the track puts window query `q` if the vehicle, now at track position `cur`, is at `h`:
/// `h − (p̂_t − p̂_j)`.
fn place_if_at(h: [f64; 2], cur: [f64; 2], q: &WindowQuery) -> [f64; 2] {
    [h[0] - (cur[0] - q.pos[0]), h[1] - (cur[1] - q.pos[1])]
}

/// Off-map pruning: were the vehicle at `out`'s top `h` now, the track puts each window query
/// `j` at `h − (p̂_t − p̂_j)`. Queries it puts off the map (no submap centre within `r`) cannot
/// have seen the map, so their candidates are noise; they leave the window, and query `t` is
/// scored again without them. `None` when every query stays on the map (always on a map much
/// larger than the window, around the drive): then nothing is copied.
fn prune_off_map(
    st: &RecoverState,
    map: &MapIndex,
    p: &RefineParams,
    query: (u64, &[Candidate]),
    track: ([f64; 2], f64),
    out: &StpeOutcome,
) -> Option<(StpeState, StpeOutcome)> {
    let h = out.top.first()?.centre;
    let cur = st.stpe.window.back()?.pos;
    let on_map = |q: &WindowQuery| on_map_if_at(map, p.r_m, h, cur, q);
    let before_t = st.stpe.window.len().saturating_sub(1);
    if st.stpe.window.iter().take(before_t).all(on_map) {
        return None;
    }
    Some(rescore_keeping(st, map, p, query, track, on_map))
}

/// Whether the vehicle has just driven onto the map if it is at `c` now: the track puts some of
/// the window queries before `t` off the map, fewer than `recover_entry_queries` on it, and at
/// least `recover_entry_support` of those on it (when 3 or more) saw the place it puts them at.
fn just_entered_at(st: &RecoverState, map: &MapIndex, p: &RefineParams, c: [f64; 2]) -> bool {
    let (r_m, n) = (p.r_m, p.recover_entry_queries);
    let Some(cur) = st.stpe.window.back().map(|q| q.pos) else { return false };
    let before_t = st.stpe.window.len().saturating_sub(1);
    let on: Vec<&WindowQuery> =
        st.stpe.window.iter().take(before_t).filter(|q| on_map_if_at(map, r_m, c, cur, q)).collect();
    if !(on.len() < before_t && on.len() < n) {
        return false;
    }
    if p.recover_entry_support <= 0.0 || on.len() < 3 {
        return true;
    }
    // Were the vehicle at `c`, each query on the map was made at `c − (p̂_t − p̂_j)`: the share of
    // them with a component of their own mixture within 2r of that place.
    let supported = on
        .iter()
        .filter(|q| {
            let at = place_if_at(c, cur, q);
            q.comps.iter().any(|m| metres_apart(m.mu, at) <= 2.0 * r_m)
        })
        .count();
    supported as f64 >= p.recover_entry_support * on.len() as f64
}

/// The current query's own ranking (what `none` answers) as an STPE outcome: its candidates by
/// similarity, no estimate and no evidence, so never trusted.
fn single_query_outcome(cands: &[Candidate], top_n: usize, window_len: usize) -> StpeOutcome {
    let top: Vec<Scored> = cands
        .iter()
        .take(top_n)
        .map(|c| Scored {
            id: c.submap,
            centre: c.centre,
            score: f64::from(c.similarity),
            sim: Some(c.similarity),
        })
        .collect();
    let total = top.iter().map(|t| t.score.max(0.0)).sum();
    StpeOutcome {
        top,
        total,
        rival: 0.0,
        scored: cands.len(),
        estimate: None,
        mode_on_map: true,
        window_len,
        used: 0,
        evidence: 0,
    }
}

/// The trust rule applied to an STPE outcome.
fn trusted(p: &RefineParams, out: &StpeOutcome) -> bool {
    let top = out.top.first().map_or(0.0, |t| t.score);
    let spread = super::spread(p, out.estimate.as_ref());
    super::trust(p, out.evidence, top, out.rival, spread, out.mode_on_map).0
}

/// The answer of an untrusted outcome moved onto the current query's own best match next to it:
/// when the query's first candidate lies within `recover_snap_m` of the outcome's top and STPE
/// ranks it among its first `top_n`, it moves to the front of the ranking. Scores stay STPE's
/// (so the first entry may score below the second); the window and the estimate are untouched.
fn snap_to_query(p: &RefineParams, mut out: StpeOutcome, cands: &[Candidate]) -> StpeOutcome {
    let (Some(top), Some(c1)) = (out.top.first(), cands.first()) else { return out };
    if p.recover_snap_m <= 0.0 || metres_apart(c1.centre, top.centre) > p.recover_snap_m || trusted(p, &out) {
        return out;
    }
    if let Some(j) = out.top.iter().position(|t| t.id == c1.submap) {
        out.top[..=j].rotate_right(1);
    }
    out
}

/// One `stpe-recover` step; returns the STPE outcome of the (possibly cut) window, its answer
/// moved onto the current query's best match nearby when it is not trusted ([`snap_to_query`]).
pub(crate) fn step(
    st: &mut RecoverState,
    map: &MapIndex,
    p: &RefineParams,
    seq: u64,
    cands: &[Candidate],
    track: ([f64; 2], f64),
) -> StpeOutcome {
    let (out, entered) = window_step(st, map, p, seq, cands, track);
    let out = snap_to_query(p, out, cands);
    hold_dead_reckoned(st, map, p, out, (entered, cands), track)
}

/// Off the map by dead reckoning: within `recover_off_map_m` of travel after the last fix, the
/// fix moved on by the track has no submap within `r`, so no answer can be right. STPE's own
/// mode check misses this on a map not much larger than the window, whose mixtures the track
/// shifts to its edge. Off with `trust_mode_on_map`.
fn off_map_by_dead_reckoning(
    st: &RecoverState,
    map: &MapIndex,
    p: &RefineParams,
    (pos, dist): ([f64; 2], f64),
) -> bool {
    p.trust_mode_on_map
        && fix_moved_on(st, p.recover_off_map_m, (pos, dist))
            .is_some_and(|h| !map.any_within(h[0], h[1], p.r_m))
}

/// The last fix moved on by the track to track position `pos` (`c_fix + p̂_t − p̂_fix`), while
/// the vehicle has travelled at most `within_m` since it (travelled distance `dist` now).
fn fix_moved_on(st: &RecoverState, within_m: f64, (pos, dist): ([f64; 2], f64)) -> Option<[f64; 2]> {
    st.fix.filter(|f| dist - f.dist <= within_m).map(|f| super::moved_on(f.centre, f.pos, pos))
}

/// Whether `centre` lies within `2r` of one of the first `k` of a query's candidates: the cut's
/// support test, and the agreement with the query's own best match (`k` = 1) that lets the cut
/// second-guess a trusted answer and a fresh fix give way.
fn within_first(cands: &[Candidate], k: usize, centre: [f64; 2], r_m: f64) -> bool {
    cands.iter().take(k).any(|c| metres_apart(c.centre, centre) <= 2.0 * r_m)
}

/// Straight-line distance (m) between two map points.
fn metres_apart(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Dead reckoning from the last trusted answer (module doc): a trusted outcome becomes the
/// session's fix; an untrusted one whose answer is neither steady nor the entry rule's (either
/// may be, against a confirmed fix) and lies more than `recover_hold_radius_m` from the fix
/// moved on by the track since (`c_fix + p̂_t − p̂_fix`), within `recover_hold_m` of travel
/// after it, answers the submap at that place instead (in a hole of a map with room for a
/// window, the nearest submap within `r`), when the whole window would have been made on the
/// map or the fix is confirmed. The held submap goes first with the score STPE gave it (0 if
/// outside STPE's `top_n`), and STPE's top becomes its rival, so it is never trusted; the rest
/// of the ranking, the window and the estimate stay STPE's.
fn hold_dead_reckoned(
    st: &mut RecoverState,
    map: &MapIndex,
    p: &RefineParams,
    mut out: StpeOutcome,
    (entered, cands): (bool, &[Candidate]),
    (pos, dist): ([f64; 2], f64),
) -> StpeOutcome {
    if p.recover_hold_m <= 0.0 {
        return out;
    }
    let Some(top) = out.top.first() else {
        st.unheld.clear();
        return out;
    };
    // Whether the answer moved with the vehicle over the last `trust_stable_queries` queries
    // (the trust rule's stability check, on the answers before the hold): a steady alternative
    // to the fix, not a jump between look-alikes.
    let steady = super::follow_answer(&mut st.unheld, p.trust_stable_queries, pos, top.centre)
        .is_some_and(|drift| drift <= p.trust_stable_m);
    let here = fix_moved_on(st, p.recover_hold_m, (pos, dist));
    if off_map_by_dead_reckoning(st, map, p, (pos, dist)) {
        out.mode_on_map = false;
        return out;
    }
    let (top_centre, top_score) = (top.centre, top.score);
    let far_from_fix = here.is_some_and(|h| metres_apart(top_centre, h) > p.recover_hold_radius_m);
    let room_for_window = p.room_for_window(map.len(), map.grid_m());
    if trusted(p, &out) {
        let fix_rival = p.recover_fix_rival && room_for_window;
        if !(fix_rival && far_from_fix) {
            // Near the dead-reckoned fix the new fix continues its run of agreeing answers.
            let agreed_since = match (st.fix, here) {
                (Some(f), Some(_)) if !far_from_fix => f.agreed_since,
                _ => dist,
            };
            st.fix = Some(Fix { centre: top_centre, pos, dist, agreed_since });
            return out;
        }
        // Away from the dead-reckoned fix within the hold: the fix is a rival it has not
        // outlasted, so it is not trusted, and is held like any untrusted answer.
        out.rival = out.rival.max(top_score);
    }
    // A fix confirmed over `recover_hold_confirmed_m` on a map with room for a window outweighs
    // a steady alternative (a look-alike street moving with the vehicle), and holds wherever
    // the map has a submap at its place: the window may have crossed ground the map does not
    // show (a road built since the map), which is not leaving the map.
    let confirmed = p.recover_hold_confirmed_m > 0.0
        && room_for_window
        && st.fix.is_some_and(|f| f.confirmed_m() >= p.recover_hold_confirmed_m);
    // Otherwise a steady answer, or the entry rule's (the current query's own ranking), stands;
    // against a confirmed fix the entry rule's stands no more than a steady one: on a map with
    // room for a window the vehicle that seems to enter it comes out of a hole (a road the map
    // lacks), and its first queries still match a look-alike.
    if (steady || entered) && !confirmed {
        return out;
    }
    let Some(here) = here.filter(|_| far_from_fix) else { return out };
    // A fresh fix gives way to a window of as many queries as trust needs whose top is the
    // current query's own best match: at a drive's start a look-alike can be trusted for a query
    // or two before the queries see the truth, and the hold kept answering it until the window's
    // answer was steady (module doc, "A fresh fix"). A window just cut to its last metres is
    // not enough: the cut chose it for agreeing with the current candidates.
    if unconfirmed_fix(st, map, p)
        && within_first(cands, 1, top_centre, p.r_m)
        && out.evidence >= p.trust_min_used
    {
        st.fix = None;
        return out;
    }
    // On a map not much larger than the window the vehicle may have been off it: an
    // unconfirmed fix holds only where the whole window, were the vehicle there now, was made
    // on the map.
    if !confirmed && !st.stpe.window.iter().all(|q| on_map_if_at(map, p.r_m, here, pos, q)) {
        return out;
    }
    // The submap at that place; on a map with room for a window, where the map has a hole there
    // (a road it does not show), the nearest one within `r`. On a smaller map a missing node
    // near the place is mostly its edge, which the vehicle is leaving.
    let nearest_in_hole = || room_for_window.then(|| map.nearest_within(here[0], here[1], p.r_m)).flatten();
    let Some(id) = map.at_node(here[0], here[1]).or_else(nearest_in_hole) else { return out };
    let Some(centre) = map.centre(id) else { return out };
    let stpe_top = top_score;
    let held = match out.top.iter().position(|t| t.id == id) {
        Some(j) => out.top.remove(j),
        None => Scored { id, centre, score: 0.0, sim: None },
    };
    out.top.insert(0, held);
    out.top.truncate(p.top_n.max(1));
    out.rival = out.rival.max(stpe_top);
    out
}

/// Share of `recover_hold_confirmed_m` over which a fix's trusted answers must have agreed before
/// the cut stops second-guessing them and the fix stops giving way to the query's best match.
const SECOND_GUESS_SHARE: f64 = 0.5;

/// Whether no fix confirmed over `SECOND_GUESS_SHARE` of `recover_hold_confirmed_m` stands
/// behind the session's answers, on a map with room for a window (off with
/// `recover_hold_confirmed_m` = 0): then the cut may second-guess a trusted answer, and a fix
/// gives way to an answer at the current query's best match.
fn unconfirmed_fix(st: &RecoverState, map: &MapIndex, p: &RefineParams) -> bool {
    let confirmed_m = SECOND_GUESS_SHARE * p.recover_hold_confirmed_m;
    p.recover_hold_confirmed_m > 0.0
        && p.room_for_window(map.len(), map.grid_m())
        && !st.fix.is_some_and(|f| f.confirmed_m() >= confirmed_m)
}

/// The window part of [`step`]: STPE, the off-map pruning, the entry rule and the cut; whether
/// the entry rule answered.
fn window_step(
    st: &mut RecoverState,
    map: &MapIndex,
    p: &RefineParams,
    seq: u64,
    cands: &[Candidate],
    (pos, dist): ([f64; 2], f64),
) -> (StpeOutcome, bool) {
    let k = effective_k(p.recover_k, map.len());
    let lambda = p.window_lambda(super::Refiner::StpeRecover, map.len(), map.grid_m());
    let params = RefineParams { k, lambda, ..p.clone() };
    // The trust rule counts the used queries as the session's `lambda` would, and off the map by
    // dead reckoning no outcome is trusted (so the entry rule and the cut see it untrusted).
    let off_map = off_map_by_dead_reckoning(st, map, p, (pos, dist));
    let counted = |mut out: StpeOutcome| {
        out.evidence = stpe::used_count(out.window_len, p.lambda);
        out.mode_on_map &= !off_map;
        out
    };
    let mut out =
        counted(stpe::step(&mut st.stpe, map, &params, (seq, cands, member_weights(p, map)), (pos, dist)));
    if let Some((trial, alt)) = prune_off_map(st, map, &params, (seq, cands), (pos, dist), &out) {
        st.stpe = trial;
        out = counted(alt);
    }
    let mut entered = false;
    if p.recover_entry_queries > 0 {
        let entering = cands.first().is_some_and(|c| just_entered_at(st, map, p, c.centre));
        if entering && !trusted(p, &out) {
            out = single_query_outcome(cands, p.top_n, st.stpe.window.len());
            entered = true;
        }
    }
    let travelled = st.last_dist.map_or(0.0, |d| (dist - d).max(0.0));
    st.last_dist = Some(dist);
    let supported_by =
        |top: Option<&Scored>| top.is_none_or(|t| within_first(cands, p.recover_support_k, t.centre, p.r_m));
    if supported_by(out.top.first()) {
        st.unsupported_m = 0.0;
        return (out, entered);
    }
    st.unsupported_m += travelled;
    // A trusted answer (a clear winner over enough queries) is not second-guessed, unless on a
    // map with room for a window its trusted answers have agreed over less than half of
    // `recover_hold_confirmed_m`: at a drive's start a look-alike can collect a window's worth of
    // queries that did not see the truth (a road the map lacks) and be trusted before the first
    // query that does (module doc, "A trusted look-alike").
    let was_trusted = trusted(p, &out);
    if st.unsupported_m <= p.recover_disagree_m || (was_trusted && !unconfirmed_fix(st, map, p)) {
        return (out, entered);
    }
    // A trial cut: query t scored on the queries of the last `recover_keep_m` metres only. It
    // is kept only when its top is supported by the current candidates, so a hard stretch
    // where no place is supported does not throw the window away.
    let (trial, alt) =
        rescore_keeping(st, map, &params, (seq, cands), (pos, dist), |q| dist - q.dist <= p.recover_keep_m);
    let alt = counted(alt);
    if !supported_by(alt.top.first()) {
        return (out, entered);
    }
    // Against a trusted answer the alternative must be the current query's own best match: in a
    // stretch where the queries do not see the truth, some look-alike is always among the first
    // `recover_support_k`.
    if was_trusted && !alt.top.first().is_some_and(|t| within_first(cands, 1, t.centre, p.r_m)) {
        return (out, entered);
    }
    // A trusted answer cut away takes its unconfirmed fix with it: the hold would otherwise
    // keep answering the look-alike the cut has just left.
    if was_trusted {
        st.fix = None;
    }
    st.stpe = trial;
    st.unsupported_m = 0.0;
    st.cuts = st.cuts.saturating_add(1);
    (alt, false)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::Estimate;

    fn scored(id: u32, e: f64, score: f64) -> Scored {
        Scored { id, centre: [e, 0.0], score, sim: None }
    }

    /// An outcome ranking submaps 0, 1, 2 at 0, 20 and 40 m east; trusted when `used` is 8 or more.
    fn outcome(used: usize) -> StpeOutcome {
        StpeOutcome {
            top: vec![scored(0, 0.0, 3.0), scored(1, 20.0, 1.0), scored(2, 40.0, 0.5)],
            total: 4.5,
            rival: 0.5,
            scored: 3,
            estimate: Some(Estimate { position: [0.0, 0.0], cov: [[1.0, 0.0], [0.0, 1.0]] }),
            mode_on_map: true,
            window_len: used,
            used,
            evidence: used,
        }
    }

    fn query_matching(submap: u32, e: f64) -> Vec<Candidate> {
        vec![
            Candidate { submap, centre: [e, 0.0], similarity: 0.9 },
            Candidate { submap: 7, centre: [500.0, 0.0], similarity: 0.8 },
        ]
    }

    fn ids(out: &StpeOutcome) -> Vec<u32> {
        out.top.iter().map(|t| t.id).collect()
    }

    /// An untrusted outcome answering submap 50 (1 km east), then 51 and 5 (100 m east).
    fn far_outcome() -> StpeOutcome {
        StpeOutcome {
            top: vec![scored(50, 1000.0, 3.0), scored(51, 1020.0, 1.0), scored(5, 100.0, 0.5)],
            ..outcome(2)
        }
    }

    /// 40 × 40 submaps 20 m apart: 1,600, room for a window (625).
    fn grid() -> MapIndex {
        let centres: Vec<[f64; 2]> =
            (0..40).flat_map(|j| (0..40).map(move |i| [20.0 * i as f64, 20.0 * j as f64])).collect();
        MapIndex::new(&centres, 20.0).unwrap()
    }

    /// A clear answer at submap `id` of `map`, trusted by the rule on its own.
    fn clear_answer(map: &MapIndex, id: u32) -> StpeOutcome {
        StpeOutcome {
            top: vec![
                Scored { id, centre: map.centre(id).unwrap(), score: 3.0, sim: None },
                Scored { id: 1, centre: map.centre(1).unwrap(), score: 0.5, sim: None },
            ],
            ..outcome(8)
        }
    }

    /// A street of submaps every 20 m from x = 0 to 2 km (ids 0..=100).
    fn street() -> MapIndex {
        let centres: Vec<[f64; 2]> = (0..=100).map(|i| [20.0 * i as f64, 0.0]).collect();
        MapIndex::new(&centres, 20.0).unwrap()
    }

    #[test]
    fn a_hold_over_a_hole_in_the_map_answers_the_nearest_submap_within_r() {
        let p = RefineParams::default();
        // The 40 × 40 grid without the submaps of `hole` (a road the map does not show).
        let grid_without = |hole: &dyn Fn(usize, usize) -> bool| {
            let centres: Vec<[f64; 2]> = (0..40)
                .flat_map(|j| (0..40).map(move |i| (i, j)))
                .filter(|&(i, j)| !hole(i, j))
                .map(|(i, j)| [20.0 * i as f64, 20.0 * j as f64])
                .collect();
            MapIndex::new(&centres, 20.0).unwrap()
        };
        let fix_then_hold_at = |map: &MapIndex, x: f64| {
            let mut st = RecoverState::default();
            hold_dead_reckoned(&mut st, map, &p, outcome(8), (false, &[]), ([0.0, 0.0], 0.0));
            hold_dead_reckoned(&mut st, map, &p, far_outcome(), (false, &[]), ([x, 0.0], x))
        };
        // No submap at (100, 0): ids 0..=4 are x = 0..80 m of the first row, id 5 is x = 120 m.
        let map = grid_without(&|i, j| (i, j) == (5, 0));
        // 100 m on, the dead-reckoned place is the hole: x = 80 and 120 m (and (100, 20)) are
        // 20 m from it, the lowest id answers, never trusted.
        let held = fix_then_hold_at(&map, 100.0);
        assert_eq!(ids(&held)[0], 4);
        assert!(!trusted(&p, &held));
        // At 112 m the node is x = 120 m: the submap at that place.
        assert_eq!(ids(&fix_then_hold_at(&map, 112.0))[0], 5);
        // A hole wider than r (x = 80 … 120 m of the first two rows): no submap within 30 m of
        // (100, 0), off the map; STPE's answer stands, not trusted.
        let map = grid_without(&|i, j| (4..=6).contains(&i) && j <= 1);
        let off = fix_then_hold_at(&map, 100.0);
        assert_eq!((ids(&off), off.mode_on_map), (vec![50, 51, 5], false));
        // On a map without room for a window (the street, 100 submaps) a missing node is its
        // edge more often than a hole: nothing is held there.
        let centres: Vec<[f64; 2]> = (0..=100).filter(|&i| i != 5).map(|i| [20.0 * i as f64, 0.0]).collect();
        let street = MapIndex::new(&centres, 20.0).unwrap();
        let stands = fix_then_hold_at(&street, 100.0);
        assert_eq!((ids(&stands), stands.mode_on_map), (vec![50, 51, 5], true));
        assert_eq!(ids(&fix_then_hold_at(&street, 112.0))[0], 5);
    }

    #[test]
    fn an_untrusted_answer_far_from_the_dead_reckoned_fix_gives_way_to_it() {
        let (map, p) = (street(), RefineParams::default());
        let hold = |st: &mut RecoverState, out: StpeOutcome, x: f64, entered: bool| {
            hold_dead_reckoned(st, &map, &p, out, (entered, &[]), ([x, 0.0], x))
        };
        let mut st = RecoverState::default();
        // Nothing trusted yet: nothing to hold.
        assert_eq!(ids(&hold(&mut st, far_outcome(), 0.0, false)), [50, 51, 5]);
        // A trusted answer at submap 0 with the track at the origin becomes the fix, unchanged.
        assert_eq!(ids(&hold(&mut st, outcome(8), 0.0, false)), [0, 1, 2]);
        assert_eq!(st.fix, Some(Fix { centre: [0.0, 0.0], pos: [0.0, 0.0], dist: 0.0, agreed_since: 0.0 }));
        // 100 m on, the vehicle is at submap 5 if the fix was right: it answers, with STPE's
        // score for it and STPE's top as its rival, so never trusted.
        let held = hold(&mut st, far_outcome(), 100.0, false);
        assert_eq!(ids(&held), [5, 50, 51]);
        assert_eq!((held.top[0].score, held.rival), (0.5, 3.0));
        assert!(!trusted(&p, &held));
        // At 300 m, submap 15, which STPE did not rank: it goes first with score 0.
        let held = hold(&mut st, far_outcome(), 300.0, false);
        assert_eq!((ids(&held), held.top[0].score), (vec![15, 50, 51, 5], 0.0));
        // An answer within 60 m of the dead-reckoned place stands, as does the entry rule's.
        let near = StpeOutcome { top: vec![scored(7, 140.0, 3.0), scored(50, 1000.0, 1.0)], ..outcome(2) };
        assert_eq!(ids(&hold(&mut st, near, 100.0, false)), [7, 50]);
        assert_eq!(ids(&hold(&mut st, far_outcome(), 100.0, true)), [50, 51, 5]);
        // Beyond 400 m of travel after the fix, or off the map, nothing is held; the fix stays.
        assert_eq!(ids(&hold(&mut st, far_outcome(), 401.0, false)), [50, 51, 5]);
        let off_map =
            hold_dead_reckoned(&mut st, &map, &p, far_outcome(), (false, &[]), ([0.0, 300.0], 300.0));
        assert_eq!(ids(&off_map), [50, 51, 5]);
        assert!(st.fix.is_some());
        // A steady answer stands: one that has moved with the track over the last eight queries
        // (here the vehicle stands still and so does the answer).
        let mut st = RecoverState::default();
        hold(&mut st, outcome(8), 0.0, false);
        let held: Vec<Vec<u32>> = (0..10).map(|_| ids(&hold(&mut st, far_outcome(), 100.0, false))).collect();
        assert!(held[..8].iter().all(|h| h[0] == 5), "{held:?}");
        assert_eq!(held[8..], [vec![50, 51, 5], vec![50, 51, 5]]);
        // With the hold off, nothing is held and no fix is kept.
        let off = RefineParams { recover_hold_m: 0.0, ..RefineParams::default() };
        let mut st = RecoverState::default();
        hold_dead_reckoned(&mut st, &map, &off, outcome(8), (false, &[]), ([0.0, 0.0], 0.0));
        assert_eq!(st.fix, None);
        let out = hold_dead_reckoned(&mut st, &map, &off, far_outcome(), (false, &[]), ([100.0, 0.0], 100.0));
        assert_eq!(ids(&out), [50, 51, 5]);
    }

    /// Once the last fix moved on by the track has left the map, no answer is trusted (its mode
    /// is reported off the map) and the fix stays where it was; the check lapses
    /// `recover_off_map_m` after the fix, and is off with `trust_mode_on_map` or without the hold.
    #[test]
    fn no_answer_is_trusted_once_the_dead_reckoned_fix_is_off_the_map() {
        let (map, p) = (street(), RefineParams::default());
        // A clear answer at the street's submap nearest `x` (its last one is at 2000 m).
        let answer_at = |x: f64| {
            let e = (x / 20.0).round().min(100.0) * 20.0;
            StpeOutcome { top: vec![scored((e / 20.0) as u32, e, 3.0), scored(1, 20.0, 1.0)], ..outcome(8) }
        };
        let step = |st: &mut RecoverState, q: &RefineParams, x: f64| {
            hold_dead_reckoned(st, &map, q, answer_at(x), (false, &[]), ([x, 0.0], x))
        };
        let mut st = RecoverState::default();
        // Trusted 100 m and 40 m before the street's end, and 20 m past it (the last submap
        // within r): each becomes the fix.
        for x in [1900.0, 1960.0, 2020.0] {
            let out = step(&mut st, &p, x);
            assert!(trusted(&p, &out) && out.mode_on_map, "at {x} m");
        }
        let fix = st.fix;
        assert_eq!(fix.map(|f| (f.centre, f.pos, f.dist)), Some(([2000.0, 0.0], [2020.0, 0.0], 2020.0)));
        // 31 m and more past the last submap by dead reckoning: never trusted, the answer itself
        // STPE's, the fix kept.
        for x in [2051.0, 2200.0, 2420.0] {
            let out = step(&mut st, &p, x);
            assert!(!out.mode_on_map && !trusted(&p, &out), "at {x} m");
            assert_eq!(ids(&out), [100, 1]);
            assert_eq!(st.fix, fix);
        }
        // The check lasts `recover_off_map_m` (2 km) after the fix, longer than the hold (400 m).
        for x in [2421.0, 3000.0, 4020.0] {
            assert!(!trusted(&p, &step(&mut st, &p, x)), "at {x} m");
            assert_eq!(st.fix, fix);
        }
        // Then the dead reckoning lapses, and so does the check.
        assert!(trusted(&p, &step(&mut st, &p, 4021.0)));
        let short = RefineParams { recover_off_map_m: 400.0, ..p.clone() };
        let mut st = RecoverState { fix, ..RecoverState::default() };
        assert!(!trusted(&short, &step(&mut st, &short, 2420.0)));
        assert!(trusted(&short, &step(&mut st, &short, 2421.0)));
        // Inside the window step too: off the map by dead reckoning, STPE's outcome is untrusted
        // (so the entry rule and the cut treat it as such).
        let mut st = RecoverState { fix, ..RecoverState::default() };
        let cands = query_matching(100, 2000.0);
        for (seq, x) in [(0u64, 2200.0), (1, 2205.0)] {
            let (out, _) = window_step(&mut st, &map, &p, seq, &cands, ([x, 0.0], x));
            assert!(!out.mode_on_map, "at {x} m");
        }
        let mut st = RecoverState { fix, ..RecoverState::default() };
        let (out, _) = window_step(&mut st, &map, &p, 0, &cands, ([2020.0, 0.0], 2020.0));
        assert!(out.mode_on_map, "on the map by dead reckoning");
        // Without the mode check, or without the hold, nothing changes off the map.
        for q in [
            RefineParams { trust_mode_on_map: false, ..RefineParams::default() },
            RefineParams { recover_hold_m: 0.0, ..RefineParams::default() },
        ] {
            let mut st = RecoverState::default();
            step(&mut st, &q, 2020.0);
            let out = step(&mut st, &q, 2200.0);
            assert!(out.mode_on_map && trusted(&q, &out), "{q:?}");
        }
    }

    /// On a map with room for a window, an answer farther than `recover_hold_radius_m` from the
    /// dead-reckoned fix is not trusted within the hold (the fix is its rival) and is held like an
    /// untrusted one; near the fix, past the hold, on a smaller map or with the rule off it is
    /// trusted and becomes the fix.
    #[test]
    fn an_answer_away_from_the_dead_reckoned_fix_is_not_trusted_within_the_hold() {
        let map = grid();
        let p = RefineParams::default();
        assert!(p.recover_fix_rival && p.room_for_window(map.len(), map.grid_m()));
        assert!(!p.room_for_window(street().len(), 20.0));
        let id_at = |e: f64, n: f64| map.at_node(e, n).unwrap();
        let go = |st: &mut RecoverState, q: &RefineParams, id: u32, x: f64, dist: f64| {
            hold_dead_reckoned(st, &map, q, clear_answer(&map, id), (false, &[]), ([x, 0.0], dist))
        };
        let mut st = RecoverState::default();
        assert!(trusted(&p, &go(&mut st, &p, id_at(0.0, 0.0), 0.0, 0.0)));
        let fix = st.fix;
        // 100 m on, a clear answer 500 m from where the fix has moved to: not trusted, held there.
        let out = go(&mut st, &p, id_at(400.0, 400.0), 100.0, 100.0);
        assert!(!trusted(&p, &out));
        assert_eq!(out.top[0].id, id_at(100.0, 0.0));
        assert_eq!(st.fix, fix);
        // Near the moved-on fix it is trusted and becomes the fix.
        assert!(trusted(&p, &go(&mut st, &p, id_at(120.0, 0.0), 120.0, 120.0)));
        assert_eq!(st.fix.map(|f| f.centre), Some([120.0, 0.0]));
        // Past the hold (400 m of travel after the fix) the far answer is trusted and is the fix.
        let out = go(&mut st, &p, id_at(400.0, 400.0), 520.0, 520.1);
        assert!(trusted(&p, &out) && out.top[0].id == id_at(400.0, 400.0));
        assert_eq!(st.fix.map(|f| f.centre), Some([400.0, 400.0]));
        // With the rule off the far answer is trusted within the hold too.
        let off = RefineParams { recover_fix_rival: false, ..p.clone() };
        let mut st = RecoverState::default();
        go(&mut st, &off, id_at(0.0, 0.0), 0.0, 0.0);
        assert!(trusted(&off, &go(&mut st, &off, id_at(400.0, 400.0), 100.0, 100.0)));
        // On a map without room for a window (the street, 101 submaps) the rule does not apply.
        let street = street();
        let mut st = RecoverState::default();
        hold_dead_reckoned(&mut st, &street, &p, clear_answer(&street, 0), (false, &[]), ([0.0, 0.0], 0.0));
        let out = hold_dead_reckoned(
            &mut st,
            &street,
            &p,
            clear_answer(&street, 50),
            (false, &[]),
            ([100.0, 0.0], 100.0),
        );
        assert!(trusted(&p, &out) && out.top[0].id == 50);
    }

    /// The submap at grid node (e, n) of `map`.
    fn id_at(map: &MapIndex, e: f64, n: f64) -> u32 {
        map.at_node(e, n).unwrap()
    }

    /// Trusted answers along the row n = 0 of `map` from x = 0 to `to`, the track driving east:
    /// the state after them (its fix's answers agreed over `to` metres).
    fn drive_trusted(map: &MapIndex, q: &RefineParams, to: f64) -> RecoverState {
        let mut st = RecoverState::default();
        for i in 0..=(to / 20.0) as usize {
            let x = 20.0 * i as f64;
            let out = hold_dead_reckoned(
                &mut st,
                map,
                q,
                clear_answer(map, id_at(map, x, 0.0)),
                (false, &[]),
                ([x, 0.0], x),
            );
            assert!(trusted(q, &out));
        }
        st
    }

    /// Two 20-submap streets 400 m apart (40 submaps: no room for a window).
    fn two_short_streets() -> MapIndex {
        let centres: Vec<[f64; 2]> = (0..20)
            .map(|i| [20.0 * i as f64, 0.0])
            .chain((0..20).map(|i| [20.0 * i as f64, 400.0]))
            .collect();
        MapIndex::new(&centres, 20.0).unwrap()
    }

    /// A fix whose trusted answers have agreed over `recover_hold_confirmed_m` (200 m) holds
    /// against a steady answer and where the window crossed ground the map does not show; a
    /// fresher fix, a smaller map or the rule off leave both to stand as before.
    #[test]
    fn a_confirmed_fix_holds_against_a_steady_answer_and_across_ground_the_map_does_not_show() {
        let map = grid();
        let p = RefineParams::default();
        assert_eq!(p.recover_hold_confirmed_m, 200.0);
        // Standing at x = 260, an untrusted answer 400 m north of the vehicle (steady while it
        // stands still), the entry rule's or not: the answer given.
        let hold_steady_far = |st: &mut RecoverState, q: &RefineParams, map: &MapIndex, entered: bool| {
            let top =
                vec![Scored { id: id_at(map, 260.0, 400.0), centre: [260.0, 400.0], score: 3.0, sim: None }];
            let out = StpeOutcome { top, ..outcome(2) };
            hold_dead_reckoned(st, map, q, out, (entered, &[]), ([260.0, 0.0], 260.0)).top[0].id
        };
        // The fix's agreeing answers are counted: 200 m from the first to the last.
        let st = drive_trusted(&map, &p, 200.0);
        let fix = st.fix.unwrap();
        assert_eq!((fix.centre, fix.agreed_since, fix.confirmed_m()), ([200.0, 0.0], 0.0, 200.0));
        // Standing at x = 260, ten steady far answers: all held at the dead-reckoned place, where
        // an unconfirmed fix (160 m) gives way to the steady answer after eight.
        let held_ids = |mut st: RecoverState, q: &RefineParams, map: &MapIndex| -> Vec<u32> {
            (0..10).map(|_| hold_steady_far(&mut st, q, map, false)).collect()
        };
        let here = id_at(&map, 260.0, 0.0);
        assert!(held_ids(st.clone(), &p, &map).iter().all(|&id| id == here));
        let fresh = held_ids(drive_trusted(&map, &p, 160.0), &p, &map);
        assert!(fresh[..8].iter().all(|&id| id == here), "{fresh:?}");
        assert!(fresh[8..].iter().all(|&id| id == id_at(&map, 260.0, 400.0)), "{fresh:?}");
        // With the rule off (0) a 200 m chain is not enough either.
        let off = RefineParams { recover_hold_confirmed_m: 0.0, ..p.clone() };
        assert_eq!(held_ids(drive_trusted(&map, &off, 200.0), &off, &map), fresh);
        // A window query the track puts off the map (made 2 km west of the vehicle, as if on a
        // road the map lacks): the confirmed fix still holds there, an unconfirmed one does not.
        let off_map_query = WindowQuery { seq: 1, pos: [-1800.0, 0.0], dist: 0.0, comps: Vec::new() };
        let with_query = |mut st: RecoverState| {
            st.stpe.window.push_back(off_map_query.clone());
            st.stpe.window.push_back(WindowQuery {
                seq: 2,
                pos: [260.0, 0.0],
                dist: 260.0,
                comps: Vec::new(),
            });
            hold_steady_far(&mut st, &p, &map, false)
        };
        assert_eq!(with_query(drive_trusted(&map, &p, 200.0)), here);
        assert_eq!(with_query(drive_trusted(&map, &p, 160.0)), id_at(&map, 260.0, 400.0));
        // The entry rule's answer (the current query's own ranking, as when the vehicle comes out
        // of a hole in the map) gives way to a confirmed fix and stands against an unconfirmed one.
        let entered = |mut st: RecoverState| hold_steady_far(&mut st, &p, &map, true);
        assert_eq!(entered(drive_trusted(&map, &p, 200.0)), here);
        assert_eq!(entered(drive_trusted(&map, &p, 160.0)), id_at(&map, 260.0, 400.0));
        // A trusted answer past the hold, far from the fix, starts a new run: confirmed over 0 m.
        let mut st = drive_trusted(&map, &p, 200.0);
        let far = clear_answer(&map, id_at(&map, 700.0, 600.0));
        assert!(trusted(
            &p,
            &hold_dead_reckoned(&mut st, &map, &p, far, (false, &[]), ([700.0, 0.0], 700.0))
        ));
        assert_eq!(st.fix.map(|f| (f.centre, f.confirmed_m())), Some(([700.0, 600.0], 0.0)));
        // On a map without room for a window (two 20-submap streets) the steady answer stands
        // after eight queries however long the fix was confirmed.
        let street = two_short_streets();
        let st = drive_trusted(&street, &p, 200.0);
        assert_eq!(st.fix.map(|f| f.confirmed_m()), Some(200.0));
        let ids = held_ids(st, &p, &street);
        assert!(ids[8..].iter().all(|&id| id == id_at(&street, 260.0, 400.0)), "{ids:?}");
    }

    /// On a map with room for a window, a fix whose trusted answers have agreed over less than
    /// 100 m (half of `recover_hold_confirmed_m`) gives way to an answer far from it that is the
    /// current query's own first candidate (within `2r`) and the top of a window of as many
    /// queries as trust needs, and is dropped; a fix confirmed over 100 m, a first candidate
    /// elsewhere, a window just cut, a smaller map or the confirmation off keep the hold.
    #[test]
    fn a_fresh_fix_gives_way_to_the_query_s_own_best_match() {
        let map = grid();
        let p = RefineParams::default();
        // 100 m past the fix's last answer, an answer 400 m north of the vehicle (not steady:
        // the first one there) from a window of `used` queries, untrusted (no clear margin); the
        // query's first candidate at `first` (or none). The answer given.
        let answer_of = |st: &mut RecoverState,
                         q: &RefineParams,
                         map: &MapIndex,
                         x: f64,
                         first: Option<[f64; 2]>,
                         used| {
            let top = vec![Scored { id: id_at(map, x, 400.0), centre: [x, 400.0], score: 3.0, sim: None }];
            let out = StpeOutcome { top, rival: 2.5, ..outcome(used) };
            assert!(!trusted(q, &out));
            let c1 = first.map(|centre| Candidate { submap: 0, centre, similarity: 0.9 });
            hold_dead_reckoned(st, map, q, out, (false, c1.as_slice()), ([x, 0.0], x)).top[0].centre
        };
        let full = p.trust_min_used;
        let (north, here) = (|x: f64| [x, 400.0], |x: f64| [x, 0.0]);
        // A fix agreed over 40 m: the far answer that the query's first candidate (20 m from it)
        // agrees with stands, and the fix goes: the next far answer stands whatever the query.
        let mut st = drive_trusted(&map, &p, 40.0);
        assert_eq!(answer_of(&mut st, &p, &map, 140.0, Some([160.0, 400.0]), full), north(140.0));
        assert_eq!(st.fix, None);
        assert_eq!(answer_of(&mut st, &p, &map, 145.0, None, full), north(145.0));
        // The query's first candidate elsewhere (at the dead-reckoned place, or 80 m from the
        // answer), or none; or a window just cut (fewer queries than trust needs: the cut chose
        // its top for agreeing with the current candidates): held, the fix kept.
        for (first, used) in [
            (Some(here(140.0)), full),
            (Some([220.0, 400.0]), full),
            (None, full),
            (Some(north(140.0)), full - 1),
        ] {
            let mut st = drive_trusted(&map, &p, 40.0);
            assert_eq!(answer_of(&mut st, &p, &map, 140.0, first, used), here(140.0), "{first:?}, {used}");
            assert!(st.fix.is_some());
        }
        // A fix agreed over 100 m, or any fix with the confirmation off: held.
        let off = RefineParams { recover_hold_confirmed_m: 0.0, ..p.clone() };
        for (q, to) in [(&p, 100.0), (&off, 40.0)] {
            let mut st = drive_trusted(&map, q, to);
            let x = to + 100.0;
            assert_eq!(answer_of(&mut st, q, &map, x, Some(north(x)), full), here(x), "{to}");
        }
        // On a map without room for a window (two 20-submap streets 400 m apart): held.
        let streets = two_short_streets();
        let mut st = drive_trusted(&streets, &p, 40.0);
        assert_eq!(answer_of(&mut st, &p, &streets, 140.0, Some(north(140.0)), full), here(140.0));
    }

    #[test]
    fn an_untrusted_answer_moves_to_the_query_s_best_match_next_to_it() {
        let p = RefineParams::default();
        assert!(!trusted(&p, &outcome(2)) && trusted(&p, &outcome(8)));
        // The query's best match is the neighbour 20 m away: it answers, the rest keep their order.
        let out = snap_to_query(&p, outcome(2), &query_matching(1, 20.0));
        assert_eq!(ids(&out), [1, 0, 2]);
        assert_eq!(out.top[0].score, 1.0, "scores stay STPE's");
        // A trusted answer is kept.
        assert_eq!(ids(&snap_to_query(&p, outcome(8), &query_matching(1, 20.0))), [0, 1, 2]);
        // 40 m is beyond recover_snap_m (30 m); a snap radius of 0 never moves the answer.
        assert_eq!(ids(&snap_to_query(&p, outcome(2), &query_matching(2, 40.0))), [0, 1, 2]);
        let off = RefineParams { recover_snap_m: 0.0, ..RefineParams::default() };
        assert_eq!(ids(&snap_to_query(&off, outcome(2), &query_matching(1, 20.0))), [0, 1, 2]);
        // A match next to the answer that STPE does not rank among its top is not brought in.
        assert_eq!(ids(&snap_to_query(&p, outcome(2), &query_matching(9, 10.0))), [0, 1, 2]);
        // The query agrees already, or has no candidates: nothing changes.
        assert_eq!(ids(&snap_to_query(&p, outcome(2), &query_matching(0, 0.0))), [0, 1, 2]);
        assert_eq!(ids(&snap_to_query(&p, outcome(2), &[])), [0, 1, 2]);
    }
}
