//! Exact decimal representation of DBC signal values.
//!
//! Every trace value is a whole number of its signal's LSBs, and every LSB of
//! the DBC is a decimal (0.01, 0.5, 0.25, 4, ...). Holding values as integer
//! LSB counts keeps rows small and makes the CSV text exact and reproducible:
//! `count * step` printed with `decimals` digits after the point, no floating
//! point formatting involved.

/// One LSB as `step * 10^-decimals`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fixed {
    /// The LSB in units of `10^-decimals`.
    pub step: i64,
    /// Digits after the decimal point.
    pub decimals: u8,
}

impl Fixed {
    /// An LSB of `step * 10^-decimals`.
    pub const fn new(step: i64, decimals: u8) -> Self {
        Self { step, decimals }
    }

    fn pow10(self) -> f64 {
        10f64.powi(i32::from(self.decimals))
    }

    /// The LSB as a float.
    pub fn lsb(self) -> f64 {
        self.step as f64 / self.pow10()
    }

    /// The LSB count nearest to a physical value (saturating; NaN gives 0).
    /// Exact for values a codec decoded, which are whole LSBs already.
    pub fn counts(self, phys: f64) -> i64 {
        (phys * self.pow10() / self.step as f64).round() as i64
    }

    /// The physical value of an LSB count.
    pub fn phys(self, counts: i64) -> f64 {
        // One division by a power of ten: correctly rounded, unlike `counts * 0.01`.
        (counts as f64 * self.step as f64) / self.pow10()
    }

    /// Appends the decimal text of an LSB count.
    pub fn write(self, counts: i64, out: &mut Vec<u8>) {
        write_scaled(counts.saturating_mul(self.step), self.decimals, out);
    }
}

/// Appends `value * 10^-decimals` as decimal text (`-12.30` for -1230, 2).
pub fn write_scaled(value: i64, decimals: u8, out: &mut Vec<u8>) {
    // 20 digits of u64, the point, and up to 8 leading zeros of the fraction fit.
    let decimals = usize::from(decimals.min(8));
    let mut buf = [0u8; 32];
    let mut pos = buf.len();
    let mut rest = value.unsigned_abs();
    let mut digits = 0usize;
    loop {
        pos -= 1;
        buf[pos] = b'0' + (rest % 10) as u8;
        rest /= 10;
        digits += 1;
        if digits == decimals {
            pos -= 1;
            buf[pos] = b'.';
        }
        if rest == 0 && digits > decimals {
            break;
        }
    }
    if value < 0 {
        out.push(b'-');
    }
    out.extend_from_slice(&buf[pos..]);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(f: Fixed, counts: i64) -> String {
        let mut v = Vec::new();
        f.write(counts, &mut v);
        String::from_utf8_lossy(&v).into_owned()
    }

    #[test]
    fn prints_exact_decimals() {
        let centi = Fixed::new(1, 2);
        assert_eq!(text(centi, 0), "0.00");
        assert_eq!(text(centi, 5), "0.05");
        assert_eq!(text(centi, -5), "-0.05");
        assert_eq!(text(centi, 5012), "50.12");
        assert_eq!(text(centi, -123_456), "-1234.56");
        assert_eq!(text(Fixed::new(5, 1), -3), "-1.5");
        assert_eq!(text(Fixed::new(25, 2), 1601), "400.25");
        assert_eq!(text(Fixed::new(4, 0), -2000), "-8000");
        assert_eq!(text(Fixed::new(1, 3), 9), "0.009");
        assert_eq!(text(Fixed::new(1, 0), 0), "0");
        assert_eq!(text(centi, i64::MIN), "-92233720368547758.08");
        assert_eq!(text(Fixed::new(1, 2), u32::MAX as i64), "42949672.95");
    }

    #[test]
    fn counts_round_trip_decoded_values() {
        let centi = Fixed::new(1, 2);
        for raw in [0i64, 1, 7, 4999, 5000, 5001, 4_294_967_295] {
            let phys = raw as f64 * 0.01; // what a codec computes
            assert_eq!(centi.counts(phys), raw);
        }
        let speed = Fixed::new(4, 0);
        assert_eq!(speed.counts(-8000.0 + 4.0 * 1234.0), -2000 + 1234);
        assert_eq!(centi.phys(5012), 50.12);
        assert_eq!(Fixed::new(5, 1).lsb(), 0.5);
        assert_eq!(centi.counts(f64::NAN), 0);
    }
}
