//! Minimum-cost assignment with gating: the Hungarian method (`pathfinding`'s Kuhn–Munkres)
//! on integer costs, pairs past the gate never matched.

use pathfinding::kuhn_munkres::kuhn_munkres_min;
use pathfinding::matrix::Matrix;

/// Costs are scaled to integers (Kuhn–Munkres on floats can loop on rounding).
const SCALE: f64 = 1e6;
/// The cost of a pair past the gate (and of padding): never chosen over a real pair.
const FORBIDDEN: i64 = 1 << 40;

/// The pairs `(row, column)` of least total cost among `costs[row][column]`; `None` marks a
/// pair that may not be matched. Costs are in [0, 1].
pub fn assign(costs: &[Vec<Option<f64>>]) -> Vec<(usize, usize)> {
    let rows = costs.len();
    let cols = costs.first().map_or(0, Vec::len);
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    let n = rows.max(cols);
    let mut m = Matrix::new(n, n, FORBIDDEN);
    for (r, row) in costs.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            if let Some(v) = v.filter(|v| v.is_finite()) {
                m[(r, c)] = (v.clamp(0.0, 1.0) * SCALE) as i64;
            }
        }
    }
    let (_, cols_of) = kuhn_munkres_min(&m);
    cols_of
        .into_iter()
        .enumerate()
        .filter(|&(r, c)| r < rows && c < cols && m[(r, c)] < FORBIDDEN)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn least_total_cost_and_gated_pairs_stay_apart() {
        // Greedy would pair (0, 0) at 0.1 and leave row 1 with 0.9; the optimum is 0.2 + 0.3.
        let c = vec![vec![Some(0.1), Some(0.2)], vec![Some(0.3), Some(0.9)]];
        assert_eq!(assign(&c), [(0, 1), (1, 0)]);
        let gated = vec![
            vec![None, Some(0.5)],
            vec![None, None],
            vec![Some(0.4), None],
        ];
        assert_eq!(assign(&gated), [(0, 1), (2, 0)]);
        assert!(assign(&[]).is_empty());
        assert!(assign(&[vec![None]]).is_empty());
    }
}
