//! Growing a trained GPT-2 deeper without changing what it computes, so that a larger model
//! starts where the smaller one's training left off instead of from scratch.
//!
//! Every layer of the source is followed by copies of itself whose two output projections
//! (`attn.c_proj`, `mlp.c_proj`, weights and biases) are zero: such a block adds nothing to
//! the residual stream, so the grown model's logits are the source's. The copies' other
//! weights already read the features of their depth; at first only the zero projections get
//! gradients (the block's activations times the residual's), and once they are not zero the
//! rest of the copy learns too.

use std::collections::HashMap;

use candle_core::Tensor;
use motionglot_core::model::gpt2::Config;

use super::fast_gpt::Layout;

/// The suffixes of a block's output projections, zero in an inserted copy.
const OUTPUT_PROJECTIONS: [&str; 4] = [
    "attn.c_proj.weight",
    "attn.c_proj.bias",
    "mlp.c_proj.weight",
    "mlp.c_proj.bias",
];

/// Which source layer each layer of an `n_layer` model copies, and whether it is the
/// source layer itself (true) or an inserted copy: layers are spread as evenly as they go,
/// the first source layers getting the extra copies.
pub fn layer_sources(source_layers: usize, n_layer: usize) -> Vec<(usize, bool)> {
    let (each, extra) = (n_layer / source_layers, n_layer % source_layers);
    (0..source_layers)
        .flat_map(|i| {
            let copies = each + usize::from(i < extra);
            (0..copies).map(move |k| (i, k == 0))
        })
        .collect()
}

