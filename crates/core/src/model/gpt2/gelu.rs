//! GELU, tanh approximation (HF `gelu_new`), with an exponential built from float adds,
//! multiplies and bit shifts so that it vectorises: libm's `tanhf`/`expm1f` are per-element
//! calls and were ~9 % of a batched decode step.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape};

/// `sqrt(2 / pi)`.
const SQRT_2_OVER_PI: f32 = 0.797_884_6;
const CUBIC: f32 = 0.044_715;

/// `0.5 x (1 + tanh(u))` with `u = sqrt(2/pi) (x + 0.044715 x^3)`, written as the equal
/// `x / (1 + exp(-2u))`, which needs one exponential and no cancellation.
#[inline(always)]
pub(super) fn gelu_in_place(xs: &mut [f32]) {
    for x in xs.iter_mut() {
        let u = SQRT_2_OVER_PI * (*x + CUBIC * *x * *x * *x);
        *x /= 1.0 + exp(-2.0 * u);
    }
}

/// `e^x` to ~2 ulp over the range where it is a normal f32 (clamped beyond): `2^n * e^r` with
/// `|r| <= ln2 / 2` and a degree-6 Taylor polynomial for `e^r`.
#[inline(always)]
fn exp(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in a part with few mantissa bits (exact when multiplied by n) and the rest.
    const LN_2_HIGH: f32 = 0.693_359_4;
    const LN_2_LOW: f32 = -2.121_944_4e-4;
    const SHIFT: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2_E + SHIFT;
    let n = shifted - SHIFT;
    let n_bits = (shifted.to_bits() as i32).wrapping_sub(SHIFT.to_bits() as i32);
    let r = x - n * LN_2_HIGH - n * LN_2_LOW;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits(((n_bits + 127) << 23) as u32)
}

/// [`gelu_in_place`] as a candle op on f32 CPU tensors (inference only: no backward).
pub(super) struct FastGelu;

impl CustomOp1 for FastGelu {
    fn name(&self) -> &'static str {
        "fast-gelu"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (CpuStorage::F32(data), Some((start, end))) = (storage, layout.contiguous_offsets())
        else {
            candle_core::bail!("fast-gelu needs a contiguous f32 tensor");
        };
        let mut out = data[start..end].to_vec();
        gelu_in_place(&mut out);
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference_gelu(x: f64) -> f64 {
        let u = (2.0 / std::f64::consts::PI).sqrt() * (x + 0.044715 * x.powi(3));
        0.5 * x * (1.0 + u.tanh())
    }

    #[test]
    fn gelu_is_within_a_few_ulp_of_the_exact_formula() {
        let xs: Vec<f32> = (-200_000..=200_000).map(|i| i as f32 * 1e-4).collect();
        let mut ys = xs.clone();
        gelu_in_place(&mut ys);
        for (&x, &y) in xs.iter().zip(&ys) {
            let exact = reference_gelu(x as f64);
            let error = (y as f64 - exact).abs();
            assert!(
                error <= 4e-7 * exact.abs().max(0.1),
                "gelu({x}) = {y}, exact {exact}"
            );
        }
    }

    #[test]
    fn gelu_saturates_without_nans() {
        let mut ys = [-1e30f32, -100.0, 100.0, 1e30, 0.0];
        gelu_in_place(&mut ys);
        assert!(ys[0].abs() < 1e-6 && ys[1].abs() < 1e-30, "{ys:?}");
        assert_eq!(ys[2..], [100.0, 1e30, 0.0]);
    }

    #[test]
    fn exp_is_close_to_libm_over_the_normal_range() {
        for i in -870..=880 {
            let x = i as f32 * 0.1;
            let (got, want) = (exp(x) as f64, (x as f64).exp());
            assert!(
                (got - want).abs() <= 3e-7 * want,
                "exp({x}) = {got}, want {want}"
            );
        }
    }
}
