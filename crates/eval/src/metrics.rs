//! Recall@N (SPEC §6), robustness over a drive (wrong stretches, the trust flag) and timing
//! summaries.

use serde::{Deserialize, Serialize};

/// The N of Recall@N that every report gives (SPEC §6).
pub const RECALL_NS: [usize; 4] = [1, 5, 10, 30];

/// A result counts as correct when its centre is within this distance of the truth (SPEC §6).
pub const RECALL_RADIUS_M: f64 = 30.0;

/// Rank (1-based) of the first entry of `ranking` whose centre lies within `radius` (inclusive)
/// of `truth`; `None` when none does.
pub fn first_correct_rank<I>(ranking: I, truth: [f64; 2], radius: f64) -> Option<usize>
where
    I: IntoIterator<Item = [f64; 2]>,
{
    let r2 = radius * radius;
    ranking
        .into_iter()
        .position(|c| (c[0] - truth[0]).powi(2) + (c[1] - truth[1]).powi(2) <= r2)
        .map(|i| i + 1)
}

/// Fraction of queries whose first correct rank is at most `n` (0 for no queries).
pub fn recall_at(ranks: &[Option<usize>], n: usize) -> f64 {
    if ranks.is_empty() {
        return 0.0;
    }
    hits_at(ranks, n) as f64 / ranks.len() as f64
}

/// Number of queries whose first correct rank is at most `n`.
pub fn hits_at(ranks: &[Option<usize>], n: usize) -> usize {
    ranks.iter().filter(|r| r.is_some_and(|r| r <= n)).count()
}

/// Recall at each of [`RECALL_NS`], over all queries and over the reachable ones only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecallSet {
    /// `n` → fraction of all evaluated queries.
    pub recall: Vec<RecallAt>,
    /// `n` → fraction of the reachable queries (`None` when no query is reachable).
    pub recall_reachable: Vec<RecallAtOpt>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RecallAt {
    pub n: usize,
    pub recall: f64,
    pub hits: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RecallAtOpt {
    pub n: usize,
    pub recall: Option<f64>,
    pub hits: usize,
}

impl RecallSet {
    /// `ranks[i]`: first correct rank of query `i`; `reachable[i]`: whether any map submap lies
    /// within the radius of its truth.
    pub fn compute(ranks: &[Option<usize>], reachable: &[bool]) -> Self {
        let reach: Vec<Option<usize>> =
            ranks.iter().zip(reachable).filter(|(_, &ok)| ok).map(|(r, _)| *r).collect();
        Self {
            recall: RECALL_NS
                .iter()
                .map(|&n| RecallAt { n, recall: recall_at(ranks, n), hits: hits_at(ranks, n) })
                .collect(),
            recall_reachable: RECALL_NS
                .iter()
                .map(|&n| RecallAtOpt {
                    n,
                    recall: (!reach.is_empty()).then(|| recall_at(&reach, n)),
                    hits: hits_at(&reach, n),
                })
                .collect(),
        }
    }

    pub fn at(&self, n: usize) -> Option<f64> {
        self.recall.iter().find(|r| r.n == n).map(|r| r.recall)
    }
}

/// A run of consecutive queries that share a property (wrong answers, or a truth the queries'
/// own candidates do not see), measured along the driven path like every stretch of a report:
/// from the run's first query to the next query after it, or to the last query when the run
/// lasts to the end of the drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stretch {
    /// Index of the run's first query.
    pub first: usize,
    /// Length (m).
    pub len_m: f64,
    /// Whether the run lasts to the end of the drive.
    pub to_end: bool,
}

/// The runs of queries `i` with `in_run(i)`, in drive order; `distance_m[i]` is the path length
/// at query `i`, and its length the number of queries.
pub fn stretches(distance_m: &[f64], in_run: impl Fn(usize) -> bool) -> Vec<Stretch> {
    let (n, d) = (distance_m.len(), distance_m);
    let mut out = Vec::new();
    let mut i = 0;
    while i < n {
        if !in_run(i) {
            i += 1;
            continue;
        }
        let first = i;
        while i < n && in_run(i) {
            i += 1;
        }
        let to_end = i == n;
        out.push(Stretch { first, len_m: d[i.min(n - 1)] - d[first], to_end });
    }
    out
}