/// `tensors` of the model `cfg` grown to `n_layer` layers (see the module), with the grown
/// model's config.
pub fn deepen(
    tensors: &HashMap<String, Tensor>,
    cfg: &Config,
    n_layer: usize,
) -> anyhow::Result<(HashMap<String, Tensor>, Config)> {
    if n_layer < cfg.n_layer {
        anyhow::bail!(
            "--n-layer {n_layer} is below the checkpoint's {} layers (growing only adds layers)",
            cfg.n_layer
        );
    }
    let source_layout = Layout::new(cfg)?;
    let source = source_layout.flatten(tensors, "the checkpoint")?;
    let grown_cfg = Config {
        n_layer,
        ..cfg.clone()
    };
    let grown_layout = Layout::new(&grown_cfg)?;
    let mut grown = vec![0f32; grown_layout.len()];
    let copy = |grown: &mut [f32], to: &str, from: &str| -> anyhow::Result<()> {
        let (t, f) = (
            grown_layout
                .entry(to)
                .ok_or_else(|| anyhow::anyhow!("no tensor {to}"))?,
            source_layout
                .entry(from)
                .ok_or_else(|| anyhow::anyhow!("no tensor {from}"))?,
        );
        grown[t.range()].copy_from_slice(&source[f.range()]);
        Ok(())
    };
    for entry in grown_layout.entries_by_name() {
        if !entry.name.starts_with("h.") {
            copy(&mut grown, &entry.name, &entry.name)?;
        }
    }
    for (layer, (from, original)) in layer_sources(cfg.n_layer, n_layer).into_iter().enumerate() {
        let prefix = format!("h.{layer}.");
        for entry in grown_layout.entries_by_name() {
            let Some(suffix) = entry.name.strip_prefix(&prefix) else {
                continue;
            };
            if original || !OUTPUT_PROJECTIONS.contains(&suffix) {
                copy(&mut grown, &entry.name, &format!("h.{from}.{suffix}"))?;
            }
        }
    }
    Ok((grown_layout.tensors(&grown)?, grown_cfg))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::fast_gpt::{Batch, FastGpt};
    use crate::train::{init_values, Init};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn layers_are_spread_evenly_over_the_source() {
        assert_eq!(
            layer_sources(2, 5),
            vec![(0, true), (0, false), (0, false), (1, true), (1, false)]
        );
        assert_eq!(
            layer_sources(4, 4),
            (0..4).map(|i| (i, true)).collect::<Vec<_>>()
        );
    }

    fn random_model(cfg: &Config) -> HashMap<String, Tensor> {
        let layout = Layout::new(cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let params = init_values(Init::Normal(0.3), layout.len(), &mut rng);
        layout.tensors(&params).unwrap()
    }

    fn loss(cfg: &Config, tensors: &HashMap<String, Tensor>) -> f32 {
        let layout = Layout::new(cfg).unwrap();
        let params = layout.flatten(tensors, "test").unwrap();
        let batch = Batch {
            size: 2,
            time: 5,
            inputs: vec![1, 5, 9, 3, 7, 2, 30, 4, 4, 0],
            targets: vec![4, 11, 0, 30, 8, 13, 6, 22, 1, 2],
            scored: vec![true; 10],
        };
        FastGpt::new(layout, params, 1)
            .unwrap()
            .loss(&batch)
            .unwrap()
    }

    #[test]
    fn a_deepened_model_computes_what_its_source_did() {
        let cfg = Config::with_shape(31, 16, 16, 2, 2);
        let source = random_model(&cfg);
        let (grown, grown_cfg) = deepen(&source, &cfg, 5).unwrap();
        assert_eq!(grown_cfg.n_layer, 5);
        let (before, after) = (loss(&cfg, &source), loss(&grown_cfg, &grown));
        assert!((before - after).abs() < 1e-5, "{before} vs {after}");
        let values = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // Layer 2 is a copy of source layer 0: its input weights are, its outputs are zero.
        assert_eq!(
            values(&grown["h.2.attn.c_attn.weight"]),
            values(&source["h.0.attn.c_attn.weight"])
        );
        assert!(values(&grown["h.2.mlp.c_proj.weight"])
            .iter()
            .all(|&v| v == 0.0));
        assert_eq!(
            values(&grown["h.3.mlp.c_proj.weight"]),
            values(&source["h.1.mlp.c_proj.weight"])
        );
        // A zero-projection copy is what keeps the output: with the copies' projections
        // taken from their source, the loss moves.
        let mut altered = grown.clone();
        altered.insert(
            "h.1.mlp.c_proj.weight".into(),
            source["h.0.mlp.c_proj.weight"].clone(),
        );
        assert!((loss(&grown_cfg, &altered) - before).abs() > 1e-4);
    }

    /// The served model (candle, with its KV cache) agrees: the same logits at every position.
    #[test]
    fn the_served_model_reads_a_deepened_model_as_its_source() {
        use motionglot_core::model::gpt2::{Gpt2, Outputs, SequenceStep};
        let logits = |cfg: &Config, tensors: &HashMap<String, Tensor>| {
            let vb = candle_nn::VarBuilder::from_tensors(
                tensors.clone(),
                candle_core::DType::F32,
                &candle_core::Device::Cpu,
            );
            let model = Gpt2::load(vb, cfg).unwrap();
            let mut cache = model.new_cache();
            let tokens = [3u32, 17, 8, 29, 0, 12];
            let mut steps = [SequenceStep {
                cache: &mut cache,
                tokens: &tokens,
            }];
            let hidden = model.forward(&mut steps, Outputs::AllPositions).unwrap();
            let values = model.logits(&hidden).unwrap().flatten_all().unwrap();
            values.to_vec1::<f32>().unwrap()
        };
        let cfg = Config::with_shape(31, 16, 16, 2, 2);
        let source = random_model(&cfg);
        let (grown, grown_cfg) = deepen(&source, &cfg, 4).unwrap();
        let (before, after) = (logits(&cfg, &source), logits(&grown_cfg, &grown));
        let worst = before
            .iter()
            .zip(&after)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(worst < 1e-5, "{worst}");
    }

    #[test]
    fn growing_never_removes_layers() {
        let cfg = Config::with_shape(31, 16, 16, 3, 2);
        assert!(deepen(&random_model(&cfg), &cfg, 2).is_err());
    }
}
