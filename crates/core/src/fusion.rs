//! Fusion of the per-aperture peaks (thesis eq. 28, 36; DESIGN.md §2 step 4):
//! f(x) = Σ_a W_a μ_a(x) / Σ_a W_a, with the thesis weights W_a = 1/a (a = 1 for the widest
//! aperture). Units: focus steps.

use crate::image::Plane;

/// Per-aperture weights W_a.
#[derive(Clone, Debug, PartialEq)]
pub enum ApertureWeights {
    /// W_a = 1/a, a = 1..M (thesis eq. 36).
    Thesis,
    /// All apertures equal.
    Uniform,
    /// Explicit weights, one per aperture (widest first).
    Custom(Vec<f32>),
}

impl ApertureWeights {
    pub fn weights(&self, n_apertures: usize) -> Vec<f32> {
        match self {
            ApertureWeights::Thesis => (1..=n_apertures).map(|a| 1.0 / a as f32).collect(),
            ApertureWeights::Uniform => vec![1.0; n_apertures],
            ApertureWeights::Custom(w) => {
                assert_eq!(w.len(), n_apertures, "one weight per aperture");
                w.clone()
            }
        }
    }
}

/// Weighted mean of the per-aperture maps.
pub fn fuse(mus: &[Plane], weights: &[f32]) -> Plane {
    assert!(!mus.is_empty() && mus.len() == weights.len());
    let (w, h) = (mus[0].width, mus[0].height);
    let total: f32 = weights.iter().sum();
    let mut out = vec![0f32; w * h];
    for (mu, &wa) in mus.iter().zip(weights) {
        for (o, &m) in out.iter_mut().zip(&mu.data) {
            *o += wa * m;
        }
    }
    out.iter_mut().for_each(|v| *v /= total);
    Plane::from_vec(w, h, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_weights_and_weighted_mean() {
        assert_eq!(
            ApertureWeights::Thesis.weights(3),
            vec![1.0, 0.5, 1.0 / 3.0]
        );
        let mus = vec![Plane::new(2, 1, 3.0), Plane::new(2, 1, 6.0)];
        // (1·3 + 0.5·6) / 1.5 = 4.
        let f = fuse(&mus, &ApertureWeights::Thesis.weights(2));
        assert!(f.data.iter().all(|&v| (v - 4.0).abs() < 1e-6));
    }
}
