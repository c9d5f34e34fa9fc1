//! The numeric kernels of the trainer on flat row-major f32 buffers: matrix products through
//! `gemm`, and the fused element-wise layers (layer norm, GELU, softmax cross-entropy) with
//! their backward passes. Row-parallel work runs on the current rayon pool in fixed chunks,
//! and partial sums are added in chunk order, so a step's result does not depend on thread
//! scheduling (a resumed run repeats an uninterrupted one exactly).

use rayon::prelude::*;

/// Rows per parallel task of the row-wise kernels: large enough to amortise the task, small
/// enough to balance two to a few threads.
pub const ROW_CHUNK: usize = 32;

/// A matrix inside some buffer: element `(i, j)` is at `offset + i * row_stride + j * col_stride`.
#[derive(Debug, Clone, Copy)]
pub struct View {
    pub offset: usize,
    pub rows: usize,
    pub cols: usize,
    pub row_stride: usize,
    pub col_stride: usize,
}

impl View {
    /// A dense row-major matrix at the start of its buffer.
    pub fn dense(rows: usize, cols: usize) -> Self {
        Self::rows_at(0, rows, cols, cols)
    }

    /// `rows x cols` starting at `offset`, rows `row_stride` apart (a column block of a wider
    /// matrix, such as one head of the fused query/key/value rows).
    pub fn rows_at(offset: usize, rows: usize, cols: usize, row_stride: usize) -> Self {
        Self {
            offset,
            rows,
            cols,
            row_stride,
            col_stride: 1,
        }
    }

    pub fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            ..self
        }
    }

    /// One past the last element the view touches (0 for an empty view).
    fn end(&self) -> usize {
        if self.rows == 0 || self.cols == 0 {
            return 0;
        }
        self.offset + (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride + 1
    }
}

/// `dst (+)= a @ b` on `threads` threads (`accumulate` adds to what `dst` holds).
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    dst: &mut [f32],
    d: View,
    a: &[f32],
    av: View,
    b: &[f32],
    bv: View,
    accumulate: bool,
    threads: usize,
) {
    assert!(d.end() <= dst.len() && av.end() <= a.len() && bv.end() <= b.len());
    // SAFETY: the views lie inside their buffers (checked above) and `dst` is borrowed
    // mutably, so it overlaps neither input.
    unsafe {
        matmul_raw(
            dst.as_mut_ptr(),
            d,
            a.as_ptr(),
            av,
            b.as_ptr(),
            bv,
            accumulate,
            threads,
        )
    }
}

/// [`matmul`] on raw pointers, for tasks that write disjoint blocks of one buffer in parallel.
///
/// # Safety
/// Every view must lie inside its allocation, `dst`'s elements must not overlap the inputs,
/// and no other thread may touch them during the call.
#[allow(clippy::too_many_arguments)]
pub unsafe fn matmul_raw(
    dst: *mut f32,
    d: View,
    a: *const f32,
    av: View,
    b: *const f32,
    bv: View,
    accumulate: bool,
    threads: usize,
) {
    assert!(d.rows == av.rows && av.cols == bv.rows && bv.cols == d.cols);
    if d.rows == 0 || d.cols == 0 {
        return;
    }
    if av.cols == 0 {
        if !accumulate {
            for i in 0..d.rows {
                for j in 0..d.cols {
                    *dst.add(d.offset + i * d.row_stride + j * d.col_stride) = 0.0;
                }
            }
        }
        return;
    }
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    gemm::gemm(
        d.rows,
        d.cols,
        av.cols,
        dst.add(d.offset),
        d.col_stride as isize,
        d.row_stride as isize,
        accumulate,
        a.add(av.offset),
        av.col_stride as isize,
        av.row_stride as isize,
        b.add(bv.offset),
        bv.col_stride as isize,
        bv.row_stride as isize,
        1.0,
        1.0,
        false,
        false,
        false,
        parallelism,
    );
}

/// Sets every row of `y` to `bias`, so that a dense layer's product then accumulates onto it.
pub fn broadcast_rows(y: &mut [f32], bias: &[f32]) {
    y.par_chunks_mut(bias.len() * ROW_CHUNK).for_each(|chunk| {
        for row in chunk.chunks_exact_mut(bias.len()) {
            row.copy_from_slice(bias);
        }
    });
}