/// How a drive went over time, for one refiner: an answer is correct when its rank-1 centre is
/// within [`RECALL_RADIUS_M`] of the truth. Stretches are measured along the driven path.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Robustness {
    /// The longest run of consecutive wrong answers: from the first wrong query of the run to
    /// the next correct one (to the last query when it never recovered), in metres.
    pub longest_wrong_m: f64,
    /// Path length driven until the first correct answer (0 when the first is correct).
    pub first_correct_m: Option<f64>,
    /// Wrong stretches after the first correct answer that ended in a correct one: how many,
    /// their mean and their longest length (m).
    pub recoveries: usize,
    pub mean_recovery_m: Option<f64>,
    pub max_recovery_m: Option<f64>,
    /// Whether the drive ended on a wrong stretch (it did not recover before the end).
    pub ends_wrong: bool,
    /// The longest run of unseen queries ([`Unseen`]) that begins before this refiner's first
    /// correct answer (m): at a drive's start no fix exists yet to carry the vehicle through
    /// it, so that much of a wrong start only the window's older queries could have avoided.
    #[serde(default)]
    pub unseen_at_start_m: f64,
    pub correct: usize,
    pub trusted: usize,
    pub trusted_correct: usize,
    /// Share of trusted answers that are correct (`None` without trusted answers).
    pub trusted_precision: Option<f64>,
    /// Share of correct answers that are trusted (`None` without correct answers).
    pub trusted_recall: Option<f64>,
}

impl Robustness {
    /// `correct[i]`, `trusted[i]`: query `i`'s answer; `unseen`: the drive's runs of unseen
    /// queries ([`Unseen::runs`], the same for every refiner); `distance_m[i]`: path length at
    /// query `i`.
    pub fn compute(correct: &[bool], trusted: &[bool], unseen: &[Stretch], distance_m: &[f64]) -> Self {
        let n = correct.len().min(trusted.len()).min(distance_m.len());
        let (correct, trusted, d) = (&correct[..n], &trusted[..n], &distance_m[..n]);
        let first = correct.iter().position(|&c| c);
        let mut r = Self { first_correct_m: first.map(|i| d[i] - d[0]), ..Self::default() };
        let mut recoveries = Vec::new();
        for s in stretches(d, |i| !correct[i]) {
            r.longest_wrong_m = r.longest_wrong_m.max(s.len_m);
            r.ends_wrong |= s.to_end;
            if !s.to_end && first.is_some_and(|f| s.first > f) {
                recoveries.push(s.len_m);
            }
        }
        r.recoveries = recoveries.len();
        if !recoveries.is_empty() {
            r.mean_recovery_m = Some(recoveries.iter().sum::<f64>() / recoveries.len() as f64);
            r.max_recovery_m = recoveries.iter().copied().reduce(f64::max);
        }
        r.unseen_at_start_m = unseen
            .iter()
            .filter(|s| s.first < n && first.is_none_or(|f| s.first < f))
            .map(|s| s.len_m)
            .fold(0.0, f64::max);
        r.correct = correct.iter().filter(|&&c| c).count();
        r.trusted = trusted.iter().filter(|&&t| t).count();
        r.trusted_correct = correct.iter().zip(trusted).filter(|(&c, &t)| c && t).count();
        r.trusted_precision = (r.trusted > 0).then(|| r.trusted_correct as f64 / r.trusted as f64);
        r.trusted_recall = (r.correct > 0).then(|| r.trusted_correct as f64 / r.correct as f64);
        r
    }
}

/// The queries whose own candidates do not see their truth: none of their first
/// [`UNSEEN_CANDIDATES`] (what `none` ranks) lies within the radius. No refiner answers such a
/// query right but from the window's older queries or by dead reckoning from a fix, so this
/// says how much of a long wrong stretch no query could have caught.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Unseen {
    /// How many (the unreachable ones among them).
    pub queries: usize,
    /// The longest run of them (m, measured as wrong stretches are).
    pub longest_m: f64,
}

