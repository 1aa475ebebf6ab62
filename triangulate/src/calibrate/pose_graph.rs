//! The camera pair graph: connected components, the maximum spanning tree of the best
//! pairs, and absolute poses chained along it.
//!
//! An edge carries the metric relative pose of camera `b` with respect to camera `a`,
//! `x_b = r_b_a · x_a + t_b_a`, and a weight (higher is better, e.g. inlier count).

use nalgebra::{Matrix3, Vector3};

/// A measured relative pose between two cameras.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairEdge {
    /// First camera index.
    pub a: usize,
    /// Second camera index.
    pub b: usize,
    /// Quality, higher is better (the spanning tree maximises the total).
    pub weight: f64,
    /// `R` of `x_b = R x_a + t`.
    pub r_b_a: Matrix3<f64>,
    /// `t` of `x_b = R x_a + t`, metric.
    pub t_b_a: Vector3<f64>,
}

/// The connected components of the graph on `n` cameras (each sorted; isolated cameras
/// are their own component), ordered by their smallest camera.
pub fn connected_components(n: usize, edges: &[PairEdge]) -> Vec<Vec<usize>> {
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    for e in edges.iter().filter(|e| e.a < n && e.b < n) {
        let (ra, rb) = (find(&mut parent, e.a), find(&mut parent, e.b));
        if ra != rb {
            parent[ra.max(rb)] = ra.min(rb);
        }
    }
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut root_of: Vec<Option<usize>> = vec![None; n];
    for i in 0..n {
        let r = find(&mut parent, i);
        match root_of[r] {
            Some(g) => groups[g].push(i),
            None => {
                root_of[r] = Some(groups.len());
                groups.push(vec![i]);
            }
        }
    }
    groups
}

/// The camera with the most edges (ties: the smallest index); 0 for no edges.
pub fn most_connected(n: usize, edges: &[PairEdge]) -> usize {
    let mut degree = vec![0usize; n];
    for e in edges.iter().filter(|e| e.a < n && e.b < n) {
        degree[e.a] += 1;
        degree[e.b] += 1;
    }
    (0..n)
        .max_by(|&i, &j| degree[i].cmp(&degree[j]).then(j.cmp(&i)))
        .unwrap_or(0)
}

/// Maximum spanning tree from `root` (Prim): for every camera the index into `edges` of
/// the edge to its parent (`None` for the root and for unreachable cameras).
pub fn maximum_spanning_tree(n: usize, edges: &[PairEdge], root: usize) -> Vec<Option<usize>> {
    let mut in_tree = vec![false; n];
    let mut parent_edge = vec![None; n];
    if root >= n {
        return parent_edge;
    }
    in_tree[root] = true;
    loop {
        let mut best: Option<(usize, usize)> = None; // (edge index, new camera)
        for (k, e) in edges.iter().enumerate() {
            if e.a >= n || e.b >= n {
                continue;
            }
            let new = match (in_tree[e.a], in_tree[e.b]) {
                (true, false) => e.b,
                (false, true) => e.a,
                _ => continue,
            };
            if best.is_none_or(|(bk, _)| e.weight > edges[bk].weight) {
                best = Some((k, new));
            }
        }
        let Some((k, new)) = best else { break };
        in_tree[new] = true;
        parent_edge[new] = Some(k);
    }
    parent_edge
}

/// Absolute world→camera poses `(R, t)` chained along the maximum spanning tree from
/// `root`, expressed in the frame of camera `gauge` (its pose is the identity). `Err` holds
/// the connected components when the graph does not connect all cameras.
#[allow(clippy::type_complexity)]
pub fn chain_poses(
    n: usize,
    edges: &[PairEdge],
    root: usize,
    gauge: usize,
) -> Result<Vec<(Matrix3<f64>, Vector3<f64>)>, Vec<Vec<usize>>> {
    let components = connected_components(n, edges);
    if components.len() != 1 || root >= n || gauge >= n {
        return Err(components);
    }
    let parent = maximum_spanning_tree(n, edges, root);
    let mut pose: Vec<Option<(Matrix3<f64>, Vector3<f64>)>> = vec![None; n];
    pose[root] = Some((Matrix3::identity(), Vector3::zeros()));
    // Resolve in passes (the tree has at most n levels).
    for _ in 0..n {
        for c in 0..n {
            if pose[c].is_some() {
                continue;
            }
            let Some(k) = parent[c] else { continue };
            let e = &edges[k];
            // x_c = R_cp x_p + t_cp.
            let (p, r_cp, t_cp) = if e.b == c {
                (e.a, e.r_b_a, e.t_b_a)
            } else {
                (e.b, e.r_b_a.transpose(), -(e.r_b_a.transpose() * e.t_b_a))
            };
            if let Some((r_p, t_p)) = pose[p] {
                pose[c] = Some((r_cp * r_p, r_cp * t_p + t_cp));
            }
        }
    }
    let mut out = Vec::with_capacity(n);
    for p in &pose {
        match p {
            Some(p) => out.push(*p),
            None => return Err(components),
        }
    }
    // Re-express in camera `gauge`'s frame: x_w = R_gᵀ (x' − t_g).
    let (r_g, t_g) = out[gauge];
    Ok(out
        .into_iter()
        .map(|(r, t)| (r * r_g.transpose(), t - r * r_g.transpose() * t_g))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn truth(i: usize) -> (Matrix3<f64>, Vector3<f64>) {
        let f = i as f64;
        (
            *Rotation3::from_euler_angles(0.1 * f, -0.2 * f, 0.3).matrix(),
            Vector3::new(f, -0.5 * f, 2.0),
        )
    }

    fn edge(a: usize, b: usize, weight: f64) -> PairEdge {
        let ((ra, ta), (rb, tb)) = (truth(a), truth(b));
        // x_b = R_b R_aᵀ (x_a − t_a) + t_b.
        let r = rb * ra.transpose();
        PairEdge {
            a,
            b,
            weight,
            r_b_a: r,
            t_b_a: tb - r * ta,
        }
    }

    #[test]
    fn chained_poses_match_truth_in_the_gauge_frame() {
        let edges = [
            edge(0, 1, 5.0),
            edge(2, 1, 9.0),
            edge(3, 2, 4.0),
            edge(0, 3, 1.0),
        ];
        assert_eq!(most_connected(4, &edges), 0);
        let tree = maximum_spanning_tree(4, &edges, 1);
        assert_eq!(tree, vec![Some(0), None, Some(1), Some(2)]);
        let poses = chain_poses(4, &edges, 1, 0).unwrap();
        let (r0, t0) = truth(0);
        for (i, (r, t)) in poses.iter().enumerate() {
            let (ri, ti) = truth(i);
            let r_want = ri * r0.transpose();
            assert!((r - r_want).norm() < 1e-12, "camera {i}");
            assert!((t - (ti - r_want * t0)).norm() < 1e-12, "camera {i}");
        }
    }

    #[test]
    fn disconnected_graph_lists_components() {
        let edges = [edge(0, 2, 1.0), edge(3, 4, 1.0)];
        let err = chain_poses(5, &edges, 0, 0).unwrap_err();
        assert_eq!(err, vec![vec![0, 2], vec![1], vec![3, 4]]);
    }
}
