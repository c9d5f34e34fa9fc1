//! A GPT-2 training engine on flat f32 buffers, without autograd: the forward pass keeps the
//! activations its hand-written backward pass needs, in buffers reused from step to step;
//! matrix products go through `gemm`, the element-wise layers are fused kernels with their
//! own backward passes, and the LM head runs only on the rows that carry loss. The model is
//! `motionglot_core::model::gpt2` exactly (pre-LN, learned positions, tied head, gelu_new,
//! scaled attention); candle's autograd checks it in the tests.
//!
//! - [`layout`]: parameter names, shapes and offsets in the flat buffer.
//! - [`kernels`], [`attention`]: the numeric kernels.
//! - `forward`, `backward`: the passes; `activations`: their buffers.
//! - [`optimizer`]: AdamW with saveable moments.
//! - [`speed`]: training throughput on random tokens (`motionglot bench train`).

mod activations;
pub mod attention;
mod backward;
mod forward;
pub mod kernels;
pub mod layout;
pub mod optimizer;
pub mod speed;

use activations::{Activations, Scratch, Sizes};
pub use layout::Layout;
pub use optimizer::{AdamW, AdamWParams};

/// A padded batch of `size` sequences of `time` tokens, row-major: the input tokens, the
/// next-token targets, and which positions the loss counts (pads and prompts do not).
#[derive(Debug, Clone)]
pub struct Batch {
    pub size: usize,
    pub time: usize,
    pub inputs: Vec<u32>,
    pub targets: Vec<u32>,
    pub scored: Vec<bool>,
}

impl Batch {
    pub fn rows(&self) -> usize {
        self.size * self.time
    }

    pub fn scored_tokens(&self) -> usize {
        self.scored.iter().filter(|&&s| s).count()
    }

    fn check(&self, layout: &Layout) -> anyhow::Result<()> {
        let rows = self.rows();
        if rows == 0 || [self.targets.len(), self.scored.len()] != [rows; 2] {
            anyhow::bail!("a batch needs {rows} > 0 inputs, targets and loss flags");
        }
        if self.inputs.len() != rows {
            anyhow::bail!(
                "the batch has {} inputs for {rows} positions",
                self.inputs.len()
            );
        }
        if self.time > layout.positions {
            anyhow::bail!(
                "sequences of {} tokens exceed the model's {} positions",
                self.time,
                layout.positions
            );
        }
        let vocab = layout.vocab as u32;
        let out_of_range = self
            .inputs
            .iter()
            .chain(&self.targets)
            .find(|&&id| id >= vocab);
        if let Some(id) = out_of_range {
            anyhow::bail!("token id {id} is outside the vocabulary of {vocab}");
        }
        Ok(())
    }
}

/// The model's parameters and gradients with the buffers of a training step.
pub struct FastGpt {
    layout: Layout,
    params: Vec<f32>,
    grads: Vec<f32>,
    acts: Activations,
    scratch: Scratch,
    pool: rayon::ThreadPool,
    threads: usize,
}

impl FastGpt {
    /// A model of `layout` holding `params`, computing on `threads` threads.
    pub fn new(layout: Layout, params: Vec<f32>, threads: usize) -> anyhow::Result<Self> {
        if params.len() != layout.len() {
            anyhow::bail!(
                "{} parameter values for a model of {}",
                params.len(),
                layout.len()
            );
        }
        let threads = threads.max(1);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("fast-gpt-{i}"))
            .build()?;
        Ok(Self {
            grads: vec![0.0; layout.len()],
            layout,
            params,
            acts: Activations::default(),
            scratch: Scratch::default(),
            pool,
            threads,
        })
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    pub fn params(&self) -> &[f32] {
        &self.params
    }

    pub fn grads(&self) -> &[f32] {
        &self.grads
    }

    /// Mean cross-entropy of the scored tokens of `batch` (no gradients).
    pub fn loss(&mut self, batch: &Batch) -> anyhow::Result<f32> {
        batch.check(&self.layout)?;
        self.fit(batch);
        let (layout, params, acts, threads) =
            (&self.layout, &self.params, &mut self.acts, self.threads);
        Ok(self
            .pool
            .install(|| forward::forward(layout, params, batch, acts, threads)))
    }

    /// Mean cross-entropy of the scored tokens of `batch`, leaving its gradient with respect
    /// to every parameter in [`Self::grads`].
    pub fn loss_and_gradients(&mut self, batch: &Batch) -> anyhow::Result<f32> {
        batch.check(&self.layout)?;
        self.fit(batch);
        let (layout, params, acts, scratch, grads, threads) = (
            &self.layout,
            &self.params,
            &mut self.acts,
            &mut self.scratch,
            &mut self.grads,
            self.threads,
        );
        Ok(self.pool.install(|| {
            let loss = forward::forward(layout, params, batch, acts, threads);
            grads.fill(0.0);
            backward::backward(layout, params, batch, acts, scratch, grads, threads);
            loss
        }))
    }

    /// Scales the gradients so that their global L2 norm is at most `max_norm`; returns the
    /// norm before clipping.
    pub fn clip_gradients(&mut self, max_norm: f64) -> anyhow::Result<f64> {
        let total: f64 = self
            .grads
            .chunks(1 << 14)
            .map(|chunk| chunk.iter().map(|&g| f64::from(g * g)).sum::<f64>())
            .sum();
        let norm = total.sqrt();
        if !norm.is_finite() {
            anyhow::bail!("the gradient norm is not finite (training diverged; lower --lr)");
        }
        if norm > max_norm {
            let scale = (max_norm / (norm + 1e-6)) as f32;
            self.grads.iter_mut().for_each(|g| *g *= scale);
        }
        Ok(norm)
    }

    /// One optimiser update of the parameters from the current gradients.
    pub fn apply(&mut self, optimizer: &mut AdamW, lr: f64) {
        let (params, grads) = (&mut self.params, &self.grads);
        self.pool.install(|| optimizer.update(params, grads, lr));
    }

    /// Sets `params[start..start + values.len()]`: parameters that training holds fixed are
    /// put back after each update (cheaper than masking them out of the optimiser).
    pub fn overwrite(&mut self, start: usize, values: &[f32]) {
        self.params[start..start + values.len()].copy_from_slice(values);
    }

    fn fit(&mut self, batch: &Batch) {
        let sizes = Sizes {
            rows: batch.rows(),
            embd: self.layout.embd,
            inner: self.layout.inner,
            vocab: self.layout.vocab,
            probs: batch.size * self.layout.heads * batch.time * batch.time,
            scored: batch.scored_tokens(),
            layers: self.layout.blocks.len(),
        };
        self.acts.fit(sizes);
        self.scratch.fit(sizes);
    }
}

/// Threads for the engine by default: one per core (oversubscribing only adds contention).
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

#[cfg(test)]
mod tests;
