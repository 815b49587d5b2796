//! Euclidean clustering: points closer than a tolerance are connected, clusters are
//! the connected components; and the support test that keeps stray returns
//! (smoke, flying pixels) out of them. Neighbours come from the image grid when
//! the cloud is organised (a small pixel window) or from a kd-tree otherwise; both
//! are near-linear.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// Where the neighbours of a point are looked for.
#[derive(Debug, Clone, Copy)]
pub enum Neighbourhood<'a> {
    /// `pixels[i]` is the pixel index (row-major, `width` wide) of point `i`;
    /// neighbours are the points within `radius` pixels.
    Grid {
        width: usize,
        height: usize,
        pixels: &'a [u32],
        radius: usize,
    },
    KdTree,
}

/// Connected components with at least `min_points` points, each a list of point
/// indices in ascending order; clusters are ordered by their first index.
pub fn euclidean_clusters(
    points: &[[f32; 3]],
    neighbourhood: Neighbourhood<'_>,
    tolerance: f64,
    min_points: usize,
) -> Vec<Vec<u32>> {
    let mut sets = DisjointSets::new(points.len());
    let tol2 = (tolerance * tolerance) as f32;
    match neighbourhood {
        Neighbourhood::Grid {
            width,
            height,
            pixels,
            radius,
        } => link_grid(points, pixels, width, height, radius, tol2, &mut sets),
        Neighbourhood::KdTree => link_kdtree(points, tol2, &mut sets),
    }
    sets.components(min_points)
}

/// Whether each point has at least `min_neighbours` other points within
/// `radius`: a surface has neighbours all round, a return scattered by smoke
/// lies alone at its own depth, however dense the smoke.
pub fn supported(
    points: &[[f32; 3]],
    neighbourhood: Neighbourhood<'_>,
    radius: f64,
    min_neighbours: usize,
) -> Vec<bool> {
    let r2 = (radius * radius) as f32;
    let mut count = vec![0_usize; points.len()];
    match neighbourhood {
        Neighbourhood::Grid {
            width,
            height,
            pixels,
            radius: window,
        } => {
            let at_pixel = pixel_index(pixels, width, height);
            let w = window as isize;
            for (i, &px) in pixels.iter().enumerate() {
                let (x, y) = (
                    (px as usize % width) as isize,
                    (px as usize / width) as isize,
                );
                for ny in (y - w).max(0)..=(y + w).min(height as isize - 1) {
                    for nx in (x - w).max(0)..=(x + w).min(width as isize - 1) {
                        let j = at_pixel[ny as usize * width + nx as usize];
                        if j != u32::MAX
                            && j as usize != i
                            && dist2(&points[i], &points[j as usize]) <= r2
                        {
                            count[i] += 1;
                        }
                    }
                }
            }
        }
        Neighbourhood::KdTree => {
            if let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(points) {
                for (i, p) in points.iter().enumerate() {
                    tree.query(p)
                        .within::<SquaredEuclidean<f32>>(r2)
                        .unsorted()
                        .visit(|hit| {
                            if hit.item as usize != i {
                                count[i] += 1;
                            }
                        });
                }
            }
        }
    }
    count.into_iter().map(|n| n >= min_neighbours).collect()
}

/// The point at each pixel of a `width`×`height` grid, `u32::MAX` where none.
fn pixel_index(pixels: &[u32], width: usize, height: usize) -> Vec<u32> {
    let mut at_pixel = vec![u32::MAX; width * height];
    for (i, &px) in pixels.iter().enumerate() {
        at_pixel[px as usize] = i as u32;
    }
    at_pixel
}

fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx * dx + dy * dy + dz * dz
}

fn link_grid(
    points: &[[f32; 3]],
    pixels: &[u32],
    width: usize,
    height: usize,
    radius: usize,
    tol2: f32,
    sets: &mut DisjointSets,
) {
    let at_pixel = pixel_index(pixels, width, height);
    let r = radius as isize;
    // The forward half of the window, so every pair is tested once.
    let offsets: Vec<(isize, isize)> = (0..=r)
        .flat_map(|dy| (-r..=r).map(move |dx| (dx, dy)))
        .filter(|&(dx, dy)| dy > 0 || dx > 0)
        .collect();
    for (i, &px) in pixels.iter().enumerate() {
        let (x, y) = (
            (px as usize % width) as isize,
            (px as usize / width) as isize,
        );
        for &(dx, dy) in &offsets {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || nx >= width as isize || ny >= height as isize {
                continue;
            }
            let j = at_pixel[ny as usize * width + nx as usize];
            if j != u32::MAX && dist2(&points[i], &points[j as usize]) <= tol2 {
                sets.union(i as u32, j);
            }
        }
    }
}

