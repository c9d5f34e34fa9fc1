//! q8_0 x q8_0 matrix products for decoding: ggml-style 8-bit blocks of 32 with one scale each,
//! for the weights and for the activations, multiplied in exact integer arithmetic.
//!
//! candle's quantized matmul does one block dot product per (activation row, weight column), so
//! every weight byte is read again for every row of a batch. Here weights are repacked into
//! panels of [`PANEL`] output columns whose bytes a register-blocked microkernel reuses across
//! up to [`MAX_TILE_ROWS`] activation rows, with AVX-512 VNNI, AVX-512 BW, AVX2 or portable code
//! chosen at run time. All four compute the same integer block dot products and scale them in the same
//! order, so their outputs are bit-identical.

mod avx2;
mod avx512;
mod avx512bw;
mod scalar;

use std::mem::MaybeUninit;

use candle_core::{Device, Tensor};

use super::gelu::gelu_in_place;
use super::parallel;
use super::rows::with_f32_contents;

/// Values per quantization block (ggml q8_0).
pub(super) const BLOCK: usize = 32;
/// Output columns packed side by side: two AVX-512 registers of 16 lanes.
const PANEL: usize = 32;
/// Depth values per 32-bit lane (what one `vpdpbusd` lane sums).
const GROUP: usize = 4;
const GROUPS_PER_BLOCK: usize = BLOCK / GROUP;
/// Packed weight bytes of one block of one panel.
const PANEL_BLOCK_BYTES: usize = BLOCK * PANEL;
/// Activation rows that share each load of a weight panel.
pub(super) const MAX_TILE_ROWS: usize = 4;
/// Weights are stored offset by 128 as unsigned bytes (VNNI multiplies u8 by i8).
const WEIGHT_OFFSET: i32 = 128;

/// Runs `$body` for each tile of up to [`MAX_TILE_ROWS`] rows of `$rows`, with `$row` the first
/// row of the tile and `$tile` a constant holding its height.
macro_rules! for_each_row_tile {
    ($rows:expr, |$row:ident, $tile:ident| $body:block) => {{
        let rows: usize = $rows;
        let mut $row = 0;
        while $row + crate::model::gpt2::int8::MAX_TILE_ROWS <= rows {
            {
                const $tile: usize = crate::model::gpt2::int8::MAX_TILE_ROWS;
                $body
            }
            $row += crate::model::gpt2::int8::MAX_TILE_ROWS;
        }
        match rows - $row {
            3 => {
                const $tile: usize = 3;
                $body
            }
            2 => {
                const $tile: usize = 2;
                $body
            }
            1 => {
                const $tile: usize = 1;
                $body
            }
            _ => {}
        }
    }};
}
pub(crate) use for_each_row_tile;

/// A `[outputs, depth]` weight matrix in q8_0, repacked into column panels.
#[derive(Debug, Clone)]
pub(super) struct Q8Matrix {
    outputs: usize,
    blocks: usize,
    /// Per panel, per block, per group of 4 depth values: [`PANEL`] columns x 4 bytes, each
    /// weight plus [`WEIGHT_OFFSET`]. Columns beyond `outputs` hold zero weights.
    weights: Vec<u8>,
    /// Per panel, per block: the f16 scale bits of the [`PANEL`] columns.
    scales: Vec<u16>,
}

/// Activation rows quantized per block of 32, the other operand of [`Q8Matrix::matmul`].
#[derive(Debug)]
pub(super) struct Q8Rows {
    rows: usize,
    blocks: usize,
    values: Vec<i8>,
    /// Per row, per block.
    scales: Vec<f32>,
    /// Per row, per block: `-WEIGHT_OFFSET * sum(values)`, which removes the weight offset
    /// from the unsigned-by-signed dot product.
    offsets: Vec<i32>,
}

/// What is applied to each output before it is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Activation {
    Identity,
    /// GELU, tanh approximation (HF `gelu_new`).
    Gelu,
}

/// The instruction set a product runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Isa {
    Avx512Vnni,
    Avx512Bw,
    Avx2,
    Scalar,
}

