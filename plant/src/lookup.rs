//! Lookup tables as Simulink's `1-D Lookup Table` and `2-D Lookup Table`
//! blocks use them: linear interpolation, ends clamped (no extrapolation).
//!
//! A 1-D table remembers the segment of its previous lookup. The plant looks
//! the same curves up at slowly changing arguments (motor speed, SOC) many
//! times per tick, so the next lookup almost always hits the same or a
//! neighbouring segment: O(1), no allocation, no search.

use std::cell::Cell;

/// Why a table cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    /// Fewer points than the table needs.
    #[error("has {len} point(s), needs at least {min}")]
    TooShort {
        /// Points given.
        len: usize,
        /// Points needed.
        min: usize,
    },
    /// Axis and values differ in length.
    #[error("axis has {axis} points but the values have {values}")]
    LengthMismatch {
        /// Axis length.
        axis: usize,
        /// Values length.
        values: usize,
    },
    /// The axis does not strictly increase at this index.
    #[error("axis must strictly increase, but point {index} ({value}) is not above the one before it")]
    NotIncreasing {
        /// Index of the offending point.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A NaN or infinite entry.
    #[error("entry {index} is not a finite number")]
    NotFinite {
        /// Index of the offending entry.
        index: usize,
    },
}

/// Checks that an axis is finite and strictly increasing, with at least `min` points.
pub fn check_axis(axis: &[f64], min: usize) -> Result<(), TableError> {
    if axis.len() < min {
        return Err(TableError::TooShort { len: axis.len(), min });
    }
    if let Some(index) = axis.iter().position(|v| !v.is_finite()) {
        return Err(TableError::NotFinite { index });
    }
    for (index, pair) in axis.windows(2).enumerate() {
        if let [a, b] = pair {
            if b <= a {
                return Err(TableError::NotIncreasing { index: index + 1, value: *b });
            }
        }
    }
    Ok(())
}

/// Checks that every value is finite.
pub fn check_finite(values: &[f64]) -> Result<(), TableError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(TableError::NotFinite { index }),
        None => Ok(()),
    }
}

/// A 1-D table `y(x)`: linear interpolation, clamped ends.
#[derive(Debug, Clone)]
pub struct Table1 {
    xs: Vec<f64>,
    ys: Vec<f64>,
    /// Segment of the previous lookup: `xs[hint] <= x <= xs[hint + 1]`.
    hint: Cell<usize>,
}

impl PartialEq for Table1 {
    fn eq(&self, other: &Self) -> bool {
        self.xs == other.xs && self.ys == other.ys
    }
}

impl Table1 {
    /// A table over a strictly increasing axis with at least one point.
    pub fn new(xs: Vec<f64>, ys: Vec<f64>) -> Result<Self, TableError> {
        check_axis(&xs, 1)?;
        if xs.len() != ys.len() {
            return Err(TableError::LengthMismatch { axis: xs.len(), values: ys.len() });
        }
        check_finite(&ys)?;
        Ok(Self { xs, ys, hint: Cell::new(0) })
    }

    /// A table with one value everywhere.
    pub fn constant(y: f64) -> Self {
        Self { xs: vec![0.0], ys: vec![y], hint: Cell::new(0) }
    }

    /// The axis.
    pub fn xs(&self) -> &[f64] {
        &self.xs
    }

    /// The values.
    pub fn ys(&self) -> &[f64] {
        &self.ys
    }

    /// The segment holding `x`, starting from the previous one.
    fn segment(&self, x: f64) -> usize {
        let last = self.xs.len().saturating_sub(2);
        let mut i = self.hint.get().min(last);
        let lo = |i: usize| self.xs.get(i).copied().unwrap_or(f64::NEG_INFINITY);
        let hi = |i: usize| self.xs.get(i + 1).copied().unwrap_or(f64::INFINITY);
        if x >= lo(i) && x <= hi(i) {
            return i;
        }
        // One step to a neighbour covers sequential lookups; else bisect.
        if x > hi(i) && i < last && x <= hi(i + 1) {
            i += 1;
        } else if x < lo(i) && i > 0 && x >= lo(i - 1) {
            i -= 1;
        } else {
            // Index of the last axis point <= x, within [0, last].
            i = self.xs.partition_point(|&v| v <= x).saturating_sub(1).min(last);
        }
        self.hint.set(i);
        i
    }