/// Candidates of a query that are looked at for [`Unseen`]: the longest ranking a report scores
/// (Recall@30).
pub const UNSEEN_CANDIDATES: usize = RECALL_NS[RECALL_NS.len() - 1];

impl Unseen {
    /// The runs of unseen queries: `seen[i]` whether query `i`'s own candidates see its truth,
    /// `distance_m` as for [`Robustness::compute`] (the shorter slice bounds both).
    pub fn runs(seen: &[bool], distance_m: &[f64]) -> Vec<Stretch> {
        let n = seen.len().min(distance_m.len());
        stretches(&distance_m[..n], |i| !seen[i])
    }

    /// The figures of `seen` and its runs ([`Unseen::runs`]).
    pub fn of(seen: &[bool], runs: &[Stretch]) -> Self {
        Self {
            queries: seen.iter().filter(|&&s| !s).count(),
            longest_m: runs.iter().map(|s| s.len_m).fold(0.0, f64::max),
        }
    }
}

/// Median, 90th percentile and mean of a sample of durations (ms).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TimeSummary {
    pub median_ms: f64,
    pub p90_ms: f64,
    pub mean_ms: f64,
    pub samples: usize,
}

impl TimeSummary {
    /// Percentiles by linear interpolation between order statistics; zeros for no samples.
    pub fn of(samples: &[f64]) -> Self {
        let mut v: Vec<f64> = samples.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let pos = p * (v.len() - 1) as f64;
            let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
            v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
        };
        Self {
            median_ms: q(0.5),
            p90_ms: q(0.9),
            mean_ms: v.iter().sum::<f64>() / v.len() as f64,
            samples: v.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_correct_rank_by_hand() {
        let truth = [100.0, 200.0];
        let ranking = [[300.0, 200.0], [100.0, 231.0], [120.0, 210.0], [100.0, 200.0]];
        assert_eq!(first_correct_rank(ranking, truth, 30.0), Some(3));
        // Exactly on the radius counts (inclusive), like the map's `within`.
        assert_eq!(first_correct_rank([[130.0, 200.0]], truth, 30.0), Some(1));
        assert_eq!(first_correct_rank([[130.001, 200.0]], truth, 30.0), None);
        assert_eq!(first_correct_rank(std::iter::empty(), truth, 30.0), None);
        // Two correct entries (e.g. tied scores): the first in ranking order decides.
        assert_eq!(first_correct_rank([[0.0, 0.0], [110.0, 200.0], [90.0, 200.0]], truth, 30.0), Some(2));
    }

    #[test]
    fn recall_counts_and_is_monotone() {
        let ranks = [Some(1), Some(2), Some(6), None, Some(30), Some(31), Some(1), None];
        assert_eq!(hits_at(&ranks, 1), 2);
        assert_eq!(hits_at(&ranks, 5), 3);
        assert_eq!(hits_at(&ranks, 10), 4);
        assert_eq!(hits_at(&ranks, 30), 5);
        assert!((recall_at(&ranks, 1) - 0.25).abs() < 1e-12);
        assert!((recall_at(&ranks, 30) - 5.0 / 8.0).abs() < 1e-12);
        assert_eq!(recall_at(&[], 1), 0.0);
        let set = RecallSet::compute(&ranks, &[true; 8]);
        let r: Vec<f64> = set.recall.iter().map(|r| r.recall).collect();
        assert!(r.windows(2).all(|w| w[0] <= w[1]), "{r:?}");
        assert_eq!(set.at(10), Some(0.5));
    }

    #[test]
    fn unreachable_queries_are_left_out_of_reachable_recall() {
        // Queries 3 and 7 have no submap within 30 m: they can never be hits.
        let ranks = [Some(1), Some(1), Some(4), None, Some(12), None, Some(1), None];
        let reachable = [true, true, true, false, true, true, true, false];
        let set = RecallSet::compute(&ranks, &reachable);
        assert_eq!(set.recall[0], RecallAt { n: 1, recall: 3.0 / 8.0, hits: 3 });
        assert_eq!(set.recall_reachable[0], RecallAtOpt { n: 1, recall: Some(3.0 / 6.0), hits: 3 });
        assert_eq!(set.recall_reachable[3].recall, Some(5.0 / 6.0));
        let none = RecallSet::compute(&[None, None], &[false, false]);
        assert!(none.recall_reachable.iter().all(|r| r.recall.is_none() && r.hits == 0));
        assert!(none.recall.iter().all(|r| r.recall == 0.0));
    }

    #[test]
    fn robustness_by_hand() {
        // 5 m steps: wrong, wrong, right, right, wrong, right, wrong×3 (to the end).
        let correct = [false, false, true, true, false, true, false, false, false];
        let trusted = [true, false, true, false, false, true, false, false, false];
        let d: Vec<f64> = (0..9).map(|i| 100.0 + 5.0 * i as f64).collect();
        // Unseen: queries 0, 1 (before the first correct), 4 and 6..8.
        let seen = [false, false, true, true, false, true, false, false, true];
        let r = Robustness::compute(&correct, &trusted, &Unseen::runs(&seen, &d), &d);
        assert_eq!(r.first_correct_m, Some(10.0));
        // Runs: 0..2 → 10 m (before the first correct: not a recovery), 4 → 5 m (a recovery),
        // 6..9 → 10 m to the last query, never recovered.
        assert_eq!(r.longest_wrong_m, 10.0);
        assert_eq!((r.recoveries, r.mean_recovery_m, r.max_recovery_m), (1, Some(5.0), Some(5.0)));
        assert!(r.ends_wrong);
        assert_eq!((r.correct, r.trusted, r.trusted_correct), (3, 3, 2));
        assert_eq!(r.trusted_precision, Some(2.0 / 3.0));
        assert_eq!(r.trusted_recall, Some(2.0 / 3.0));
        // Only the run that begins before the first correct answer counts at the start.
        assert_eq!(r.unseen_at_start_m, 10.0);
        assert_eq!(Unseen::of(&seen, &Unseen::runs(&seen, &d)), Unseen { queries: 5, longest_m: 10.0 });
        let late_seen = [true, true, false, false, false, true, true, true, true];
        let late = Robustness::compute(&correct, &trusted, &Unseen::runs(&late_seen, &d), &d);
        assert_eq!((late.unseen_at_start_m, late.longest_wrong_m), (0.0, 10.0));

        let all_right = Robustness::compute(&[true; 4], &[false; 4], &[], &[0.0, 5.0, 10.0, 15.0]);
        assert_eq!((all_right.longest_wrong_m, all_right.first_correct_m), (0.0, Some(0.0)));
        assert_eq!((all_right.trusted_precision, all_right.trusted_recall), (None, Some(0.0)));
        assert!(!all_right.ends_wrong);
        // Never right: every unseen run is at the start; one to the drive's end reaches its last query.
        let d3 = [0.0, 5.0, 10.0];
        let never =
            Robustness::compute(&[false; 3], &[true; 3], &Unseen::runs(&[true, false, false], &d3), &d3);
        assert_eq!((never.first_correct_m, never.longest_wrong_m), (None, 10.0));
        assert_eq!((never.trusted_precision, never.trusted_recall), (Some(0.0), None));
        assert_eq!(never.unseen_at_start_m, 5.0);
        assert_eq!(Robustness::compute(&[], &[], &[], &[]), Robustness::default());
        assert_eq!(Unseen::of(&[], &Unseen::runs(&[], &[])), Unseen::default());
    }

    #[test]
    fn time_summary_percentiles() {
        let t = TimeSummary::of(&[5.0, 1.0, 3.0, 2.0, 4.0, f64::NAN]);
        assert_eq!(t.samples, 5);
        assert!((t.median_ms - 3.0).abs() < 1e-12);
        assert!((t.p90_ms - 4.6).abs() < 1e-12);
        assert!((t.mean_ms - 3.0).abs() < 1e-12);
        assert_eq!(TimeSummary::of(&[]), TimeSummary::default());
        assert_eq!(TimeSummary::of(&[7.0]).p90_ms, 7.0);
    }
}