impl Isa {
    /// The fastest one this CPU has.
    pub(super) fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if avx512::available() {
                return Isa::Avx512Vnni;
            }
            if avx512bw::available() {
                return Isa::Avx512Bw;
            }
            if avx2::available() {
                return Isa::Avx2;
            }
        }
        Isa::Scalar
    }

    /// Every instruction set usable here, for tests that compare them.
    #[cfg(test)]
    fn all_available() -> Vec<Self> {
        let mut all = vec![Isa::Scalar];
        #[cfg(target_arch = "x86_64")]
        {
            if avx2::available() {
                all.push(Isa::Avx2);
            }
            if avx512bw::available() {
                all.push(Isa::Avx512Bw);
            }
            if avx512::available() {
                all.push(Isa::Avx512Vnni);
            }
        }
        all
    }
}

/// The q8_0 quantization of one block: ggml's scale (largest magnitude / 127, stored as f16)
/// and values rounded to nearest.
fn quantize_block(xs: &[f32]) -> (f32, [i8; BLOCK]) {
    let max = xs.iter().fold(0f32, |m, x| m.max(x.abs()));
    let (scale, inverse) = scale_for(max);
    let mut values = [0i8; BLOCK];
    for (q, &x) in values.iter_mut().zip(xs) {
        *q = round_to_i32(x * inverse).clamp(-127, 127) as i8;
    }
    (scale, values)
}

/// A block's scale (its largest magnitude `max` / 127) and the reciprocal its values are
/// multiplied by (0 for a block of zeros): one rule for the portable and the vector quantizers,
/// whose bytes must agree.
#[inline(always)]
fn scale_for(max: f32) -> (f32, f32) {
    let scale = max / 127.0;
    (scale, if scale > 0.0 { 1.0 / scale } else { 0.0 })
}

/// Rounds to nearest (ties to even) for |x| < 2^22, with plain float adds that vectorise
/// (`f32::round` is a library call on baseline x86_64).
#[inline(always)]
fn round_to_i32(x: f32) -> i32 {
    (x + ROUNDING_SHIFT).to_bits() as i32 - ROUNDING_SHIFT.to_bits() as i32
}

/// 1.5 * 2^23: adding it to a float below 2^22 in magnitude leaves the integer nearest to it
/// (ties to even) in the mantissa. The vector quantizers use the same sequence of operations,
/// so that they give the same bytes as [`quantize_block`] for every input.
const ROUNDING_SHIFT: f32 = 12_582_912.0;

impl Q8Matrix {
    /// Quantizes `rows` (`outputs` rows of `depth` values, row-major); None when `depth` is not a
    /// whole number of blocks.
    pub(super) fn quantize(rows: &[f32], outputs: usize, depth: usize) -> Option<Self> {
        if depth == 0 || !depth.is_multiple_of(BLOCK) || rows.len() != outputs * depth {
            return None;
        }
        let blocks = depth / BLOCK;
        let mut values = vec![0i8; outputs * depth];
        let mut scales = vec![0f32; outputs * blocks];
        for (o, row) in rows.chunks_exact(depth).enumerate() {
            for (b, block) in row.chunks_exact(BLOCK).enumerate() {
                let (scale, q) = quantize_block(block);
                scales[o * blocks + b] = scale;
                values[o * depth + b * BLOCK..][..BLOCK].copy_from_slice(&q);
            }
        }
        Some(Self::pack(&values, &scales, outputs, blocks))
    }