    /// `y(x)`, linear between points, the end values outside the axis. NaN
    /// gives the first value (never propagates into the model).
    pub fn eval(&self, x: f64) -> f64 {
        let (Some(&x0), Some(&xn)) = (self.xs.first(), self.xs.last()) else {
            return 0.0;
        };
        let first = self.ys.first().copied().unwrap_or(0.0);
        if x.is_nan() || x <= x0 {
            return first;
        }
        if x >= xn {
            return self.ys.last().copied().unwrap_or(0.0);
        }
        let i = self.segment(x);
        match (self.xs.get(i), self.xs.get(i + 1), self.ys.get(i), self.ys.get(i + 1)) {
            (Some(&xa), Some(&xb), Some(&ya), Some(&yb)) => ya + (yb - ya) * (x - xa) / (xb - xa),
            _ => first,
        }
    }
}

/// A 2-D table `z(x, y)` over a grid: bilinear interpolation, clamped ends.
/// `zs` holds one row per `x` point, each with one value per `y` point.
/// Like [`Table1`], it remembers the segment of its previous lookup on each
/// axis (the motor's efficiency map is looked up many times per tick at a
/// slowly moving operating point).
#[derive(Debug, Clone)]
pub struct Table2 {
    xs: Vec<f64>,
    ys: Vec<f64>,
    zs: Vec<f64>,
    /// Segments of the previous lookup on the x and the y axis.
    hint: Cell<(usize, usize)>,
}

impl PartialEq for Table2 {
    fn eq(&self, other: &Self) -> bool {
        self.xs == other.xs && self.ys == other.ys && self.zs == other.zs
    }
}

/// Position of `v` on an axis: segment index and fraction within it. The
/// segment is the last `i` with `axis[i] <= v` (clamped to the axis), tried
/// first at `hint` and its upper neighbour, then by bisection; the result
/// does not depend on the hint.
fn locate(axis: &[f64], v: f64, hint: usize) -> (usize, f64) {
    let n = axis.len();
    let (Some(&first), Some(&last)) = (axis.first(), axis.last()) else {
        return (0, 0.0);
    };
    if n < 2 || v.is_nan() || v <= first {
        return (0, 0.0);
    }
    if v >= last {
        return (n - 2, 1.0);
    }
    let within = |i: usize| match (axis.get(i), axis.get(i + 1)) {
        (Some(&a), Some(&b)) => a <= v && v < b,
        _ => false,
    };
    let i = if within(hint) {
        hint
    } else if within(hint + 1) {
        hint + 1
    } else {
        axis.partition_point(|&a| a <= v).saturating_sub(1).min(n - 2)
    };
    match (axis.get(i), axis.get(i + 1)) {
        (Some(&a), Some(&b)) => (i, (v - a) / (b - a)),
        _ => (0, 0.0),
    }
}

impl Table2 {
    /// A grid table; rows must match `xs`, each row must match `ys`.
    pub fn new(xs: Vec<f64>, ys: Vec<f64>, rows: &[Vec<f64>]) -> Result<Self, TableError> {
        check_axis(&xs, 1)?;
        check_axis(&ys, 1)?;
        if rows.len() != xs.len() {
            return Err(TableError::LengthMismatch { axis: xs.len(), values: rows.len() });
        }
        let mut zs = Vec::with_capacity(xs.len() * ys.len());
        for row in rows {
            if row.len() != ys.len() {
                return Err(TableError::LengthMismatch { axis: ys.len(), values: row.len() });
            }
            check_finite(row)?;
            zs.extend_from_slice(row);
        }
        Ok(Self { xs, ys, zs, hint: Cell::new((0, 0)) })
    }

    fn at(&self, i: usize, j: usize) -> f64 {
        self.zs.get(i * self.ys.len() + j).copied().unwrap_or(0.0)
    }

    /// `z(x, y)`.
    pub fn eval(&self, x: f64, y: f64) -> f64 {
        let (hx, hy) = self.hint.get();
        let (i, fx) = locate(&self.xs, x, hx);
        let (j, fy) = locate(&self.ys, y, hy);
        self.hint.set((i, j));
        let i1 = (i + 1).min(self.xs.len().saturating_sub(1));
        let j1 = (j + 1).min(self.ys.len().saturating_sub(1));
        let z0 = self.at(i, j) + (self.at(i, j1) - self.at(i, j)) * fy;
        let z1 = self.at(i1, j) + (self.at(i1, j1) - self.at(i1, j)) * fy;
        z0 + (z1 - z0) * fx
    }

