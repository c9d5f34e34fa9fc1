//! The forward pass: embeddings, pre-LN blocks, final layer norm, and the LM head (tied to the
//! token embedding) fused with the masked cross-entropy on the scored rows only.

use super::activations::Activations;
use super::attention;
use super::kernels::{
    broadcast_rows, cross_entropy, gelu_forward, layer_norm_forward, matmul, View,
};
use super::layout::Layout;
use super::Batch;

/// `y = x @ w + b` for `rows` rows (`w` is `[d_in, d_out]`); `residual`, when given, is added.
#[allow(clippy::too_many_arguments)]
pub(super) fn dense(
    x: &[f32],
    w: &[f32],
    b: &[f32],
    residual: Option<&[f32]>,
    rows: usize,
    d_in: usize,
    y: &mut [f32],
    threads: usize,
) {
    let d_out = b.len();
    let y = &mut y[..rows * d_out];
    match residual {
        Some(residual) => {
            for (y_row, r_row) in y.chunks_exact_mut(d_out).zip(residual.chunks_exact(d_out)) {
                for ((y, r), b) in y_row.iter_mut().zip(r_row).zip(b) {
                    *y = r + b;
                }
            }
        }
        None => broadcast_rows(y, b),
    }
    matmul(
        y,
        View::dense(rows, d_out),
        x,
        View::dense(rows, d_in),
        w,
        View::dense(d_in, d_out),
        true,
        threads,
    );
}

/// Runs `batch` through the model, keeping what the backward pass needs in `acts`; returns
/// the mean cross-entropy over the scored tokens (0 when there are none). The logits of the
/// scored rows are left replaced by the gradient of that mean.
pub(super) fn forward(
    layout: &Layout,
    params: &[f32],
    batch: &Batch,
    acts: &mut Activations,
    threads: usize,
) -> f32 {
    let (c, rows, t) = (layout.embd, batch.rows(), batch.time);
    embed(layout, params, batch, &mut acts.residual[0]);
    let shape = layout.attention_shape(batch.size, t);
    for (l, offsets) in layout.blocks.iter().enumerate() {
        let p = |offset: usize, len: usize| &params[offset..offset + len];
        let (before, after) = acts.residual.split_at_mut(l + 1);
        let (input, output) = (&before[l][..rows * c], &mut after[0]);
        let block = &mut acts.blocks[l];
        layer_norm_forward(
            input,
            p(offsets.ln_1_weight, c),
            p(offsets.ln_1_bias, c),
            layout.eps,
            &mut block.ln_1[..rows * c],
            &mut block.ln_1_stats[..rows],
        );
        dense(
            &block.ln_1,
            p(offsets.attn_weight, c * 3 * c),
            p(offsets.attn_bias, 3 * c),
            None,
            rows,
            c,
            &mut block.qkv,
            threads,
        );
        attention::forward(shape, &block.qkv, &mut block.probs, &mut block.attended);
        dense(
            &block.attended,
            p(offsets.attn_proj_weight, c * c),
            p(offsets.attn_proj_bias, c),
            Some(input),
            rows,
            c,
            &mut block.mid,
            threads,
        );
        layer_norm_forward(
            &block.mid[..rows * c],
            p(offsets.ln_2_weight, c),
            p(offsets.ln_2_bias, c),
            layout.eps,
            &mut block.ln_2[..rows * c],
            &mut block.ln_2_stats[..rows],
        );
        let inner = layout.inner;
        dense(
            &block.ln_2,
            p(offsets.fc_weight, c * inner),
            p(offsets.fc_bias, inner),
            None,
            rows,
            c,
            &mut block.fc,
            threads,
        );
        gelu_forward(&block.fc[..rows * inner], &mut block.gelu[..rows * inner]);
        dense(
            &block.gelu,
            p(offsets.mlp_proj_weight, inner * c),
            p(offsets.mlp_proj_bias, c),
            Some(&block.mid),
            rows,
            inner,
            output,
            threads,
        );
    }
    layer_norm_forward(
        &acts.residual[layout.blocks.len()][..rows * c],
        &params[layout.ln_f_weight..layout.ln_f_weight + c],
        &params[layout.ln_f_bias..layout.ln_f_bias + c],
        layout.eps,
        &mut acts.ln_f[..rows * c],
        &mut acts.ln_f_stats[..rows],
    );
    head_loss(layout, params, batch, acts, threads)
}

/// `residual[r] = wte[token] + wpe[position]`.
fn embed(layout: &Layout, params: &[f32], batch: &Batch, residual: &mut [f32]) {
    let c = layout.embd;
    for (r, (row, &token)) in residual.chunks_exact_mut(c).zip(&batch.inputs).enumerate() {
        let token = &params[layout.wte + token as usize * c..][..c];
        let position = &params[layout.wpe + (r % batch.time) * c..][..c];
        for ((y, a), b) in row.iter_mut().zip(token).zip(position) {
            *y = a + b;
        }
    }
}

/// Logits of the scored rows against the tied embedding and their mean cross-entropy.
fn head_loss(
    layout: &Layout,
    params: &[f32],
    batch: &Batch,
    acts: &mut Activations,
    threads: usize,
) -> f32 {
    let (c, v) = (layout.embd, layout.vocab);
    acts.scored_rows.clear();
    acts.scored_rows
        .extend((0..batch.rows()).filter(|&r| batch.scored[r]));
    let n = acts.scored_rows.len();
    if n == 0 {
        return 0.0;
    }
    let mut targets = Vec::with_capacity(n);
    for (dst, &r) in acts.head_input.chunks_exact_mut(c).zip(&acts.scored_rows) {
        dst.copy_from_slice(&acts.ln_f[r * c..(r + 1) * c]);
        targets.push(batch.targets[r]);
    }
    let wte = &params[layout.wte..layout.wte + v * c];
    matmul(
        &mut acts.logits,
        View::dense(n, v),
        &acts.head_input,
        View::dense(n, c),
        wte,
        View::dense(v, c).t(),
        false,
        threads,
    );
    let total = cross_entropy(&mut acts.logits[..n * v], v, &targets, 1.0 / n as f32);
    (total / n as f64) as f32
}