    /// Packs quantized rows: `values` `[outputs, blocks * 32]` and `scales` `[outputs, blocks]`.
    fn pack(values: &[i8], scales: &[f32], outputs: usize, blocks: usize) -> Self {
        let depth = blocks * BLOCK;
        let panels = outputs.div_ceil(PANEL);
        let mut weights = vec![WEIGHT_OFFSET as u8; panels * blocks * PANEL_BLOCK_BYTES];
        let mut packed_scales = vec![0u16; panels * blocks * PANEL];
        for o in 0..outputs {
            let (panel, column) = (o / PANEL, o % PANEL);
            for b in 0..blocks {
                let at = (panel * blocks + b) * PANEL_BLOCK_BYTES;
                for (i, &q) in values[o * depth + b * BLOCK..][..BLOCK].iter().enumerate() {
                    let byte = at + (i / GROUP) * PANEL * GROUP + column * GROUP + i % GROUP;
                    weights[byte] = (q as i32 + WEIGHT_OFFSET) as u8;
                }
                packed_scales[(panel * blocks + b) * PANEL + column] =
                    half::f16::from_f32(scales[o * blocks + b]).to_bits();
            }
        }
        Self {
            outputs,
            blocks,
            weights,
            scales: packed_scales,
        }
    }

    /// Quantizes a `[outputs, depth]` tensor (see [`Q8Matrix::quantize`]).
    pub(super) fn from_tensor(rows: &Tensor) -> candle_core::Result<Option<Self>> {
        let (outputs, depth) = rows.dims2()?;
        with_f32_contents(rows, |values| Self::quantize(values, outputs, depth))
    }

    /// Bytes of packed weights and scales.
    pub(super) fn bytes(&self) -> usize {
        self.weights.len() + 2 * self.scales.len()
    }

    pub(super) fn depth(&self) -> usize {
        self.blocks * BLOCK
    }

    fn panels(&self) -> usize {
        self.outputs.div_ceil(PANEL)
    }

    fn panel_weights(&self, panel: usize) -> &[u8] {
        let len = self.blocks * PANEL_BLOCK_BYTES;
        &self.weights[panel * len..][..len]
    }

    fn panel_scales(&self, panel: usize) -> &[u16] {
        let len = self.blocks * PANEL;
        &self.scales[panel * len..][..len]
    }

    /// `x @ self^T + bias`, then `activation`, for `x` `[rows, depth]` (any float tensor on the
    /// CPU); returns `[rows, outputs]` f32.
    pub(super) fn forward(
        &self,
        x: &Tensor,
        bias: Option<&[f32]>,
        activation: Activation,
    ) -> candle_core::Result<Tensor> {
        let (rows, depth) = x.dims2()?;
        if depth != self.depth() {
            candle_core::bail!("q8 matmul: input width {depth}, weights {}", self.depth());
        }
        let out = with_f32_contents(x, |xs| self.product(xs, bias, activation))?;
        Tensor::from_vec(out, (rows, self.outputs), &Device::Cpu)
    }

    /// `xs @ self^T + bias`, then `activation`, for the rows of `xs` (`depth` wide each);
    /// returns them `outputs` wide.
    pub(super) fn product(
        &self,
        xs: &[f32],
        bias: Option<&[f32]>,
        activation: Activation,
    ) -> Vec<f32> {
        let rows = xs.len() / self.depth();
        let activations = Q8Rows::quantize(xs, rows, self.blocks);
        // Not zeroed first: the product writes every element (a 32 x 51694 head output is
        // 6.6 MB of memset per step otherwise).
        let len = rows * self.outputs;
        let mut out = Vec::with_capacity(len);
        let spare = &mut out.spare_capacity_mut()[..len];
        self.matmul(&activations, bias, activation, Isa::detect(), spare);
        // SAFETY: `matmul` has written all `len` elements.
        unsafe { out.set_len(len) };
        out
    }

    /// Writes `activations @ self^T (+ bias)` through `activation` into every element of `out`
    /// `[rows, outputs]`, panels shared out over candle's CPU threads.
    fn matmul(
        &self,
        activations: &Q8Rows,
        bias: Option<&[f32]>,
        activation: Activation,
        isa: Isa,
        out: &mut [MaybeUninit<f32>],
    ) {
        assert_eq!(activations.blocks, self.blocks);
        assert_eq!(out.len(), activations.rows * self.outputs);
        if let Some(bias) = bias {
            assert_eq!(bias.len(), self.outputs);
        }
        let output = OutputPtr(out.as_mut_ptr().cast());
        let job = PanelJob {
            weights: self,
            activations,
            bias,
            activation,
            output: &output,
        };
        let run = |panels: std::ops::Range<usize>| {
            for panel in panels {
                job.run(panel, isa);
            }
        };
        // One thread for a product too small to be worth waking the others.
        if activations.rows * self.outputs * self.blocks < 1 << 14 || !parallel::may_fan_out() {
            run(0..self.panels());
        } else {
            candle_core::utils::barrier_pool().execute_chunked(self.panels(), run);
        }
    }
}

