//! The buffers of one training step: every activation the backward pass reads, and the
//! gradient scratch. They are sized for the step's batch and only grow, so after the largest
//! batch no step allocates.

/// Activations of one transformer block.
#[derive(Default)]
pub(super) struct BlockActivations {
    pub ln_1: Vec<f32>,
    pub ln_1_stats: Vec<[f32; 2]>,
    pub qkv: Vec<f32>,
    pub probs: Vec<f32>,
    pub attended: Vec<f32>,
    /// The residual stream after attention.
    pub mid: Vec<f32>,
    pub ln_2: Vec<f32>,
    pub ln_2_stats: Vec<[f32; 2]>,
    /// The MLP's hidden layer before and after GELU.
    pub fc: Vec<f32>,
    pub gelu: Vec<f32>,
}

#[derive(Default)]
pub(super) struct Activations {
    /// The residual stream entering each block, and (last) leaving the final one.
    pub residual: Vec<Vec<f32>>,
    pub blocks: Vec<BlockActivations>,
    pub ln_f: Vec<f32>,
    pub ln_f_stats: Vec<[f32; 2]>,
    /// Rows of the batch that carry loss; only they go through the LM head.
    pub scored_rows: Vec<usize>,
    pub head_input: Vec<f32>,
    /// Logits of the scored rows, replaced by their gradient by the loss.
    pub logits: Vec<f32>,
}

/// Gradients with respect to activations.
#[derive(Default)]
pub(super) struct Scratch {
    /// Gradient of the residual stream, carried down through the blocks.
    pub residual: Vec<f32>,
    pub narrow: Vec<f32>,
    pub wide: Vec<f32>,
    pub qkv: Vec<f32>,
    pub probs: Vec<f32>,
    pub head: Vec<f32>,
}

/// Dimensions that decide the buffer sizes.
#[derive(Debug, Clone, Copy)]
pub(super) struct Sizes {
    pub rows: usize,
    pub embd: usize,
    pub inner: usize,
    pub vocab: usize,
    /// `batch * heads * time * time`.
    pub probs: usize,
    pub scored: usize,
    pub layers: usize,
}

fn fit<T: Clone + Default>(buffer: &mut Vec<T>, len: usize) {
    buffer.resize(len, T::default());
}

impl Activations {
    pub(super) fn fit(&mut self, s: Sizes) {
        let (r, c) = (s.rows, s.embd);
        self.residual.resize_with(s.layers + 1, Vec::new);
        for residual in &mut self.residual {
            fit(residual, r * c);
        }
        self.blocks.resize_with(s.layers, Default::default);
        for block in &mut self.blocks {
            fit(&mut block.ln_1, r * c);
            fit(&mut block.ln_1_stats, r);
            fit(&mut block.qkv, r * 3 * c);
            fit(&mut block.probs, s.probs);
            fit(&mut block.attended, r * c);
            fit(&mut block.mid, r * c);
            fit(&mut block.ln_2, r * c);
            fit(&mut block.ln_2_stats, r);
            fit(&mut block.fc, r * s.inner);
            fit(&mut block.gelu, r * s.inner);
        }
        fit(&mut self.ln_f, r * c);
        fit(&mut self.ln_f_stats, r);
        fit(&mut self.head_input, s.scored * c);
        fit(&mut self.logits, s.scored * s.vocab);
    }
}

impl Scratch {
    pub(super) fn fit(&mut self, s: Sizes) {
        let (r, c) = (s.rows, s.embd);
        fit(&mut self.residual, r * c);
        fit(&mut self.narrow, r * c);
        fit(&mut self.wide, r * s.inner);
        fit(&mut self.qkv, r * 3 * c);
        fit(&mut self.probs, s.probs);
        fit(&mut self.head, s.scored * c);
    }
}