/// `acc += column sums of x` (`x` is rows of `acc.len()`): a bias gradient.
pub fn add_column_sums(acc: &mut [f32], x: &[f32]) {
    let width = acc.len();
    let partials: Vec<Vec<f32>> = x
        .par_chunks(width * ROW_CHUNK * 4)
        .map(|chunk| {
            let mut sum = vec![0f32; width];
            for row in chunk.chunks_exact(width) {
                for (s, v) in sum.iter_mut().zip(row) {
                    *s += v;
                }
            }
            sum
        })
        .collect();
    for partial in partials {
        for (a, p) in acc.iter_mut().zip(partial) {
            *a += p;
        }
    }
}

/// `e^x` to about 2 ulp for `x` in [-87, 88] (below, a tiny positive number): a polynomial on
/// the reduced argument (Cephes' expf coefficients) written with plain arithmetic so that
/// loops over it vectorise, which `f32::exp` (a libm call) does not.
#[inline(always)]
fn fast_exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two so that `x - n ln 2` stays exact.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding 1.5 * 2^23 rounds to an integer, which then sits in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_2e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 0.166_666_65;
    let p = p * r + 0.5;
    let poly = p * r * r + r + 1.0;
    let exponent = (shifted.to_bits() as i32).wrapping_sub(0x4B40_0000);
    poly * f32::from_bits(((exponent + 127) << 23) as u32)
}

/// `tanh(x) = 1 - 2 / (e^(2x) + 1)`, through [`fast_exp`].
#[inline(always)]
fn fast_tanh(x: f32) -> f32 {
    1.0 - 2.0 / (fast_exp(2.0 * x) + 1.0)
}

const GELU_C: f32 = 0.797_884_6; // sqrt(2 / pi)
const GELU_A: f32 = 0.044_715;

/// `y = gelu_new(x)` (the tanh approximation of GELU).
pub fn gelu_forward(x: &[f32], y: &mut [f32]) {
    let chunk = 4096;
    y.par_chunks_mut(chunk)
        .zip(x.par_chunks(chunk))
        .for_each(|(y, x)| simd::gelu_forward(x, y));
}

/// `dx = dy * gelu_new'(x)`, in place in `d`.
pub fn gelu_backward(x: &[f32], d: &mut [f32]) {
    let chunk = 4096;
    d.par_chunks_mut(chunk)
        .zip(x.par_chunks(chunk))
        .for_each(|(d, x)| simd::gelu_backward(x, d));
}

#[inline(always)]
fn gelu_forward_body(x: &[f32], y: &mut [f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        let t = fast_tanh(GELU_C * (x + GELU_A * x * x * x));
        *y = 0.5 * x * (1.0 + t);
    }
}

#[inline(always)]
fn gelu_backward_body(x: &[f32], d: &mut [f32]) {
    for (d, &x) in d.iter_mut().zip(x) {
        let t = fast_tanh(GELU_C * (x + GELU_A * x * x * x));
        let inner = GELU_C * (1.0 + 3.0 * GELU_A * x * x);
        *d *= 0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * inner;
    }
}

/// Layer norm of every row of `x` (`width` columns) into `y`, keeping each row's mean and
/// reciprocal standard deviation for the backward pass.
pub fn layer_norm_forward(
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    eps: f32,
    y: &mut [f32],
    stats: &mut [[f32; 2]],
) {
    let width = weight.len();
    y.par_chunks_mut(width * ROW_CHUNK)
        .zip(x.par_chunks(width * ROW_CHUNK))
        .zip(stats.par_chunks_mut(ROW_CHUNK))
        .for_each(|((y, x), stats)| {
            for ((y, x), stat) in y
                .chunks_exact_mut(width)
                .zip(x.chunks_exact(width))
                .zip(stats.iter_mut())
            {
                simd::layer_norm_row(x, weight, bias, eps, y, stat);
            }
        });
}

#[inline(always)]
fn layer_norm_row_body(
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    eps: f32,
    y: &mut [f32],
    stat: &mut [f32; 2],
) {
    let n = x.len() as f32;
    let mean = sum(x) / n;
    let mut var = 0.0;
    for &v in x {
        var += (v - mean) * (v - mean);
    }
    let rstd = 1.0 / (var / n + eps).sqrt();
    for (((y, &x), &w), &b) in y.iter_mut().zip(x).zip(weight).zip(bias) {
        *y = (x - mean) * rstd * w + b;
    }
    *stat = [mean, rstd];
}

