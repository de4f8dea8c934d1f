//! DBSCAN with `min_samples = 1` (SPEC §5): every point is a core point, so the clusters are the
//! connected components of the graph linking points at distance `≤ eps` (inclusive, as in
//! scikit-learn's radius neighbourhoods). Quadratic in the number of points, which is K (30).

/// Labels each point with its cluster and returns `(labels, number of clusters)`. Clusters are
/// numbered in order of their first member, so the candidate ranking fixes the order.
pub fn dbscan_min1(points: &[[f64; 2]], eps: f64) -> (Vec<u32>, usize) {
    const UNSEEN: u32 = u32::MAX;
    let eps2 = eps * eps;
    let mut label = vec![UNSEEN; points.len()];
    let mut stack = Vec::new();
    let mut next = 0u32;
    for i in 0..points.len() {
        if label[i] != UNSEEN {
            continue;
        }
        label[i] = next;
        stack.push(i);
        while let Some(a) = stack.pop() {
            let pa = points[a];
            for (b, lb) in label.iter_mut().enumerate() {
                if *lb == UNSEEN {
                    let (dx, dy) = (points[b][0] - pa[0], points[b][1] - pa[1]);
                    if dx * dx + dy * dy <= eps2 {
                        *lb = next;
                        stack.push(b);
                    }
                }
            }
        }
        next += 1;
    }
    (label, next as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chains_link_transitively() {
        // 0–1–2 are 25 m apart in a line (0 and 2 are 50 m apart), 3 is far, 4 links to 2 at 30 m.
        let pts = [[0.0, 0.0], [25.0, 0.0], [50.0, 0.0], [500.0, 500.0], [50.0, 30.0]];
        let (l, n) = dbscan_min1(&pts, 30.0);
        assert_eq!(n, 2);
        assert_eq!(l, vec![0, 0, 0, 1, 0]);
    }

    #[test]
    fn singletons_and_order() {
        let pts = [[1000.0, 0.0], [0.0, 0.0], [0.0, 32.0], [0.0, 1.0]];
        let (l, n) = dbscan_min1(&pts, 30.0);
        assert_eq!(n, 3);
        assert_eq!(l, vec![0, 1, 2, 1]);
        assert_eq!(dbscan_min1(&[], 30.0), (vec![], 0));
        assert_eq!(dbscan_min1(&[[5.0, 5.0]], 30.0), (vec![0], 1));
    }

    #[test]
    fn exactly_at_eps_links() {
        // 30 m exactly, on an axis and on a 3-4-5 diagonal (18, 24): both linked; 30.0001 m is not.
        let (l, n) = dbscan_min1(&[[0.0, 0.0], [30.0, 0.0], [48.0, 24.0]], 30.0);
        assert_eq!((l, n), (vec![0, 0, 0], 1));
        let (l, n) = dbscan_min1(&[[0.0, 0.0], [30.0001, 0.0]], 30.0);
        assert_eq!((l, n), (vec![0, 1], 2));
        // Identical points (ties) are one cluster.
        let (l, n) = dbscan_min1(&[[7.0, 7.0], [7.0, 7.0]], 30.0);
        assert_eq!((l, n), (vec![0, 0], 1));
    }
}
