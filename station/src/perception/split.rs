//! Sticks standing side by side nearer each other than the cluster tolerance
//! (or joined by smoke returns between them) come out as one cluster, too wide
//! for the palm. Two lines with empty space between them explain such a
//! cluster; a wide object without that space (a board) stays one.

use nalgebra::Vector3;

use super::fit::{Line, least_squares_line};
use super::moments::to_f64;

/// Rounds of assigning each point to the nearer line and refitting both.
const ROUNDS: usize = 8;

/// How a too-wide cluster may split.
#[derive(Debug, Clone, Copy)]
pub struct SplitRule {
    /// Width of the empty space the two parts must leave between them, m.
    pub gap: f64,
    /// Share of the cluster's points allowed inside that space (smoke returns).
    pub gap_share: f64,
    /// Fewest points a part may have.
    pub min_points: usize,
}

/// One of the two sticks: its points (indices into the cluster's) and line.
#[derive(Debug, Clone)]
pub struct Side {
    pub indices: Vec<usize>,
    pub line: Line,
}

/// The two parts of `points` when they are two sticks side by side across
/// `line` (the whole cluster's line, in the wall plane whose normal is
/// `normal`), or `None` when the cluster is one object.
pub fn side_by_side(
    points: &[[f32; 3]],
    line: &Line,
    normal: &Vector3<f64>,
    rule: &SplitRule,
) -> Option<[Side; 2]> {
    let across = line.direction.cross(normal).try_normalize(1e-9)?;
    let p: Vec<Vector3<f64>> = points.iter().map(to_f64).collect();
    // Left and right of the whole cluster's line first, then nearer line.
    let mut left: Vec<bool> = p
        .iter()
        .map(|q| (q - line.point).dot(&across) < 0.0)
        .collect();
    let mut lines = [fit(points, &left, true)?, fit(points, &left, false)?];
    for _ in 0..ROUNDS {
        let mut changed = false;
        for (q, l) in p.iter().zip(left.iter_mut()) {
            let nearer_left = lines[0].distance2(q) < lines[1].distance2(q);
            changed |= nearer_left != *l;
            *l = nearer_left;
        }
        if !changed {
            break;
        }
        lines = [fit(points, &left, true)?, fit(points, &left, false)?];
    }
    let in_gap = p
        .iter()
        .filter(|q| {
            let (a, b) = (foot(&lines[0], q), foot(&lines[1], q));
            let Some(w) = (b - a).try_normalize(1e-9) else {
                return true;
            };
            let half = (b - a).norm() / 2.0;
            let u = (*q - (a + b) / 2.0).dot(&w);
            half < rule.gap / 2.0 || u.abs() < rule.gap / 2.0
        })
        .count();
    let [a, b] = lines;
    let parts = [
        Side {
            indices: (0..p.len()).filter(|&i| left[i]).collect(),
            line: a,
        },
        Side {
            indices: (0..p.len()).filter(|&i| !left[i]).collect(),
            line: b,
        },
    ];
    let enough = parts.iter().all(|s| s.indices.len() >= rule.min_points);
    (enough && (in_gap as f64) <= rule.gap_share * p.len() as f64).then_some(parts)
}

/// The least-squares line of the points on one side.
fn fit(points: &[[f32; 3]], left: &[bool], side: bool) -> Option<Line> {
    least_squares_line(
        points
            .iter()
            .zip(left)
            .filter(|(_, l)| **l == side)
            .map(|(p, _)| p),
    )
}

fn foot(line: &Line, q: &Vector3<f64>) -> Vector3<f64> {
    line.at(line.param(q))
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: SplitRule = SplitRule {
        gap: 0.01,
        gap_share: 0.02,
        min_points: 50,
    };

    /// The front half of a vertical cylinder of `radius` about (`x`, `y`),
    /// seen from −x, 0.6 m tall.
    fn front_of(x: f64, y: f64, radius: f64, lean: f64) -> Vec<[f32; 3]> {
        let mut out = Vec::new();
        for k in 0..120 {
            let z = k as f64 * 0.005;
            for j in 0..=12 {
                let a = std::f64::consts::PI * (0.5 + j as f64 / 12.0);
                out.push([
                    (x + radius * a.cos()) as f32,
                    (y + lean * z + radius * a.sin()) as f32,
                    z as f32,
                ]);
            }
        }
        out
    }

    fn whole_line(points: &[[f32; 3]]) -> Line {
        fit(points, &vec![true; points.len()], true).expect("a line")
    }

    #[test]
    fn two_sticks_three_centimetres_apart_split_into_both() {
        let mut points = front_of(0.7, 0.0, 0.02, 0.0);
        let n = points.len();
        points.extend(front_of(0.7, 0.07, 0.02, 0.05));
        let line = whole_line(&points);
        let [a, b] = side_by_side(&points, &line, &-Vector3::x(), &RULE)
            .expect("two sticks")
            .map(|s| s.indices);
        let (first, second) = if a.contains(&0) { (a, b) } else { (b, a) };
        assert_eq!(first, (0..n).collect::<Vec<_>>());
        assert_eq!(second, (n..points.len()).collect::<Vec<_>>());
    }

    #[test]
    fn a_board_as_wide_as_two_sticks_stays_one() {
        let mut points = Vec::new();
        for k in 0..120 {
            for j in 0..=40 {
                points.push([0.7, -0.05 + j as f32 * 0.0025, k as f32 * 0.005]);
            }
        }
        let line = whole_line(&points);
        assert!(side_by_side(&points, &line, &-Vector3::x(), &RULE).is_none());
    }
}