/// The backward pass of [`layer_norm_forward`]: adds the input gradient of each row to `dx`
/// and the weight and bias gradients to `dweight` and `dbias`.
pub fn layer_norm_backward(
    x: &[f32],
    stats: &[[f32; 2]],
    weight: &[f32],
    dy: &[f32],
    dx: &mut [f32],
    dweight: &mut [f32],
    dbias: &mut [f32],
) {
    let width = weight.len();
    let partials: Vec<Vec<f32>> = dx
        .par_chunks_mut(width * ROW_CHUNK)
        .zip(x.par_chunks(width * ROW_CHUNK))
        .zip(dy.par_chunks(width * ROW_CHUNK))
        .zip(stats.par_chunks(ROW_CHUNK))
        .map(|(((dx, x), dy), stats)| {
            // Weight gradients in the first half, bias gradients in the second.
            let mut partial = vec![0f32; 2 * width];
            for (((dx, x), dy), stat) in dx
                .chunks_exact_mut(width)
                .zip(x.chunks_exact(width))
                .zip(dy.chunks_exact(width))
                .zip(stats)
            {
                simd::layer_norm_row_backward(x, *stat, weight, dy, dx, &mut partial);
            }
            partial
        })
        .collect();
    for partial in partials {
        let (pw, pb) = partial.split_at(width);
        for (a, p) in dweight.iter_mut().zip(pw) {
            *a += p;
        }
        for (a, p) in dbias.iter_mut().zip(pb) {
            *a += p;
        }
    }
}

#[inline(always)]
fn layer_norm_row_backward_body(
    x: &[f32],
    [mean, rstd]: [f32; 2],
    weight: &[f32],
    dy: &[f32],
    dx: &mut [f32],
    partial: &mut [f32],
) {
    let width = x.len();
    let (pw, pb) = partial.split_at_mut(width);
    // dx = rstd * (g - mean(g) - xhat * mean(g * xhat)) with g = dy * weight.
    let (mut g_sum, mut gx_sum) = (0f32, 0f32);
    for ((&x, &dy), &w) in x.iter().zip(dy).zip(weight) {
        let xhat = (x - mean) * rstd;
        let g = dy * w;
        g_sum += g;
        gx_sum += g * xhat;
    }
    let n = width as f32;
    let (g_mean, gx_mean) = (g_sum / n, gx_sum / n);
    for (((((dx, &x), &dy), &w), pw), pb) in dx
        .iter_mut()
        .zip(x)
        .zip(dy)
        .zip(weight)
        .zip(pw.iter_mut())
        .zip(pb.iter_mut())
    {
        let xhat = (x - mean) * rstd;
        *dx += rstd * (dy * w - g_mean - xhat * gx_mean);
        *pw += dy * xhat;
        *pb += dy;
    }
}

/// Softmax cross-entropy of each row of `logits` (`vocab` columns) against `targets`,
/// replaced in place by its gradient scaled by `scale` (`softmax - onehot`); returns the sum
/// of the rows' losses.
pub fn cross_entropy(logits: &mut [f32], vocab: usize, targets: &[u32], scale: f32) -> f64 {
    let losses: Vec<f64> = logits
        .par_chunks_mut(vocab * 8)
        .zip(targets.par_chunks(8))
        .map(|(rows, targets)| {
            let mut total = 0f64;
            for (row, &target) in rows.chunks_exact_mut(vocab).zip(targets) {
                let target = target as usize;
                let max = row.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
                let target_logit = row[target];
                let denominator = simd::exp_scaled(row, 1.0, max);
                total += f64::from(max + denominator.ln() - target_logit);
                let norm = scale / denominator;
                for p in row.iter_mut() {
                    *p *= norm;
                }
                row[target] -= scale;
            }
            total
        })
        .collect();
    losses.iter().sum()
}

/// `row[i] = e^(scale * (row[i] - shift))`; returns their sum.
#[inline(always)]
fn exp_scaled_body(row: &mut [f32], scale: f32, shift: f32) -> f32 {
    let mut total = 0.0;
    for v in row.iter_mut() {
        *v = fast_exp(scale * (*v - shift));
        total += *v;
    }
    total
}

/// Softmax backward of one row: `d = scale * p * (d - sum(d * p))`.
#[inline(always)]
fn softmax_row_backward_body(d: &mut [f32], p: &[f32], scale: f32) {
    let mut dot = 0.0;
    for (&d, &p) in d.iter().zip(p) {
        dot += d * p;
    }
    for (d, &p) in d.iter_mut().zip(p) {
        *d = scale * p * (*d - dot);
    }
}

