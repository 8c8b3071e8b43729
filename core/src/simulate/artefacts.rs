//! Image-formation artefacts of the virtual instrument: optical blur, knife striations,
//! camera noise, section shift and a stuck pixel.

/// Normalised 1-D Gaussian kernel of standard deviation `sigma` pixels, sampled at integer
/// offsets out to ⌈3.5σ⌉ (the truncated tails hold < 5·10⁻⁴ of the weight) and scaled to
/// sum exactly to one so that blurring conserves the image's integral. `sigma ≤ 0` gives
/// the identity kernel `[1]`.
///
/// # Example
/// ```
/// let k = mesometry_core::simulate::artefacts::gaussian_kernel(0.6);
/// assert_eq!(k.len(), 7);
/// assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-15);
/// ```
pub fn gaussian_kernel(sigma: f64) -> Vec<f64> {
    if sigma.is_nan() || sigma <= 0.0 || sigma.is_infinite() {
        return vec![1.0];
    }
    let r = (3.5 * sigma).ceil().max(1.0) as i64;
    let mut k: Vec<f64> = (-r..=r).map(|d| (-(d * d) as f64 / (2.0 * sigma * sigma)).exp()).collect();
    let s: f64 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    k
}

/// Separable blur of `img` (`nx × ny`, row-major) restricted to the inclusive box
/// (i0, i1, j0, j1) grown by the kernel radius: pixels outside the grown box are left
/// unchanged and must be zero for the result to equal a full-image blur (the caller blurs
/// the coverage, which is zero away from the part). Zero boundary outside the image.
pub fn blur_in_box(img: &mut [f64], nx: usize, ny: usize, kernel: &[f64], bbox: super::raster::PixelBox) {
    let r = kernel.len() / 2;
    if r == 0 || nx == 0 || ny == 0 {
        return;
    }
    let (i0, i1, j0, j1) = bbox;
    let (gi0, gi1) = (i0.saturating_sub(r), (i1 + r).min(nx - 1));
    let (gj0, gj1) = (j0.saturating_sub(r), (j1 + r).min(ny - 1));
    let w = gi1 - gi0 + 1;
    let h = gj1 - gj0 + 1;
    // Horizontal pass over the rows that hold signal, into a scratch box. Each row's
    // signal is copied into a zero-padded line so the convolution needs no bounds tests.
    let mut tmp = vec![0.0; w * h];
    let mut line = vec![0.0; w + 2 * r];
    for j in j0..=j1 {
        line.iter_mut().for_each(|v| *v = 0.0);
        // line[r + (i − gi0)] = img(i, j) for i in [i0, i1].
        line[r + i0 - gi0..r + i1 + 1 - gi0].copy_from_slice(&img[j * nx + i0..j * nx + i1 + 1]);
        let out = &mut tmp[(j - gj0) * w..(j - gj0 + 1) * w];
        for (t, &kv) in kernel.iter().enumerate() {
            for (o, &v) in out.iter_mut().zip(&line[t..t + w]) {
                *o += kv * v;
            }
        }
    }
    // Vertical pass back into the image: each output row is a weighted sum of rows.
    let mut acc = vec![0.0; w];
    for j in gj0..=gj1 {
        acc.iter_mut().for_each(|v| *v = 0.0);
        for (t, &kv) in kernel.iter().enumerate() {
            let jj = j as isize + t as isize - r as isize;
            if jj < j0 as isize || jj > j1 as isize {
                continue;
            }
            let src = &tmp[(jj as usize - gj0) * w..(jj as usize - gj0 + 1) * w];
            for (a, &v) in acc.iter_mut().zip(src) {
                *a += kv * v;
            }
        }
        img[j * nx + gi0..j * nx + gi0 + w].copy_from_slice(&acc);
    }
}

/// Inverse of the standard normal distribution function (P. J. Acklam's rational
/// approximation, relative error < 1.15·10⁻⁹ on (0, 1)): maps a uniform `p` to a standard
/// normal deviate without transcendental functions in the central 95 %.
///
/// # Example
/// ```
/// use mesometry_core::simulate::artefacts::inverse_normal_cdf;
/// assert!(inverse_normal_cdf(0.5).abs() < 1e-9);
/// assert!((inverse_normal_cdf(0.975) - 1.959963985).abs() < 1e-8);
/// ```
pub fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.38357751867269e+02,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    const B: [f64; 5] =
        [-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02, 6.680131188771972e+01, -1.328068155288572e+01];
    const C: [f64; 6] = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    const D: [f64; 4] = [7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00];
    const P_LOW: f64 = 0.02425;
    if !(p > 0.0 && p < 1.0) {
        return if p <= 0.0 { f64::NEG_INFINITY } else if p >= 1.0 { f64::INFINITY } else { f64::NAN };
    }
    if p < P_LOW {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - P_LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        let q = (-2.0 * (1.0 - p).ln()).sqrt();
        -(((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    }
}

/// Central range of the tabulated inverse normal distribution function.
const TABLE_LOW: f64 = 0.02425;
/// Intervals of the table.
const TABLE_N: usize = 4096;

fn central_table() -> &'static [f64] {
    static TABLE: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let h = (1.0 - 2.0 * TABLE_LOW) / TABLE_N as f64;
        (0..=TABLE_N).map(|m| inverse_normal_cdf(TABLE_LOW + h * m as f64)).collect()
    })
}

