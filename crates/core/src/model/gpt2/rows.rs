//! The element-wise parts of a cached forward call on plain row-major rows: reading a tensor's
//! values without a copy, layer norm, residual adds. As candle ops each of these allocated a
//! tensor and went through candle's dispatch, which on a small model cost as much as the
//! arithmetic.

use candle_core::{CpuStorage, DType, Storage, Tensor};
use candle_nn::LayerNorm;

/// Calls `f` with the values of `x` in row-major order, without a copy when `x` is a contiguous
/// f32 CPU tensor.
pub(super) fn with_f32_contents<R>(
    x: &Tensor,
    f: impl FnOnce(&[f32]) -> R,
) -> candle_core::Result<R> {
    let x = x.to_dtype(DType::F32)?.contiguous()?;
    let (storage, layout) = x.storage_and_layout();
    if let (Storage::Cpu(CpuStorage::F32(data)), Some((start, end))) =
        (&*storage, layout.contiguous_offsets())
    {
        return Ok(f(&data[start..end]));
    }
    drop(storage);
    Ok(f(&x.flatten_all()?.to_vec1::<f32>()?))
}

/// `ln` applied to every row of `xs`, into a new buffer. The weights are read from the layer's
/// tensors at each call, so a model whose variables are updated in place stays current.
pub(super) fn layer_norm(ln: &LayerNorm, xs: &[f32]) -> candle_core::Result<Vec<f32>> {
    let eps = ln.eps() as f32;
    with_f32_contents(ln.weight(), |weight| match ln.bias() {
        Some(bias) => with_f32_contents(bias, |bias| normalise_rows(xs, weight, Some(bias), eps)),
        None => Ok(normalise_rows(xs, weight, None, eps)),
    })?
}

fn normalise_rows(xs: &[f32], weight: &[f32], bias: Option<&[f32]>, eps: f32) -> Vec<f32> {
    let width = weight.len();
    let mut out = vec![0f32; xs.len()];
    for (x, y) in xs.chunks_exact(width).zip(out.chunks_exact_mut(width)) {
        normalise_row(x, weight, bias, eps, y);
    }
    out
}

/// One row of layer norm: `(x - mean) / sqrt(var + eps) * weight + bias`, as candle's fused
/// kernel computes it (population variance).
fn normalise_row(x: &[f32], weight: &[f32], bias: Option<&[f32]>, eps: f32, out: &mut [f32]) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let inverse = 1.0 / (var + eps).sqrt();
    for ((y, &v), &w) in out.iter_mut().zip(x).zip(weight) {
        *y = (v - mean) * inverse * w;
    }
    if let Some(bias) = bias {
        for (y, &b) in out.iter_mut().zip(bias) {
            *y += b;
        }
    }
}

/// `xs += ys`, element by element.
pub(super) fn add_into(xs: &mut [f32], ys: &[f32]) {
    assert_eq!(xs.len(), ys.len());
    for (x, y) in xs.iter_mut().zip(ys) {
        *x += y;
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Module, Tensor};
    use candle_nn::LayerNorm;

    #[test]
    fn layer_norm_equals_candles() {
        let dev = Device::Cpu;
        let xs: Vec<f32> = (0..3 * 40).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
        let weight: Vec<f32> = (0..40).map(|i| 1.0 + (i as f32 * 0.11).cos()).collect();
        let bias: Vec<f32> = (0..40).map(|i| (i as f32 * 0.23).sin()).collect();
        let ln = LayerNorm::new(
            Tensor::new(weight, &dev).unwrap(),
            Tensor::new(bias, &dev).unwrap(),
            1e-5,
        );
        let expected = ln
            .forward(&Tensor::from_slice(&xs, (3, 40), &dev).unwrap())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let got = super::layer_norm(&ln, &xs).unwrap();
        for (a, b) in got.iter().zip(&expected) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }
}