/// The sum of `x` with eight partial sums, so that the loop vectorises.
#[inline(always)]
pub fn sum(x: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let mut chunks = x.chunks_exact(8);
    for chunk in &mut chunks {
        for (a, v) in acc.iter_mut().zip(chunk) {
            *a += v;
        }
    }
    acc.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>()
}

/// The hot loops compiled for AVX-512 or AVX2 with FMA when the CPU has them (the crate's
/// baseline target is SSE2), chosen at each call (feature detection is cached).
pub mod simd {
    macro_rules! dispatch {
        ($(fn $name:ident($($arg:ident: $ty:ty),*) $(-> $ret:ty)? => $body:ident;)*) => {$(
            #[inline]
            pub fn $name($($arg: $ty),*) $(-> $ret)? {
                #[cfg(target_arch = "x86_64")]
                {
                    #[target_feature(enable = "avx512f,avx2,fma")]
                    fn widest($($arg: $ty),*) $(-> $ret)? {
                        super::$body($($arg),*)
                    }
                    #[target_feature(enable = "avx2,fma")]
                    fn wide($($arg: $ty),*) $(-> $ret)? {
                        super::$body($($arg),*)
                    }
                    if std::arch::is_x86_feature_detected!("avx512f") {
                        // SAFETY: the CPU supports the features `widest` is compiled for
                        // (AVX-512F implies AVX2 and FMA).
                        return unsafe { widest($($arg),*) };
                    }
                    if std::arch::is_x86_feature_detected!("avx2")
                        && std::arch::is_x86_feature_detected!("fma")
                    {
                        // SAFETY: the CPU supports the features `wide` is compiled for.
                        return unsafe { wide($($arg),*) };
                    }
                }
                super::$body($($arg),*)
            }
        )*};
    }

    dispatch! {
        fn gelu_forward(x: &[f32], y: &mut [f32]) => gelu_forward_body;
        fn gelu_backward(x: &[f32], d: &mut [f32]) => gelu_backward_body;
        fn exp_scaled(row: &mut [f32], scale: f32, shift: f32) -> f32 => exp_scaled_body;
        fn softmax_row_backward(d: &mut [f32], p: &[f32], scale: f32) => softmax_row_backward_body;
        fn layer_norm_row(
            x: &[f32], weight: &[f32], bias: &[f32], eps: f32, y: &mut [f32], stat: &mut [f32; 2]
        ) => layer_norm_row_body;
        fn layer_norm_row_backward(
            x: &[f32], stat: [f32; 2], weight: &[f32], dy: &[f32], dx: &mut [f32],
            partial: &mut [f32]
        ) => layer_norm_row_backward_body;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_is_accurate() {
        for i in -8000..=8000 {
            let x = i as f32 * 0.01;
            let (got, want) = (fast_exp(x), x.exp());
            assert!((got - want).abs() <= 4e-7 * want, "{x}: {got} vs {want}");
        }
        assert!(fast_exp(-1e9) >= 0.0 && fast_exp(-1e9) < 1e-37);
    }

    #[test]
    fn gelu_and_its_derivative_match_the_formula() {
        let x: Vec<f32> = (-600..600).map(|i| i as f32 * 0.01).collect();
        let mut y = vec![0f32; x.len()];
        gelu_forward(&x, &mut y);
        let exact = |x: f32| 0.5 * x * (1.0 + (GELU_C * (x + GELU_A * x * x * x)).tanh());
        let mut d = vec![1f32; x.len()];
        gelu_backward(&x, &mut d);
        for ((&x, &y), &d) in x.iter().zip(&y).zip(&d) {
            assert!((y - exact(x)).abs() < 1e-6, "{x}");
            let h = 1e-3;
            let numeric = (exact(x + h) - exact(x - h)) / (2.0 * h);
            assert!((d - numeric).abs() < 1e-3, "{x}: {d} vs {numeric}");
        }
    }

    #[test]
    fn matmul_handles_transposed_and_strided_views() {
        // a: 2x3, b: 3x2 stored transposed (2x3), dst a column block of a 2x4 buffer.
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b_t = [1.0, 0.0, -1.0, 2.0, 1.0, 0.0];
        let mut dst = [10.0f32; 8];
        let d = View::rows_at(1, 2, 2, 4);
        matmul(
            &mut dst,
            d,
            &a,
            View::dense(2, 3),
            &b_t,
            View::dense(2, 3).t(),
            true,
            1,
        );
        // a @ b = [[-2, 4], [-2, 13]], added to 10.
        assert_eq!(dst, [10.0, 8.0, 14.0, 10.0, 10.0, 8.0, 23.0, 10.0]);
    }
}
