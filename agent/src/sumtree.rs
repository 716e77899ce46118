//! A sum tree over `f64` priorities: O(log n) update and proportional sampling.
//!
//! Every inner node is always exactly `left + right` of its children (each update recomputes
//! its path; nothing is added incrementally), so a tree rebuilt from the same leaves is
//! bit-identical to one built by any sequence of updates. Undo relies on that.

/// A complete binary tree with `leaves` leaves (rounded up to a power of two inside).
#[derive(Clone, Debug, PartialEq)]
pub struct SumTree {
    n: usize,
    base: usize,
    nodes: Vec<f64>,
}

impl SumTree {
    /// A tree of `n` zero leaves.
    pub fn new(n: usize) -> Self {
        let base = n.max(1).next_power_of_two();
        Self {
            n,
            base,
            nodes: vec![0.0; 2 * base],
        }
    }

    /// A tree holding `leaves`.
    pub fn from_leaves(leaves: impl IntoIterator<Item = f64>, n: usize) -> Self {
        let mut t = Self::new(n);
        for (i, p) in leaves.into_iter().enumerate().take(n) {
            t.nodes[t.base + i] = p;
        }
        for i in (1..t.base).rev() {
            t.nodes[i] = t.nodes[2 * i] + t.nodes[2 * i + 1];
        }
        t
    }

    /// Leaves.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether the tree has no leaves.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The sum of all leaves.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// Leaf `i`.
    pub fn get(&self, i: usize) -> f64 {
        self.nodes[self.base + i]
    }

    /// Set leaf `i` to `p` (finite, ≥ 0).
    pub fn set(&mut self, i: usize, p: f64) {
        assert!(i < self.n, "leaf {i} out of {}", self.n);
        debug_assert!(p.is_finite() && p >= 0.0, "priority {p}");
        let mut k = self.base + i;
        self.nodes[k] = p;
        while k > 1 {
            k /= 2;
            self.nodes[k] = self.nodes[2 * k] + self.nodes[2 * k + 1];
        }
    }

    /// The leaf where the running sum of leaves first exceeds `mass` (`0 ≤ mass < total`);
    /// never a zero leaf. `None` if the tree is all zeros.
    pub fn find(&self, mut mass: f64) -> Option<usize> {
        if self.total() <= 0.0 {
            return None;
        }
        let mut k = 1;
        while k < self.base {
            let (l, r) = (self.nodes[2 * k], self.nodes[2 * k + 1]);
            // Rounding may leave `mass` at or above this subtree's sum: never step into an
            // empty subtree.
            if l > 0.0 && (mass < l || r <= 0.0) {
                k *= 2;
            } else {
                mass -= l;
                k = 2 * k + 1;
            }
        }
        Some(k - self.base)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn sampling_frequencies_follow_the_priorities() {
        let prios = [1.0, 0.0, 3.0, 0.5, 5.5, 0.0, 2.0];
        let mut t = SumTree::new(prios.len());
        for (i, p) in prios.iter().enumerate() {
            t.set(i, *p);
        }
        assert_eq!(t.total(), 12.0);
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let draws = 240_000;
        let mut counts = [0usize; 7];
        for _ in 0..draws {
            let m = rng.random::<f64>() * t.total();
            counts[t.find(m).unwrap()] += 1;
        }
        // Chi-square over the non-zero leaves (4 degrees of freedom; 99.9 % quantile 18.5).
        let mut chi2 = 0.0;
        for (i, p) in prios.iter().enumerate() {
            if *p == 0.0 {
                assert_eq!(counts[i], 0, "a zero-priority leaf was drawn");
                continue;
            }
            let e = draws as f64 * p / 12.0;
            chi2 += (counts[i] as f64 - e).powi(2) / e;
        }
        assert!(chi2 < 18.5, "chi2 {chi2}, counts {counts:?}");
    }

    #[test]
    fn rebuilt_tree_equals_updated_tree_bit_for_bit() {
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        let mut t = SumTree::new(37);
        for _ in 0..500 {
            let i = rng.random_range(0..37);
            t.set(i, rng.random::<f64>().powi(3));
        }
        let r = SumTree::from_leaves((0..37).map(|i| t.get(i)), 37);
        assert_eq!(t, r);
    }

    #[test]
    fn find_at_the_edges_never_returns_an_empty_leaf() {
        let mut t = SumTree::new(5);
        t.set(0, 0.1);
        t.set(1, 0.2);
        // mass at (or, through rounding, beyond) the total
        assert_eq!(t.find(t.total()), Some(1));
        assert_eq!(t.find(0.0), Some(0));
        assert_eq!(SumTree::new(4).find(0.0), None);
    }
}