    /// Smallest and largest value of the grid.
    pub fn value_range(&self) -> (f64, f64) {
        self.zs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &z| (lo.min(z), hi.max(z)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_and_clamps() -> Result<(), TableError> {
        let t = Table1::new(vec![0.0, 10.0, 20.0], vec![1.0, 3.0, 2.0])?;
        assert_eq!(t.eval(-5.0), 1.0);
        assert_eq!(t.eval(5.0), 2.0);
        assert_eq!(t.eval(15.0), 2.5);
        assert_eq!(t.eval(25.0), 2.0);
        assert_eq!(t.eval(f64::NAN), 1.0);
        Ok(())
    }

    #[test]
    fn hinted_lookup_agrees_with_fresh_lookup_in_any_order() -> Result<(), TableError> {
        let xs: Vec<f64> = (0..50).map(|i| f64::from(i) * f64::from(i)).collect();
        let ys: Vec<f64> = xs.iter().map(|x| x.sqrt()).collect();
        let t = Table1::new(xs.clone(), ys.clone())?;
        let mut seed = 12345u64;
        for _ in 0..2000 {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let x = (seed >> 11) as f64 / (1u64 << 53) as f64 * 2600.0 - 50.0;
            let fresh = Table1::new(xs.clone(), ys.clone())?;
            assert_eq!(t.eval(x), fresh.eval(x), "x = {x}");
        }
        Ok(())
    }

    #[test]
    fn rejects_bad_axes() {
        assert_eq!(
            Table1::new(vec![0.0, 1.0, 1.0], vec![0.0; 3]),
            Err(TableError::NotIncreasing { index: 2, value: 1.0 })
        );
        assert_eq!(
            Table1::new(vec![0.0, 1.0], vec![0.0; 3]),
            Err(TableError::LengthMismatch { axis: 2, values: 3 })
        );
        assert_eq!(Table1::new(vec![], vec![]), Err(TableError::TooShort { len: 0, min: 1 }));
        assert_eq!(Table1::new(vec![0.0, f64::NAN], vec![0.0; 2]), Err(TableError::NotFinite { index: 1 }));
    }

    #[test]
    fn hinted_2d_lookup_agrees_with_fresh_lookup_in_any_order() -> Result<(), TableError> {
        let xs: Vec<f64> = (0..12).map(|i| f64::from(i) * 1000.0).collect();
        let ys: Vec<f64> = (0..9).map(|j| f64::from(j * j) * 4.0).collect();
        let rows: Vec<Vec<f64>> =
            xs.iter().map(|x| ys.iter().map(|y| 0.8 + 1e-6 * x + 1e-4 * y).collect()).collect();
        let t = Table2::new(xs.clone(), ys.clone(), &rows)?;
        let mut seed = 987_654_321u64;
        for k in 0..5000 {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
            // Slow sweeps (the hint's case), jumps, knots exactly, and outside the grid.
            let (x, y) = match k % 4 {
                0 => (f64::from(k) * 2.5, f64::from(k % 400) * 0.8),
                1 => (u * 13_000.0 - 500.0, u * 340.0 - 10.0),
                2 => (xs[k as usize % 12], ys[k as usize % 9]),
                _ => (u * 11_000.0, 64.0),
            };
            let fresh = Table2::new(xs.clone(), ys.clone(), &rows)?;
            assert_eq!(t.eval(x, y).to_bits(), fresh.eval(x, y).to_bits(), "({x}, {y})");
        }
        Ok(())
    }

    #[test]
    fn bilinear() -> Result<(), TableError> {
        let t = Table2::new(vec![0.0, 1.0], vec![0.0, 2.0], &[vec![0.0, 2.0], vec![1.0, 3.0]])?;
        assert!((t.eval(0.5, 1.0) - 1.5).abs() < 1e-12);
        assert!((t.eval(5.0, -1.0) - 1.0).abs() < 1e-12);
        assert_eq!(t.value_range(), (0.0, 3.0));
        Ok(())
    }
}