fn link_kdtree(points: &[[f32; 3]], tol2: f32, sets: &mut DisjointSets) {
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(points) else {
        return;
    };
    for (i, p) in points.iter().enumerate() {
        tree.query(p)
            .within::<SquaredEuclidean<f32>>(tol2)
            .unsorted()
            .visit(|hit| {
                if (hit.item as usize) > i {
                    sets.union(i as u32, hit.item);
                }
            });
    }
}

/// Union-find with path halving; the smaller index becomes the root, which keeps
/// the labelling independent of the order unions happen in.
struct DisjointSets {
    parent: Vec<u32>,
}

impl DisjointSets {
    fn new(n: usize) -> Self {
        DisjointSets {
            parent: (0..n as u32).collect(),
        }
    }

    fn find(&mut self, mut i: u32) -> u32 {
        while self.parent[i as usize] != i {
            let grand = self.parent[self.parent[i as usize] as usize];
            self.parent[i as usize] = grand;
            i = grand;
        }
        i
    }

    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            self.parent[hi as usize] = lo;
        }
    }

    fn components(&mut self, min_points: usize) -> Vec<Vec<u32>> {
        let n = self.parent.len();
        let mut slot = vec![u32::MAX; n];
        let mut groups: Vec<Vec<u32>> = Vec::new();
        for i in 0..n as u32 {
            let root = self.find(i) as usize;
            if slot[root] == u32::MAX {
                slot[root] = groups.len() as u32;
                groups.push(Vec::new());
            }
            groups[slot[root] as usize].push(i);
        }
        groups.retain(|g| g.len() >= min_points);
        groups
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two vertical rods 10 cm apart and a stray point, on a 100×40 pixel grid.
    fn two_rods() -> (Vec<[f32; 3]>, Vec<u32>) {
        let width = 100;
        let mut pts = Vec::new();
        let mut pixels = Vec::new();
        for row in 0..40u32 {
            for col in [10u32, 11, 12, 60, 61] {
                let x = if col < 50 { 0.0 } else { 0.1 };
                pts.push([x + col as f32 * 0.001, 0.5, row as f32 * 0.005]);
                pixels.push(row * width + col);
            }
        }
        pts.push([0.5, 0.5, 0.5]);
        pixels.push(90);
        (pts, pixels)
    }

    #[test]
    fn grid_and_kdtree_agree_on_two_rods() {
        let (pts, pixels) = two_rods();
        let grid = Neighbourhood::Grid {
            width: 100,
            height: 40,
            pixels: &pixels,
            radius: 2,
        };
        let a = euclidean_clusters(&pts, grid, 0.02, 10);
        let b = euclidean_clusters(&pts, Neighbourhood::KdTree, 0.02, 10);
        assert_eq!(a.len(), 2);
        assert_eq!(a, b);
        assert_eq!(a[0].len(), 120);
        assert_eq!(a[1].len(), 80);
        assert!(
            a.iter().all(|c| !c.contains(&200)),
            "the stray point is noise"
        );
    }

    #[test]
    fn a_gap_wider_than_the_tolerance_splits_a_rod() {
        let pts: Vec<[f32; 3]> = (0..100)
            .map(|i| {
                [
                    0.0,
                    0.0,
                    i as f32 * 0.005 + if i >= 50 { 0.05 } else { 0.0 },
                ]
            })
            .collect();
        let clusters = euclidean_clusters(&pts, Neighbourhood::KdTree, 0.02, 5);
        assert_eq!(
            clusters.iter().map(Vec::len).collect::<Vec<_>>(),
            vec![50, 50]
        );
    }

    #[test]
    fn grid_neighbours_far_apart_in_depth_stay_apart() {
        // Adjacent pixels, but one point 30 cm behind the other.
        let pts = vec![[0.5, 0.0, 0.5], [0.8, 0.0, 0.5]];
        let pixels = vec![0, 1];
        let grid = Neighbourhood::Grid {
            width: 4,
            height: 1,
            pixels: &pixels,
            radius: 1,
        };
        assert_eq!(euclidean_clusters(&pts, grid, 0.02, 1).len(), 2);
    }
}
