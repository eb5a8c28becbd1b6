//! The linear N-point method of Ansar & Daniilidis (2001), on the body blobs the ground camera
//! sees (four or more).
//!
//! With unit rays pᵢ and unknown depths λᵢ, the known distance dᵢⱼ between blobs i and j
//! gives λᵢ² − 2 λᵢλⱼ (pᵢ·pⱼ) + λⱼ² = dᵢⱼ² ρ (ρ = 1). In the lifted unknowns
//! x̄ = (λᵢλⱼ for i ≤ j, ρ) these N(N−1)/2 equations are linear and homogeneous; their null
//! space has dimension N + 1, x̄ = Σₖ ωₖ vₖ. The products obey λᵢλⱼ·λₖλₗ = λᵢλₖ·λⱼλₗ; written
//! in the lifted ω̄ = (ωₐω_b, a ≤ b) these relinearised constraints are again linear and
//! homogeneous, and their null vector gives ω̄. ω is the dominant eigenvector of the
//! symmetric matrix ω̄ (a rank-one matrix without noise), scaled so that ρ = 1. Then
//! λᵢ = √(λᵢλᵢ), the points are λᵢ pᵢ, and the body is fitted to them.

use dualcam_model::camera::Rig;
use nalgebra::{DMatrix, DVector, Vector3};

use crate::{BODY_NUMBERS, EstimateError, Observations, Pose, body_point, ray, rigid_fit};

/// The right singular vectors of M of the `dim` least singular values, and whether the next
/// singular value stands clear of them (the null space is no larger than `dim`).
fn null_space(m: &DMatrix<f64>, dim: usize) -> (DMatrix<f64>, bool) {
    // pad with zero rows so the SVD yields a full set of right singular vectors
    let cols = m.ncols();
    let mut a = m.clone();
    let rows = a.nrows();
    if rows < cols {
        a = a.insert_rows(rows, cols - rows, 0.0);
    }
    let svd = a.svd(false, true);
    let vt = svd.v_t.expect("asked for Vᵀ");
    let sv = &svd.singular_values;
    let mut idx: Vec<usize> = (0..sv.len()).collect();
    idx.sort_by(|&x, &y| sv[x].total_cmp(&sv[y]));
    let largest = sv.max().max(1e-300);
    let clear = idx.get(dim).is_none_or(|&i| sv[i] > 1e-7 * largest);
    let basis = DMatrix::from_columns(
        &idx[..dim]
            .iter()
            .map(|&i| vt.row(i).transpose())
            .collect::<Vec<_>>(),
    );
    (basis, clear)
}

