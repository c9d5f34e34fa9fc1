//! Per-feature normalisation statistics of a model bundle.

use candle_core::{DType, Tensor};

use super::{ensure_finite, Result, VqVaeError};

/// Per-feature normalisation statistics: `x_norm = (x - mean) / std`. Each model bundle
/// carries its own (T2M-GPT's HumanML3D std is not the dataset's).
#[derive(Debug, Clone)]
pub struct Normalizer {
    mean: Tensor,
    std: Tensor,
}

impl Normalizer {
    /// `mean` and `std` are `[input_dim]`; `std` must be finite and strictly positive.
    pub fn new(mean: Tensor, std: Tensor, input_dim: usize) -> Result<Self> {
        for stat in [&mean, &std] {
            match stat.dims() {
                &[d] if d == input_dim => {}
                &[d] => {
                    return Err(VqVaeError::WrongWidth {
                        expected: input_dim,
                        got: d,
                    })
                }
                dims => {
                    return Err(VqVaeError::WrongShape {
                        expected: "[input_dim]",
                        got: dims.to_vec(),
                    })
                }
            }
        }
        ensure_finite(&mean, "normaliser mean")?;
        ensure_finite(&std, "normaliser std")?;
        let min_std = std.min(0)?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        if min_std <= 0.0 {
            return Err(VqVaeError::NonPositiveStd);
        }
        Ok(Self { mean, std })
    }

    pub fn width(&self) -> usize {
        self.mean.elem_count()
    }

    /// `[..., input_dim]` raw features -> normalised features.
    pub fn normalize(&self, x: &Tensor) -> Result<Tensor> {
        let (mean, std) = self.stats_for(x)?;
        Ok(x.broadcast_sub(&mean)?.broadcast_div(&std)?)
    }

    /// `[..., input_dim]` normalised features -> raw features.
    pub fn denormalize(&self, x: &Tensor) -> Result<Tensor> {
        let (mean, std) = self.stats_for(x)?;
        Ok(x.broadcast_mul(&std)?.broadcast_add(&mean)?)
    }

    fn stats_for(&self, x: &Tensor) -> Result<(Tensor, Tensor)> {
        let got = x.dims().last().copied().unwrap_or(0);
        if got != self.width() {
            return Err(VqVaeError::WrongWidth {
                expected: self.width(),
                got,
            });
        }
        let cast = |t: &Tensor| t.to_device(x.device())?.to_dtype(x.dtype());
        Ok((cast(&self.mean)?, cast(&self.std)?))
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Device;

    use super::*;
    use crate::model::vqvae::testing::max_abs_diff;

    #[test]
    fn normalizer_round_trips_and_validates() -> Result<()> {
        let dev = Device::Cpu;
        let mean = Tensor::new(&[1f32, -2., 0.5], &dev)?;
        let std = Tensor::new(&[2f32, 0.5, 1.], &dev)?;
        let norm = Normalizer::new(mean.clone(), std.clone(), 3)?;
        let x = Tensor::new(&[[[3f32, -1., 0.5]]], &dev)?;
        let z = norm.normalize(&x)?;
        assert_eq!(z.flatten_all()?.to_vec1::<f32>()?, vec![1., 2., 0.]);
        assert!(max_abs_diff(&norm.denormalize(&z)?, &x)? < 1e-6);

        let zero_std = Tensor::new(&[2f32, 0., 1.], &dev)?;
        let nan_std = Tensor::new(&[2f32, f32::NAN, 1.], &dev)?;
        assert!(matches!(
            Normalizer::new(mean.clone(), zero_std, 3),
            Err(VqVaeError::NonPositiveStd)
        ));
        assert!(matches!(
            Normalizer::new(mean.clone(), nan_std, 3),
            Err(VqVaeError::NonFinite(_))
        ));
        assert!(matches!(
            Normalizer::new(mean, std, 263),
            Err(VqVaeError::WrongWidth {
                expected: 263,
                got: 3
            })
        ));
        let wide = Tensor::zeros((2, 4), DType::F32, &dev)?;
        assert!(matches!(
            norm.normalize(&wide),
            Err(VqVaeError::WrongWidth { .. })
        ));
        Ok(())
    }
}
