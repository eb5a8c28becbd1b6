//! The spread of a sample of numbers (pixels, degrees, centimetres): nearest-rank quantiles
//! and the mean, for the summaries that report them.

use serde::Serialize;

/// The `q` quantile (0 to 1) of `sorted` (ascending), the nearest rank; 0 when empty.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize]
}

/// The mean of `v`; 0 when empty.
pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Count, mean, median, 95th percentile and maximum of a sample.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Spread {
    pub count: u64,
    pub mean: f64,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

impl Spread {
    /// The spread of `v` (sorted here).
    pub fn of(mut v: Vec<f64>) -> Self {
        v.sort_by(f64::total_cmp);
        Self {
            count: v.len() as u64,
            mean: mean(&v),
            p50: quantile(&v, 0.5),
            p95: quantile(&v, 0.95),
            max: v.last().copied().unwrap_or(0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_of_a_sample_and_of_none() {
        let s = Spread::of((1..=100).rev().map(f64::from).collect());
        assert_eq!(
            (s.count, s.mean, s.p50, s.p95, s.max),
            (100, 50.5, 51.0, 95.0, 100.0)
        );
        assert_eq!(Spread::of(Vec::new()), Spread::default());
        assert_eq!(quantile(&[3.0], 0.99), 3.0);
    }
}