/// The four-point (linear N-point) estimate.
pub fn estimate(obs: &Observations, rig: &Rig) -> Result<Pose, EstimateError> {
    let mut pts: Vec<(Vector3<f64>, Vector3<f64>)> = Vec::new();
    // the paper number of each point, for the messages
    let mut numbers: Vec<u8> = Vec::new();
    for &n in &BODY_NUMBERS {
        if let Some(o) = obs.ground.iter().find(|o| o.number == n) {
            pts.push((
                body_point(rig, n).expect("a body blob"),
                ray(&rig.ground, o, "ground")?,
            ));
            numbers.push(n);
        }
    }
    let n = pts.len();
    if n < 4 {
        return Err(EstimateError::missing("ground", crate::first_unseen(obs)));
    }
    crate::check_spread(rig, &crate::seen_body(obs))?;
    // index of λᵢλⱼ (i ≤ j) in x̄; ρ is last
    let pair = |i: usize, j: usize| {
        let (i, j) = (i.min(j), i.max(j));
        i * n - i * (i + 1) / 2 + j
    };
    let nt = n * (n + 1) / 2;
    let mut m = DMatrix::zeros(n * (n - 1) / 2, nt + 1);
    let mut row = 0;
    for i in 0..n {
        for j in i + 1..n {
            let d2 = (pts[i].0 - pts[j].0).norm_squared();
            m[(row, pair(i, i))] = 1.0;
            m[(row, pair(j, j))] = 1.0;
            m[(row, pair(i, j))] = -2.0 * pts[i].1.dot(&pts[j].1);
            m[(row, nt)] = -d2;
            row += 1;
        }
    }
    let (v, clear) = null_space(&m, n + 1);
    if !clear {
        return Err(EstimateError::Degenerate(
            "the distance equations leave more than N + 1 freedoms".into(),
        ));
    }
    let k = n + 1;
    // relinearisation: x_a x_b − x_c x_d = 0 for index quadruples of equal products
    let wpair = |a: usize, b: usize| {
        let (a, b) = (a.min(b), a.max(b));
        a * k - a * (a + 1) / 2 + b
    };
    let nw = k * (k + 1) / 2;
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut constraint = |a: usize, b: usize, c: usize, d: usize| {
        let mut r = vec![0.0; nw];
        for p in 0..k {
            for q in 0..k {
                let coef = v[(a, p)] * v[(b, q)] - v[(c, p)] * v[(d, q)];
                r[wpair(p, q)] += coef;
            }
        }
        rows.push(r);
    };
    // every relation of a rank-one matrix: for indices a ≤ b ≤ c ≤ d, the three ways of
    // pairing them give equal products (λaλb·λcλd = λaλc·λbλd = λaλd·λbλc)
    for a in 0..n {
        for b in a..n {
            for c in b..n {
                for d in c..n {
                    let splits = [
                        (pair(a, b), pair(c, d)),
                        (pair(a, c), pair(b, d)),
                        (pair(a, d), pair(b, c)),
                    ];
                    for x in 0..3 {
                        for y in x + 1..3 {
                            let ((p1, p2), (q1, q2)) = (splits[x], splits[y]);
                            let same = (p1.min(p2), p1.max(p2)) == (q1.min(q2), q1.max(q2));
                            if !same {
                                constraint(p1, p2, q1, q2);
                            }
                        }
                    }
                }
            }
        }
    }
    let kmat = DMatrix::from_row_slice(rows.len(), nw, &rows.concat());
    let (basis, clear) = null_space(&kmat, 1);
    if !clear {
        return Err(EstimateError::Degenerate(
            "the relinearised constraints do not fix the solution (three blobs on a line?)".into(),
        ));
    }
    let wbar = basis.column(0).into_owned();
    let mut om = DMatrix::zeros(k, k);
    for p in 0..k {
        for q in 0..k {
            // the unknown at (p, q) is the product ω_p ω_q itself
            om[(p, q)] = wbar[wpair(p, q)];
        }
    }
    let eig = om.symmetric_eigen();
    let (imax, lmax) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .map(|(i, l)| (i, *l))
        .expect("eigenvalues");
    let omega: DVector<f64> = eig.eigenvectors.column(imax) * lmax.abs().sqrt();
    let xbar = &v * omega;
    let rho = xbar[nt];
    if rho.abs() < 1e-12 || !rho.is_finite() {
        return Err(EstimateError::Degenerate(
            "the lifted solution has no scale".into(),
        ));
    }
    let xbar = xbar / rho;
    let (mut body, mut world) = (Vec::new(), Vec::new());
    for (i, (l, p)) in pts.iter().enumerate() {
        let l2 = xbar[pair(i, i)];
        if l2.is_nan() || l2 <= 0.0 {
            let n = numbers[i];
            let name = rig.layout.blob(n).map_or("?", |b| b.name.as_str());
            return Err(EstimateError::Degenerate(format!(
                "blob {n} ({name}): no positive depth"
            )));
        }
        body.push(*l);
        world.push(rig.ground_in_world.apply(&(p * l2.sqrt())));
    }
    let fit = rigid_fit(&body, &world)?;
    Ok(Pose {
        rotation: fit.rotation,
        position: fit.translation,
    })
}
