//! Causal multi-head self-attention over the fused query/key/value rows `[B*T, 3C]`, one
//! rayon task per (sequence, head), each with single-threaded `gemm` products on strided
//! views of the shared buffers.

use rayon::prelude::*;

use super::kernels::{matmul_raw, simd, View};

/// Shapes of one attention call.
#[derive(Debug, Clone, Copy)]
pub struct Shape {
    pub batch: usize,
    pub time: usize,
    pub heads: usize,
    pub head_dim: usize,
    pub scale: f32,
}

impl Shape {
    fn embd(&self) -> usize {
        self.heads * self.head_dim
    }

    /// Where head `h` of sequence `b` keeps its `[T, T]` probabilities.
    fn probs_offset(&self, b: usize, h: usize) -> usize {
        (b * self.heads + h) * self.time * self.time
    }

    /// Query (`part` 0), key (1) or value (2) columns of one head in the fused rows.
    fn qkv_view(&self, b: usize, h: usize, part: usize) -> View {
        let c = self.embd();
        View::rows_at(
            b * self.time * 3 * c + part * c + h * self.head_dim,
            self.time,
            self.head_dim,
            3 * c,
        )
    }

    /// One head's columns of the `[B*T, C]` attention output.
    fn out_view(&self, b: usize, h: usize) -> View {
        let c = self.embd();
        View::rows_at(
            b * self.time * c + h * self.head_dim,
            self.time,
            self.head_dim,
            c,
        )
    }

    fn probs_view(&self, b: usize, h: usize) -> View {
        View::rows_at(self.probs_offset(b, h), self.time, self.time, self.time)
    }

    fn tasks(&self) -> impl ParallelIterator<Item = (usize, usize)> + '_ {
        (0..self.batch * self.heads)
            .into_par_iter()
            .map(|i| (i / self.heads, i % self.heads))
    }
}

/// A buffer that parallel tasks write in disjoint parts.
#[derive(Clone, Copy)]
struct Shared(*mut f32);
// SAFETY: the tasks below only write disjoint blocks (one head of one sequence each).
unsafe impl Send for Shared {}
unsafe impl Sync for Shared {}

impl Shared {
    fn ptr(self) -> *mut f32 {
        self.0
    }
}

/// `out = softmax(scale * Q K^T + causal mask) V` per head; `probs` keeps the probabilities
/// (`[B, H, T, T]`, zero above the diagonal) for the backward pass.
pub fn forward(shape: Shape, qkv: &[f32], probs: &mut [f32], out: &mut [f32]) {
    let (t, c) = (shape.time, shape.embd());
    assert!(qkv.len() >= shape.batch * t * 3 * c);
    assert!(probs.len() >= shape.batch * shape.heads * t * t);
    assert!(out.len() >= shape.batch * t * c);
    let (probs_ptr, out_ptr) = (Shared(probs.as_mut_ptr()), Shared(out.as_mut_ptr()));
    let qkv_ptr = qkv.as_ptr() as usize;
    shape.tasks().for_each(|(b, h)| {
        let qkv = qkv_ptr as *const f32;
        let p = shape.probs_view(b, h);
        // SAFETY: sizes checked above; each task writes only its own probability block and
        // its own head's columns of `out`.
        unsafe {
            matmul_raw(
                probs_ptr.ptr(),
                p,
                qkv,
                shape.qkv_view(b, h, 0),
                qkv,
                shape.qkv_view(b, h, 1).t(),
                false,
                1,
            );
            let block = std::slice::from_raw_parts_mut(probs_ptr.ptr().add(p.offset), t * t);
            causal_softmax(block, t, shape.scale);
            matmul_raw(
                out_ptr.ptr(),
                shape.out_view(b, h),
                probs_ptr.ptr(),
                p,
                qkv,
                shape.qkv_view(b, h, 2),
                false,
                1,
            );
        }
    });
}

/// Row `i` of `scores` becomes `softmax(scale * scores[i, ..=i])`, zeros after.
fn causal_softmax(scores: &mut [f32], t: usize, scale: f32) {
    for (i, row) in scores.chunks_exact_mut(t).enumerate() {
        let (visible, masked) = row.split_at_mut(i + 1);
        let max = visible.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
        let inv = 1.0 / simd::exp_scaled(visible, scale, max);
        for v in visible.iter_mut() {
            *v *= inv;
        }
        masked.fill(0.0);
    }
}

/// Gradients of [`forward`]: `d_out` `[B*T, C]` -> `d_qkv` `[B*T, 3C]` (overwritten);
/// `d_probs` is scratch of the size of `probs`.
pub fn backward(
    shape: Shape,
    qkv: &[f32],
    probs: &[f32],
    d_out: &[f32],
    d_probs: &mut [f32],
    d_qkv: &mut [f32],
) {
    let (t, c) = (shape.time, shape.embd());
    assert!(qkv.len() >= shape.batch * t * 3 * c && d_qkv.len() >= shape.batch * t * 3 * c);
    assert!(probs.len() >= shape.batch * shape.heads * t * t && d_probs.len() >= probs.len());
    assert!(d_out.len() >= shape.batch * t * c);
    let (dp_ptr, dqkv_ptr) = (Shared(d_probs.as_mut_ptr()), Shared(d_qkv.as_mut_ptr()));
    let (qkv_ptr, probs_ptr, dout_ptr) = (
        qkv.as_ptr() as usize,
        probs.as_ptr() as usize,
        d_out.as_ptr() as usize,
    );
    shape.tasks().for_each(|(b, h)| {
        let (qkv, probs, d_out) = (
            qkv_ptr as *const f32,
            probs_ptr as *const f32,
            dout_ptr as *const f32,
        );
        let p = shape.probs_view(b, h);
        let (q, k, v) = (
            shape.qkv_view(b, h, 0),
            shape.qkv_view(b, h, 1),
            shape.qkv_view(b, h, 2),
        );
        let o = shape.out_view(b, h);
        // SAFETY: sizes checked above; each task writes only its own block of `d_probs` and
        // its own head's query, key and value columns of `d_qkv`.
        unsafe {
            // dV = P^T dO, dP = dO V^T.
            matmul_raw(dqkv_ptr.ptr(), v, probs, p.t(), d_out, o, false, 1);
            matmul_raw(dp_ptr.ptr(), p, d_out, o, qkv, v.t(), false, 1);
            let block = std::slice::from_raw_parts_mut(dp_ptr.ptr().add(p.offset), t * t);
            let probs_block = std::slice::from_raw_parts(probs.add(p.offset), t * t);
            softmax_backward(block, probs_block, t, shape.scale);
            // dQ = dS K, dK = dS^T Q.
            matmul_raw(dqkv_ptr.ptr(), q, dp_ptr.ptr(), p, qkv, k, false, 1);
            matmul_raw(dqkv_ptr.ptr(), k, dp_ptr.ptr(), p.t(), qkv, q, false, 1);
        }
    });
}

/// `d_probs` (gradient of the probabilities) becomes the gradient of the unscaled scores:
/// `scale * P * (dP - sum_j dP P)` per row; zero above the diagonal since P is.
fn softmax_backward(d_probs: &mut [f32], probs: &[f32], t: usize, scale: f32) {
    for (i, (d, p)) in d_probs
        .chunks_exact_mut(t)
        .zip(probs.chunks_exact(t))
        .enumerate()
    {
        let (visible, masked) = d.split_at_mut(i + 1);
        simd::softmax_row_backward(visible, &p[..i + 1], scale);
        masked.fill(0.0);
    }
}