/// A standard normal deviate from 32 random bits: the inverse-CDF method on the cell
/// centre p = (u + ½)/2³² (extreme deviates ±6.23). For p in [0.02425, 0.97575] (95 % of
/// draws) Φ⁻¹ is interpolated linearly in a 4097-entry table: the error is at most
/// h²/8·max|Φ⁻¹''| = (2.3·10⁻⁴)²/8 · 600 ≈ 4·10⁻⁶ standard deviations. The tails use
/// [`inverse_normal_cdf`] directly.
#[inline]
pub fn normal_from_bits(u: u32) -> f64 {
    let p = (u as f64 + 0.5) * (1.0 / 4_294_967_296.0);
    if (TABLE_LOW..1.0 - TABLE_LOW).contains(&p) {
        let t = (p - TABLE_LOW) * (TABLE_N as f64 / (1.0 - 2.0 * TABLE_LOW));
        let m = (t as usize).min(TABLE_N - 1);
        let f = t - m as f64;
        let tab = central_table();
        tab[m] + f * (tab[m + 1] - tab[m])
    } else {
        inverse_normal_cdf(p)
    }
}

/// Moves the content of `img` (`nx × ny`) by (dx, dy) whole pixels: the output pixel
/// (i, j) takes input (i − dx, j − dy); pixels whose source is outside the image are
/// filled by `fill(i, j)`.
pub fn shift_image(img: &mut [u8], nx: usize, ny: usize, dx: i64, dy: i64, mut fill: impl FnMut() -> u8) {
    let src = img.to_vec();
    for j in 0..ny {
        for i in 0..nx {
            let (si, sj) = (i as i64 - dx, j as i64 - dy);
            img[i + nx * j] = if si >= 0 && sj >= 0 && (si as usize) < nx && (sj as usize) < ny {
                src[si as usize + nx * sj as usize]
            } else {
                fill()
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_conserves_the_integral_and_matches_a_direct_convolution() {
        let (nx, ny) = (20, 15);
        let mut img = vec![0.0; nx * ny];
        img[7 + nx * 6] = 1.0;
        img[9 + nx * 8] = 0.5;
        let k = gaussian_kernel(0.8);
        let r = k.len() / 2;
        let direct: Vec<f64> = (0..nx * ny)
            .map(|n| {
                let (i, j) = ((n % nx) as isize, (n / nx) as isize);
                let mut s = 0.0;
                for (a, ka) in k.iter().enumerate() {
                    for (b, kb) in k.iter().enumerate() {
                        let (ii, jj) = (i + a as isize - r as isize, j + b as isize - r as isize);
                        if ii >= 0 && jj >= 0 && (ii as usize) < nx && (jj as usize) < ny {
                            s += ka * kb * img[ii as usize + nx * jj as usize];
                        }
                    }
                }
                s
            })
            .collect();
        blur_in_box(&mut img, nx, ny, &k, (7, 9, 6, 8));
        for (a, b) in img.iter().zip(&direct) {
            assert!((a - b).abs() < 1e-15);
        }
        assert!((img.iter().sum::<f64>() - 1.5).abs() < 1e-14);
    }

    #[test]
    fn tabulated_deviates_match_the_rational_approximation() {
        // Bound from the docs: ≤ 4e-6 σ from linear interpolation (plus Acklam's 1e-9).
        let mut worst: f64 = 0.0;
        for u in (0..u32::MAX).step_by(65_537) {
            let p = (u as f64 + 0.5) / 4_294_967_296.0;
            worst = worst.max((normal_from_bits(u) - inverse_normal_cdf(p)).abs());
        }
        assert!(worst < 4.5e-6, "{worst}");
    }

    #[test]
    fn inverse_normal_matches_known_quantiles() {
        // Φ⁻¹ at 0.001, 0.1, 0.9 (tables), within the approximation's 1.15e-9 relative error.
        for (p, z) in [(0.001, -3.090232306167814), (0.1, -1.2815515655446004), (0.9, 1.2815515655446004)] {
            assert!((inverse_normal_cdf(p) - z).abs() < 2e-9 * z.abs());
        }
    }
}
