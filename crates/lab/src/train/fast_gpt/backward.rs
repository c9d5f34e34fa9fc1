//! The backward pass of [`super::forward`]: gradients of every parameter, added to `grads`
//! (laid out like the parameters).

use std::ops::Range;

use super::activations::{Activations, Scratch};
use super::attention;
use super::kernels::{add_column_sums, gelu_backward, layer_norm_backward, matmul, View};
use super::layout::Layout;
use super::Batch;

/// Two disjoint mutable ranges of one buffer (`first` before `second`).
fn two_mut(
    buffer: &mut [f32],
    first: Range<usize>,
    second: Range<usize>,
) -> (&mut [f32], &mut [f32]) {
    assert!(first.end <= second.start);
    let (head, tail) = buffer.split_at_mut(second.start);
    (&mut head[first], &mut tail[..second.end - second.start])
}

/// Gradients of a dense layer `y = x @ w + b` (`w` `[d_in, d_out]` at `w_at`, `b` at `b_at`)
/// from `dy` `[rows, d_out]`: `dw += x^T dy`, `db += column sums of dy`, and `dx = dy w^T`.
#[allow(clippy::too_many_arguments)]
fn dense_backward(
    params: &[f32],
    grads: &mut [f32],
    (w_at, b_at): (usize, usize),
    x: &[f32],
    dy: &[f32],
    (rows, d_in, d_out): (usize, usize, usize),
    dx: &mut [f32],
    threads: usize,
) {
    let (dy, x) = (&dy[..rows * d_out], &x[..rows * d_in]);
    add_column_sums(&mut grads[b_at..b_at + d_out], dy);
    matmul(
        &mut grads[w_at..w_at + d_in * d_out],
        View::dense(d_in, d_out),
        x,
        View::dense(rows, d_in).t(),
        dy,
        View::dense(rows, d_out),
        true,
        threads,
    );
    matmul(
        dx,
        View::dense(rows, d_in),
        dy,
        View::dense(rows, d_out),
        &params[w_at..w_at + d_in * d_out],
        View::dense(d_in, d_out).t(),
        false,
        threads,
    );
}

/// Backward of a layer norm (weight at `w_at`, bias at `b_at`) whose input was `x`, adding
/// the input gradient to `dx`.
#[allow(clippy::too_many_arguments)]
fn layer_norm_grads(
    params: &[f32],
    grads: &mut [f32],
    (w_at, b_at): (usize, usize),
    width: usize,
    x: &[f32],
    stats: &[[f32; 2]],
    dy: &[f32],
    dx: &mut [f32],
) {
    let (dw, db) = two_mut(grads, w_at..w_at + width, b_at..b_at + width);
    layer_norm_backward(x, stats, &params[w_at..w_at + width], dy, dx, dw, db);
}

pub(super) fn backward(
    layout: &Layout,
    params: &[f32],
    batch: &Batch,
    acts: &Activations,
    scratch: &mut Scratch,
    grads: &mut [f32],
    threads: usize,
) {
    let (c, inner) = (layout.embd, layout.inner);
    let (rows, t) = (batch.rows(), batch.time);
    let d_res = &mut scratch.residual[..rows * c];
    d_res.fill(0.0);
    let d_ln_f = &mut scratch.narrow[..rows * c];
    d_ln_f.fill(0.0);
    head_backward(layout, params, acts, &mut scratch.head, grads, threads);
    for (d_head, &r) in scratch.head.chunks_exact(c).zip(&acts.scored_rows) {
        d_ln_f[r * c..(r + 1) * c].copy_from_slice(d_head);
    }
    layer_norm_grads(
        params,
        grads,
        (layout.ln_f_weight, layout.ln_f_bias),
        c,
        &acts.residual[layout.blocks.len()][..rows * c],
        &acts.ln_f_stats[..rows],
        d_ln_f,
        d_res,
    );
    let shape = layout.attention_shape(batch.size, t);
    for (l, o) in layout.blocks.iter().enumerate().rev() {
        let a = &acts.blocks[l];
        let d_narrow = &mut scratch.narrow[..rows * c];
        let d_wide = &mut scratch.wide[..rows * inner];
        dense_backward(
            params,
            grads,
            (o.mlp_proj_weight, o.mlp_proj_bias),
            &a.gelu,
            d_res,
            (rows, inner, c),
            d_wide,
            threads,
        );
        gelu_backward(&a.fc[..rows * inner], d_wide);
        dense_backward(
            params,
            grads,
            (o.fc_weight, o.fc_bias),
            &a.ln_2,
            d_wide,
            (rows, c, inner),
            d_narrow,
            threads,
        );
        layer_norm_grads(
            params,
            grads,
            (o.ln_2_weight, o.ln_2_bias),
            c,
            &a.mid[..rows * c],
            &a.ln_2_stats[..rows],
            d_narrow,
            d_res,
        );
        dense_backward(
            params,
            grads,
            (o.attn_proj_weight, o.attn_proj_bias),
            &a.attended,
            d_res,
            (rows, c, c),
            d_narrow,
            threads,
        );
        let d_qkv = &mut scratch.qkv[..rows * 3 * c];
        attention::backward(shape, &a.qkv, &a.probs, d_narrow, &mut scratch.probs, d_qkv);
        dense_backward(
            params,
            grads,
            (o.attn_weight, o.attn_bias),
            &a.ln_1,
            d_qkv,
            (rows, c, 3 * c),
            d_narrow,
            threads,
        );
        layer_norm_grads(
            params,
            grads,
            (o.ln_1_weight, o.ln_1_bias),
            c,
            &acts.residual[l][..rows * c],
            &a.ln_1_stats[..rows],
            d_narrow,
            d_res,
        );
    }
    embedding_backward(layout, batch, d_res, grads);
}

/// Through the tied head: `d_head = d_logits @ wte` and `d_wte += d_logits^T @ head_input`.
fn head_backward(
    layout: &Layout,
    params: &[f32],
    acts: &Activations,
    d_head: &mut [f32],
    grads: &mut [f32],
    threads: usize,
) {
    let (c, v, n) = (layout.embd, layout.vocab, acts.scored_rows.len());
    if n == 0 {
        return;
    }
    let wte = layout.wte..layout.wte + v * c;
    let d_logits = &acts.logits[..n * v];
    matmul(
        d_head,
        View::dense(n, c),
        d_logits,
        View::dense(n, v),
        &params[wte.clone()],
        View::dense(v, c),
        false,
        threads,
    );
    matmul(
        &mut grads[wte],
        View::dense(v, c),
        d_logits,
        View::dense(n, v).t(),
        &acts.head_input[..n * c],
        View::dense(n, c),
        true,
        threads,
    );
}

/// The input rows' gradients go to their token's and their position's embedding rows.
fn embedding_backward(layout: &Layout, batch: &Batch, d_res: &[f32], grads: &mut [f32]) {
    let c = layout.embd;
    for (r, (d, &token)) in d_res.chunks_exact(c).zip(&batch.inputs).enumerate() {
        let token_row = layout.wte + token as usize * c;
        for (g, d) in grads[token_row..token_row + c].iter_mut().zip(d) {
            *g += d;
        }
        let position_row = layout.wpe + (r % batch.time) * c;
        for (g, d) in grads[position_row..position_row + c].iter_mut().zip(d) {
            *g += d;
        }
    }
}
