//! Scalar functions that work with and without `std`.
//!
//! With `std` the platform's libm is used (it is faster); without it, the `libm` crate. Keeping
//! the choice in one place means the rest of the crate never names either.

/// `(sin x, cos x)` in one pass: one range reduction by π/2 (Cody–Waite, π/2 split in three
/// parts), then Taylor polynomials on |r| ≤ π/4, where the series truncated after r¹⁵ (sin) and
/// r¹⁶ (cos) is below half an ulp. About twice as fast as the platform's `sin` and `cos`, which
/// matters because FK spends most of its time here. Arguments beyond ±1e5 rad (never a joint
/// angle), NaN and infinities go to `libm`.
#[inline]
pub(crate) fn sin_cos(x: f64) -> (f64, f64) {
    if x.is_nan() || x.abs() >= 1.0e5 {
        return libm::sincos(x);
    }
    // Round to nearest with the 1.5·2⁵² trick (exact for |v| < 2⁵¹, no std needed).
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let kf = (x * core::f64::consts::FRAC_2_PI + ROUND) - ROUND;
    let r = ((x - kf * PIO2_HI) - kf * PIO2_MID) - kf * PIO2_LO;
    let (s, c) = sin_cos_kernel(r);
    match (kf as i64) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// π/2 = PIO2_HI + PIO2_MID + PIO2_LO; the first two have 33 significant bits, so `k·PIO2_HI`
/// and `k·PIO2_MID` are exact for |k| < 2²⁰.
const PIO2_HI: f64 = 1.570_796_326_734_125_6;
const PIO2_MID: f64 = 6.077_100_506_303_966e-11;
const PIO2_LO: f64 = 2.022_266_248_795_950_6e-21;

#[inline(always)]
fn sin_cos_kernel(r: f64) -> (f64, f64) {
    let z = r * r;
    let sin_poly = -1.0 / 6.0
        + z * (1.0 / 120.0
            + z * (-1.0 / 5040.0
                + z * (1.0 / 362_880.0
                    + z * (-1.0 / 39_916_800.0
                        + z * (1.0 / 6_227_020_800.0 + z * (-1.0 / 1_307_674_368_000.0))))));
    let cos_poly = 1.0 / 24.0
        + z * (-1.0 / 720.0
            + z * (1.0 / 40_320.0
                + z * (-1.0 / 3_628_800.0
                    + z * (1.0 / 479_001_600.0
                        + z * (-1.0 / 87_178_291_200.0 + z * (1.0 / 20_922_789_888_000.0))))));
    let s = r + r * z * sin_poly;
    let c = (1.0 - 0.5 * z) + z * z * cos_poly;
    (s, c)
}

#[cfg(feature = "std")]
#[inline]
pub(crate) fn sqrt(x: f64) -> f64 {
    x.sqrt()
}

#[cfg(not(feature = "std"))]
#[inline]
pub(crate) fn sqrt(x: f64) -> f64 {
    libm::sqrt(x)
}

#[cfg(feature = "std")]
#[inline]
pub(crate) fn ln(x: f64) -> f64 {
    x.ln()
}

#[cfg(not(feature = "std"))]
#[inline]
pub(crate) fn ln(x: f64) -> f64 {
    libm::log(x)
}

#[cfg(feature = "std")]
#[inline]
pub(crate) fn sin(x: f64) -> f64 {
    x.sin()
}

#[cfg(not(feature = "std"))]
#[inline]
pub(crate) fn sin(x: f64) -> f64 {
    libm::sin(x)
}

#[cfg(feature = "std")]
#[inline]
pub(crate) fn cos(x: f64) -> f64 {
    x.cos()
}

#[cfg(not(feature = "std"))]
#[inline]
pub(crate) fn cos(x: f64) -> f64 {
    libm::cos(x)
}

#[cfg(feature = "std")]
#[inline]
pub(crate) fn atan2(y: f64, x: f64) -> f64 {
    y.atan2(x)
}

#[cfg(not(feature = "std"))]
#[inline]
pub(crate) fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}

#[cfg(feature = "std")]
#[inline]
pub(crate) fn acos(x: f64) -> f64 {
    x.acos()
}

#[cfg(not(feature = "std"))]
#[inline]
pub(crate) fn acos(x: f64) -> f64 {
    libm::acos(x)
}

#[cfg(test)]
mod tests {
    use super::sin_cos;

    #[test]
    fn sin_cos_matches_the_platform_to_a_few_ulps() {
        let mut worst: f64 = 0.0;
        let mut x = -40.0;
        while x < 40.0 {
            let (s, c) = sin_cos(x);
            worst = worst.max((s - x.sin()).abs()).max((c - x.cos()).abs());
            x += 0.000_37;
        }
        assert!(worst < 4e-16, "worst error {worst}");
        for x in [0.0, -0.0, 1e-300, core::f64::consts::FRAC_PI_2, 1e5, 1e9] {
            let (s, c) = sin_cos(x);
            assert!(
                (s - x.sin()).abs() < 1e-15 && (c - x.cos()).abs() < 1e-15,
                "{x}"
            );
        }
        assert!(sin_cos(f64::NAN).0.is_nan());
    }
}
