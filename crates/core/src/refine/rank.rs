//! Ranking helpers shared by the refiners: one total order, a bounded top-N collector, the rival
//! search of the trust rule, and the conversion to the public [`RankedSubmap`].

use std::cmp::Ordering;

use super::RankedSubmap;

/// A submap with its refinement score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Scored {
    pub id: u32,
    pub centre: [f64; 2],
    pub score: f64,
    /// Similarity when the submap is among the current query's candidates.
    pub sim: Option<f32>,
}

/// The ranking order: score descending, then similarity descending (non-candidates last), then id
/// ascending so that the order is total and replicas agree.
#[inline]
pub(crate) fn rank_cmp(a: &Scored, b: &Scored) -> Ordering {
    let sim = |s: &Scored| s.sim.map_or(f64::NEG_INFINITY, f64::from);
    b.score.total_cmp(&a.score).then_with(|| sim(b).total_cmp(&sim(a))).then_with(|| a.id.cmp(&b.id))
}

/// Keeps the best `n` items under [`rank_cmp`] in O(items) for small `n`.
pub(crate) struct TopN {
    n: usize,
    items: Vec<Scored>,
}

impl TopN {
    pub(crate) fn new(n: usize) -> Self {
        Self { n, items: Vec::with_capacity(n + 1) }
    }

    /// True when an item of this score cannot enter (a cheap test before building the item).
    #[inline]
    pub(crate) fn rejects(&self, score: f64) -> bool {
        self.items.len() == self.n && self.items.last().is_some_and(|l| score < l.score)
    }

    #[inline]
    pub(crate) fn push(&mut self, s: Scored) {
        if self.items.len() == self.n {
            match self.items.last() {
                Some(last) if rank_cmp(&s, last) == Ordering::Less => {}
                _ => return,
            }
        }
        let at = self.items.partition_point(|x| rank_cmp(x, &s) == Ordering::Less);
        self.items.insert(at, s);
        self.items.truncate(self.n);
    }

    pub(crate) fn into_vec(self) -> Vec<Scored> {
        self.items
    }
}

/// Best score among items whose centre is farther than `dist` from `top` (0 when there is none).
/// Two places more than `2r` apart cannot both be within `r` of the truth, so such a rival is a
/// genuinely different hypothesis about where the vehicle is.
pub(crate) fn rival(items: impl IntoIterator<Item = Scored>, top: [f64; 2], dist: f64) -> f64 {
    let d2 = dist * dist;
    items
        .into_iter()
        .filter(|s| (s.centre[0] - top[0]).powi(2) + (s.centre[1] - top[1]).powi(2) > d2)
        .fold(0.0, |m, s| m.max(s.score))
}

/// Public entries; `share = score / total` when `total > 0` (and `with_share`).
pub(crate) fn to_ranked(top: &[Scored], total: f64, with_share: bool) -> Vec<RankedSubmap> {
    top.iter()
        .map(|s| RankedSubmap {
            submap: s.id,
            centre: s.centre,
            score: s.score,
            share: with_share.then(|| if total > 0.0 { s.score / total } else { 0.0 }),
            similarity: s.sim,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(id: u32, score: f64, sim: Option<f32>) -> Scored {
        Scored { id, centre: [id as f64 * 100.0, 0.0], score, sim }
    }

    #[test]
    fn order_is_score_then_similarity_then_id() {
        let mut t = TopN::new(4);
        for x in [
            s(5, 1.0, None),
            s(4, 2.0, None),
            s(3, 1.0, Some(0.2)),
            s(2, 1.0, Some(0.9)),
            s(1, 1.0, None),
            s(0, 0.5, Some(1.0)),
        ] {
            t.push(x);
        }
        let ids: Vec<u32> = t.into_vec().iter().map(|x| x.id).collect();
        assert_eq!(ids, vec![4, 2, 3, 1]);
    }

    #[test]
    fn rival_skips_the_neighbourhood() {
        let items = [s(0, 3.0, None), s(1, 2.0, None), s(2, 1.0, None)];
        assert_eq!(rival(items.iter().copied(), [0.0, 0.0], 60.0), 2.0);
        assert_eq!(rival(items.iter().copied(), [0.0, 0.0], 100.0), 1.0);
        assert_eq!(rival(items.iter().copied(), [0.0, 0.0], 1000.0), 0.0);
    }
}