/// The output buffer, written by several threads at once, each in its own columns.
struct OutputPtr(*mut f32);
// SAFETY: the threads write disjoint elements (see `PanelJob::store`) and the buffer outlives them.
unsafe impl Sync for OutputPtr {}

/// One product, as seen by the microkernels: all of it but the panel being computed.
struct PanelJob<'a> {
    weights: &'a Q8Matrix,
    activations: &'a Q8Rows,
    bias: Option<&'a [f32]>,
    activation: Activation,
    output: &'a OutputPtr,
}

impl PanelJob<'_> {
    fn run(&self, panel: usize, isa: Isa) {
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::detect` / `all_available` only hand out ISAs the CPU has.
            Isa::Avx512Vnni => unsafe { avx512::panel(self, panel) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx512Bw => unsafe { avx512bw::panel(self, panel) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { avx2::panel(self, panel) },
            _ => scalar::panel(self, panel),
        }
    }

    /// Stores the tile of rows `row..row + R` and the columns of `panel`: bias, activation, and
    /// only the columns the matrix has.
    #[inline(always)]
    fn store<const R: usize>(&self, tile: &mut [[f32; PANEL]; R], row: usize, panel: usize) {
        let outputs = self.weights.outputs;
        let first = panel * PANEL;
        let width = PANEL.min(outputs - first);
        for (r, values) in tile.iter_mut().enumerate() {
            let values = &mut values[..width];
            if let Some(bias) = self.bias {
                for (v, b) in values.iter_mut().zip(&bias[first..first + width]) {
                    *v += b;
                }
            }
            if self.activation == Activation::Gelu {
                gelu_in_place(values);
            }
            // SAFETY: row < rows and first + width <= outputs, so this stays inside the
            // `rows * outputs` buffer; only this panel's job writes these columns.
            unsafe {
                let dst = self.output.0.add((row + r) * outputs + first);
                std::ptr::copy_nonoverlapping(values.as_ptr(), dst, width);
            }
        }
    }
}

impl Q8Rows {
    /// Quantizes `xs` `[rows, blocks * 32]` block by block, with the vector units where the CPU
    /// has them (the same bytes as the portable code: tested).
    fn quantize(xs: &[f32], rows: usize, blocks: usize) -> Self {
        Self::quantize_on(xs, rows, blocks, Isa::detect())
    }

    fn quantize_on(xs: &[f32], rows: usize, blocks: usize, isa: Isa) -> Self {
        let depth = blocks * BLOCK;
        assert_eq!(xs.len(), rows * depth);
        let mut quantized = Self {
            rows,
            blocks,
            values: vec![0i8; rows * depth],
            scales: vec![0f32; rows * blocks],
            offsets: vec![0i32; rows * blocks],
        };
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::detect` / `all_available` only hand out ISAs the CPU has, and both
            // AVX-512 ones include F and BW.
            Isa::Avx512Vnni | Isa::Avx512Bw => unsafe { avx512bw::quantize(xs, &mut quantized) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { avx2::quantize(xs, &mut quantized) },
            _ => quantized.quantize_portably(xs),
        }
        quantized
    }

    fn quantize_portably(&mut self, xs: &[f32]) {
        for (i, (block, out)) in xs
            .chunks_exact(BLOCK)
            .zip(self.values.chunks_exact_mut(BLOCK))
            .enumerate()
        {
            let (scale, q) = quantize_block(block);
            out.copy_from_slice(&q);
            self.scales[i] = scale;
            self.offsets[i] = -WEIGHT_OFFSET * q.iter().map(|&v| v as i32).sum::<i32>();
        }
    }

    /// The pieces a vector quantizer fills: the blocks' values, scales and offsets.
    fn parts_mut(&mut self) -> (&mut [i8], &mut [f32], &mut [i32]) {
        (&mut self.values, &mut self.scales, &mut self.offsets)
    }

    /// The 32 quantized values of block `block` of row `row`.
    #[inline(always)]
    fn block_values(&self, row: usize, block: usize) -> &[i8] {
        &self.values[(row * self.blocks + block) * BLOCK..][..BLOCK]
    }

    /// Values `4 * group..4 * group + 4` of a block as the bytes of one 32-bit lane.
    #[inline(always)]
    fn group_lane(&self, row: usize, block: usize, group: usize) -> i32 {
        let four = &self.block_values(row, block)[group * GROUP..][..GROUP];
        i32::from_le_bytes([four[0] as u8, four[1] as u8, four[2] as u8, four[3] as u8])
    }

    #[inline(always)]
    fn scale(&self, row: usize, block: usize) -> f32 {
        self.scales[row * self.blocks + block]
    }

    #[inline(always)]
    fn offset(&self, row: usize, block: usize) -> i32 {
        self.offsets[row * self.blocks + block]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_values(len: usize, seed: u64) -> Vec<i8> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..len).map(|_| rng.random_range(-127..=127)).collect()
    }

    fn random_floats(len: usize, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..len).map(|_| rng.random_range(-2.0..2.0)).collect()
    }

    /// `matmul` into a buffer of NaNs, so that an element it missed shows.
    fn product(
        matrix: &Q8Matrix,
        activations: &Q8Rows,
        bias: Option<&[f32]>,
        activation: Activation,
        isa: Isa,
    ) -> Vec<f32> {
        let mut out = vec![MaybeUninit::new(f32::NAN); activations.rows * matrix.outputs];
        matrix.matmul(activations, bias, activation, isa, &mut out);
        // SAFETY: every element was initialised (with NaN, then by `matmul`).
        out.into_iter()
            .map(|x| unsafe { x.assume_init() })
            .collect()
    }

    /// Activation rows with the given values and every scale 1.
    fn unit_rows(values: Vec<i8>, rows: usize, blocks: usize) -> Q8Rows {
        let offsets = values
            .chunks_exact(BLOCK)
            .map(|b| -WEIGHT_OFFSET * b.iter().map(|&v| v as i32).sum::<i32>())
            .collect();
        Q8Rows {
            rows,
            blocks,
            values,
            scales: vec![1.0; rows * blocks],
            offsets,
        }
    }

    /// With unit scales every output is a sum of integer dot products small enough to be exact
    /// in f32, so each kernel must give exactly the integer result.
    /// Every row of `activations` times every row of `weights` (`outputs` rows), in integers.
    fn integer_products(activations: &Q8Rows, weights: &[i8], outputs: usize) -> Vec<f32> {
        let depth = activations.blocks * BLOCK;
        (0..activations.rows * outputs)
            .map(|i| {
                let (r, o) = (i / outputs, i % outputs);
                let a = &activations.values[r * depth..][..depth];
                let w = &weights[o * depth..][..depth];
                a.iter()
                    .zip(w)
                    .map(|(&x, &y)| x as i32 * y as i32)
                    .sum::<i32>() as f32
            })
            .collect()
    }

    #[test]
    fn every_kernel_gives_the_exact_integer_products() {
        // Row counts that leave tiles of every height (1 to 4 rows) after the whole tiles.
        for (rows, outputs, blocks) in [
            (1, 1, 1),
            (2, 45, 3),
            (3, 31, 2),
            (8, 33, 3),
            (33, 100, 1),
            (5, 64, 4),
            (6, 32, 2),
        ] {
            let depth = blocks * BLOCK;
            let weights = random_values(outputs * depth, 1);
            let matrix = Q8Matrix::pack(&weights, &vec![1.0; outputs * blocks], outputs, blocks);
            let activations = unit_rows(random_values(rows * depth, 2), rows, blocks);
            let expected = integer_products(&activations, &weights, outputs);
            for isa in Isa::all_available() {
                let out = product(&matrix, &activations, None, Activation::Identity, isa);
                assert_eq!(out, expected, "{isa:?} rows {rows} outputs {outputs}");
            }
        }
    }

    #[test]
    fn every_isa_quantizes_activations_to_the_same_bytes() {
        let blocks = 6;
        let mut xs = random_floats(5 * blocks * BLOCK, 3);
        // A block of zeros, one of denormals, one with a single large value, one of ties (its
        // largest value 127 makes the scale 1, so the half-integers round to even).
        xs[..BLOCK].fill(0.0);
        xs[BLOCK..2 * BLOCK].iter_mut().for_each(|x| *x *= 1e-39);
        xs[2 * BLOCK + 7] = 3.0e5;
        xs[3 * BLOCK..4 * BLOCK]
            .iter_mut()
            .enumerate()
            .for_each(|(i, x)| *x = i as f32 - 15.5);
        xs[3 * BLOCK] = 127.0;
        xs[4 * BLOCK + 3] = -0.0;
        let reference = Q8Rows::quantize_on(&xs, 5, blocks, Isa::Scalar);
        for isa in Isa::all_available() {
            let got = Q8Rows::quantize_on(&xs, 5, blocks, isa);
            assert_eq!(got.values, reference.values, "{isa:?}");
            assert_eq!(
                got.scales.iter().map(|s| s.to_bits()).collect::<Vec<_>>(),
                reference
                    .scales
                    .iter()
                    .map(|s| s.to_bits())
                    .collect::<Vec<_>>(),
                "{isa:?}"
            );
            assert_eq!(got.offsets, reference.offsets, "{isa:?}");
        }
    }

    #[test]
    fn the_largest_bytes_do_not_saturate_any_kernel() {
        // Pairs of 127 x 127 (and -127 x -127) are where 16-bit intermediate sums would clip.
        let (rows, outputs, blocks) = (5, 40, 2);
        let depth = blocks * BLOCK;
        let weights: Vec<i8> = (0..outputs * depth)
            .map(|i| if (i / 7) % 2 == 0 { 127 } else { -127 })
            .collect();
        let matrix = Q8Matrix::pack(&weights, &vec![1.0; outputs * blocks], outputs, blocks);
        let values: Vec<i8> = (0..rows * depth)
            .map(|i| if (i / 5) % 2 == 0 { 127 } else { -127 })
            .collect();
        let activations = unit_rows(values, rows, blocks);
        let expected = integer_products(&activations, &weights, outputs);
        for isa in Isa::all_available() {
            let out = product(&matrix, &activations, None, Activation::Identity, isa);
            assert_eq!(out, expected, "{isa:?}");
        }
    }

    #[test]
    fn every_kernel_gives_the_same_bits_as_the_scalar_one() {
        for (rows, outputs, depth) in [
            (1, 70, 64),
            (2, 40, 192),
            (3, 33, 96),
            (8, 32, 768),
            (33, 45, 128),
        ] {
            let matrix =
                Q8Matrix::quantize(&random_floats(outputs * depth, 3), outputs, depth).unwrap();
            let x = random_floats(rows * depth, 4);
            let activations = Q8Rows::quantize(&x, rows, depth / BLOCK);
            let bias = random_floats(outputs, 5);
            let bias = Some(bias.as_slice());
            let expected = product(&matrix, &activations, bias, Activation::Gelu, Isa::Scalar);
            assert!(expected.iter().all(|x| x.is_finite()));
            for isa in Isa::all_available() {
                let out = product(&matrix, &activations, bias, Activation::Gelu, isa);
                let same = out
                    .iter()
                    .zip(&expected)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "{isa:?} rows {rows} outputs {outputs} depth {depth}");
            }
        }
    }

    #[test]
    fn the_product_follows_the_float_product() {
        let (rows, outputs, depth) = (5, 40, 256);
        let w = random_floats(outputs * depth, 6);
        let x = random_floats(rows * depth, 7);
        let matrix = Q8Matrix::quantize(&w, outputs, depth).unwrap();
        let input = Tensor::from_vec(x.clone(), (rows, depth), &Device::Cpu).unwrap();
        let got = matrix
            .forward(&input, None, Activation::Identity)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        for (r, got_row) in got.iter().enumerate() {
            for (o, &g) in got_row.iter().enumerate() {
                let exact: f32 = (0..depth)
                    .map(|i| x[r * depth + i] * w[o * depth + i])
                    .sum();
                // Two 8-bit roundings of values up to 2 over 256 terms: ~1 % of the sum's scale.
                assert!(
                    (g - exact).abs() < 0.02 * (depth as f32).sqrt() * 2.0,
                    "{g} vs {exact}"
                );
            }
        }
    }

    #[test]
    fn widths_that_are_not_whole_blocks_are_refused() {
        assert!(Q8Matrix::quantize(&[0.0; 40], 1, 40).is_none());
        assert!(Q8Matrix::quantize(&[0.0; 64], 1, 64).is_some());
    }

    #[test]
    fn quantized_blocks_round_to_the_nearest_step() {
        let xs: Vec<f32> = (0..BLOCK).map(|i| i as f32 - 15.5).collect();
        let (scale, q) = quantize_block(&xs);
        assert_eq!(scale, 15.5 / 127.0);
        for (&x, &v) in xs.iter().zip(&q) {
            assert!((v as f32 * scale - x).abs() <= scale / 2.0 + 1e-6);
        }
        assert_eq!(quantize_block(&[0.0; BLOCK]), (0.0, [0; BLOCK]));
    }

    /// Candle's q8_0 `QMatMul` against this product on the dense shapes of a GPT-2 small decode
    /// step, interleaved in one process so that a busy machine slows both alike; prints the
    /// fastest of several runs of each. `cargo test --release -p motionglot-core --lib
    /// int8_against_candle -- --ignored --nocapture`
    #[test]
    #[ignore = "timing, not a check"]
    fn int8_against_candle() {
        use candle_core::quantized::{GgmlDType, QMatMul, QTensor};
        use candle_core::Module;
        use std::time::Instant;
        // (outputs, depth, layers using it): qkv, attention out, MLP in, MLP out, LM head.
        let shapes = [
            (2304, 768, 12),
            (768, 768, 12),
            (3072, 768, 12),
            (768, 3072, 12),
        ];
        let shapes = shapes.into_iter().chain([(51694, 768, 1)]);
        let fastest = |f: &dyn Fn()| {
            (0..9)
                .map(|_| {
                    let start = Instant::now();
                    f();
                    start.elapsed().as_secs_f64() * 1e3
                })
                .fold(f64::INFINITY, f64::min)
        };
        let mut step = std::collections::BTreeMap::<usize, (f64, f64)>::new();
        for (outputs, depth, layers) in shapes {
            let w = random_floats(outputs * depth, 8);
            let wt = Tensor::from_vec(w.clone(), (outputs, depth), &Device::Cpu).unwrap();
            let candle =
                QMatMul::from_qtensor(QTensor::quantize(&wt, GgmlDType::Q8_0).unwrap()).unwrap();
            let ours = Q8Matrix::quantize(&w, outputs, depth).unwrap();
            for rows in [1, 8, 32] {
                let x =
                    Tensor::from_vec(random_floats(rows * depth, 9), (rows, depth), &Device::Cpu)
                        .unwrap();
                let theirs = fastest(&|| drop(candle.forward(&x).unwrap()));
                let mine = fastest(&|| drop(ours.forward(&x, None, Activation::Identity).unwrap()));
                println!("{outputs}x{depth} rows {rows}: candle {theirs:.3} ms, int8 {mine:.3} ms");
                let total = step.entry(rows).or_default();
                total.0 += theirs * layers as f64;
                total.1 += mine * layers as f64;
            }
        }
        for (rows, (theirs, mine)) in step {
            println!("one step, batch {rows}: candle {theirs:.1} ms, int8 {mine:.1} ms");
        }
    }
}
