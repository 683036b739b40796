//! The normalization T_N (paper Sect. 3.5): an axis-aligned scale and translation that maps
//! the detected cloud into the unit cube, spanning [margin, 1 - margin] (0.1..0.9).
//!
//! T_N is computed from the detected points only, never from ground truth (the paper's
//! reference code used the true markers too; that leaks labels and cannot run live).
//!
//! **Scaling choice.** [`Scaling::PerAxis`] (the default, as the paper) stretches each axis
//! independently to [0.1, 0.9]. It spends the whole 160x160 image and the whole depth range
//! on the body whatever its pose, which is what the 40x40 heatmaps need for resolution; the
//! network sees an anisotropically scaled body and the exact inverse undoes it.
//! [`Scaling::Uniform`] uses one scale (that of the largest extent) and centres the other
//! axes, preserving the body's proportions at the cost of resolution on the short axes.
//! The training code must use the same choice as the firmware; the golden vectors record it.

use core::fmt;

use glam::Vec3;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Scaling {
    #[default]
    PerAxis,
    Uniform,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalizationConfig {
    pub scaling: Scaling,
    /// Extents below this are widened to it (a single point, or a flat cloud, would
    /// otherwise divide by ~0).
    pub min_extent_mm: f32,
    /// Normalized coordinates span [margin, 1 - margin] (paper: 0.1).
    pub margin: f32,
}

impl Default for NormalizationConfig {
    fn default() -> Self {
        Self {
            scaling: Scaling::PerAxis,
            min_extent_mm: 100.0,
            margin: 0.1,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NormalizeError {
    /// No points to normalize.
    EmptyCloud,
    /// A point has a NaN or infinite coordinate.
    NonFinitePoint,
    /// `min_extent_mm` must be positive and `margin` in [0, 0.5).
    BadConfig,
}

impl fmt::Display for NormalizeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::EmptyCloud => write!(f, "cannot normalize an empty cloud"),
            Self::NonFinitePoint => write!(f, "cloud has a non-finite point"),
            Self::BadConfig => write!(
                f,
                "normalization needs min_extent_mm > 0 and margin in [0, 0.5)"
            ),
        }
    }
}

/// `normalized = world_mm * scale + offset`, per axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalization {
    pub scale: Vec3,
    pub offset: Vec3,
}

impl Normalization {
    /// T_N of a set of world points (mm).
    pub fn from_points(
        points: impl IntoIterator<Item = Vec3>,
        config: &NormalizationConfig,
    ) -> Result<Self, NormalizeError> {
        if !(config.min_extent_mm.is_finite()
            && config.min_extent_mm > 0.0
            && config.margin.is_finite()
            && (0.0..0.5).contains(&config.margin))
        {
            return Err(NormalizeError::BadConfig);
        }
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        let mut any = false;
        for p in points {
            if !p.is_finite() {
                return Err(NormalizeError::NonFinitePoint);
            }
            lo = lo.min(p);
            hi = hi.max(p);
            any = true;
        }
        if !any {
            return Err(NormalizeError::EmptyCloud);
        }
        let centre = (lo + hi) * 0.5;
        let extent = (hi - lo).max(Vec3::splat(config.min_extent_mm));
        let span = 1.0 - 2.0 * config.margin;
        let scale = match config.scaling {
            Scaling::PerAxis => Vec3::splat(span) / extent,
            Scaling::Uniform => Vec3::splat(span / extent.max_element()),
        };
        // Centre maps to 0.5: with the real extent >= min extent this is lo -> margin.
        let offset = Vec3::splat(0.5) - centre * scale;
        Ok(Self { scale, offset })
    }

    /// World (mm) to normalized.
    #[inline]
    pub fn normalize(&self, world_mm: Vec3) -> Vec3 {
        world_mm * self.scale + self.offset
    }

    /// Normalized to world (mm): the inverse of [`Self::normalize`].
    #[inline]
    pub fn denormalize(&self, normalized: Vec3) -> Vec3 {
        (normalized - self.offset) / self.scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pts() -> [Vec3; 4] {
        [
            Vec3::new(-300.0, 0.0, 100.0),
            Vec3::new(400.0, 1800.0, -200.0),
            Vec3::new(0.0, 900.0, 0.0),
            Vec3::new(50.0, 20.0, 60.0),
        ]
    }

    #[test]
    fn per_axis_spans_margin_on_every_axis() {
        let n = Normalization::from_points(pts(), &NormalizationConfig::default()).unwrap();
        let mut lo = Vec3::splat(9.0);
        let mut hi = Vec3::splat(-9.0);
        for p in pts() {
            let q = n.normalize(p);
            lo = lo.min(q);
            hi = hi.max(q);
        }
        assert!((lo - Vec3::splat(0.1)).abs().max_element() < 1e-6);
        assert!((hi - Vec3::splat(0.9)).abs().max_element() < 1e-6);
    }

    #[test]
    fn uniform_keeps_proportions() {
        let cfg = NormalizationConfig {
            scaling: Scaling::Uniform,
            ..Default::default()
        };
        let n = Normalization::from_points(pts(), &cfg).unwrap();
        assert_eq!(n.scale.x, n.scale.y);
        assert_eq!(n.scale.y, n.scale.z);
        let a = n.normalize(pts()[0]);
        let b = n.normalize(pts()[1]);
        assert!((b.y - a.y - 0.8).abs() < 1e-6); // Y is the largest extent
        assert!((((a.x + b.x) * 0.5) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn inverse_is_exact_to_float_precision() {
        let n = Normalization::from_points(pts(), &NormalizationConfig::default()).unwrap();
        for p in pts() {
            assert!((n.denormalize(n.normalize(p)) - p).length() < 1e-3);
        }
    }

    #[test]
    fn degenerate_and_bad_input() {
        let one =
            Normalization::from_points([Vec3::new(5.0, 5.0, 5.0)], &Default::default()).unwrap();
        assert!((one.normalize(Vec3::new(5.0, 5.0, 5.0)) - Vec3::splat(0.5)).length() < 1e-6);
        assert!(one.scale.is_finite());
        assert_eq!(
            Normalization::from_points([], &Default::default()),
            Err(NormalizeError::EmptyCloud)
        );
        assert_eq!(
            Normalization::from_points([Vec3::new(f32::NAN, 0.0, 0.0)], &Default::default()),
            Err(NormalizeError::NonFinitePoint)
        );
        let bad = NormalizationConfig {
            margin: 0.5,
            ..Default::default()
        };
        assert_eq!(
            Normalization::from_points(pts(), &bad),
            Err(NormalizeError::BadConfig)
        );
    }
}
