//! Reading T2M-GPT checkpoints (`.pth` pickles or `.safetensors`) and checking every tensor
//! against the config before a model is built from them.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use candle_core::{Device, Tensor};

use super::{Result, VqVaeConfig, VqVaeError};

/// Prefix T2M-GPT puts before every key of its state dict.
const CHECKPOINT_PREFIX: &str = "vqvae.";

/// The VQ-VAE tensors of the checkpoint at `path`, without the `vqvae.` prefix and checked
/// against `cfg`.
pub(super) fn read_checked(path: &Path, cfg: &VqVaeConfig) -> Result<HashMap<String, Tensor>> {
    let tensors = strip_prefix(read_checkpoint(path)?);
    check_tensors(&tensors, cfg)?;
    Ok(tensors)
}

fn read_checkpoint(path: &Path) -> Result<HashMap<String, Tensor>> {
    let wrap = |source| VqVaeError::Checkpoint {
        path: path.to_path_buf(),
        source,
    };
    match path.extension().and_then(|e| e.to_str()) {
        Some("safetensors") => candle_core::safetensors::load(path, &Device::Cpu).map_err(wrap),
        Some("pth" | "pt") => read_pth(path).map_err(wrap),
        _ => Err(VqVaeError::UnsupportedCheckpoint(path.to_path_buf())),
    }
}

/// T2M-GPT saves `{'net': state_dict}`; other tools save the state dict alone, so fall back
/// to the top level when there is no `net` entry.
fn read_pth(path: &Path) -> candle_core::Result<HashMap<String, Tensor>> {
    let tensors = match candle_core::pickle::read_all_with_key(path, Some("net")) {
        Ok(tensors) => tensors,
        Err(err) => match candle_core::pickle::read_all(path) {
            Ok(tensors) if !tensors.is_empty() => tensors,
            _ => return Err(err),
        },
    };
    Ok(tensors.into_iter().collect())
}

/// Drops the `vqvae.` prefix when the checkpoint uses it, along with anything outside the
/// VQ-VAE (a full MotionGlot or T2M-GPT checkpoint may hold other modules).
fn strip_prefix(tensors: HashMap<String, Tensor>) -> HashMap<String, Tensor> {
    if !tensors.keys().any(|k| k.starts_with(CHECKPOINT_PREFIX)) {
        return tensors;
    }
    tensors
        .into_iter()
        .filter_map(|(k, v)| Some((k.strip_prefix(CHECKPOINT_PREFIX)?.to_string(), v)))
        .collect()
}

/// Names the first tensor that is missing or misshaped, then any extra encoder/decoder
/// tensor: extra layers mean `depth` or `down_t` disagree with the checkpoint, which would
/// otherwise load silently with the wrong dilations.
fn check_tensors(tensors: &HashMap<String, Tensor>, cfg: &VqVaeConfig) -> Result<()> {
    let specs = cfg.tensor_shapes();
    for (name, expected) in &specs {
        let tensor = tensors
            .get(name)
            .ok_or_else(|| VqVaeError::MissingTensor { name: name.clone() })?;
        if tensor.dims() != expected.as_slice() {
            return Err(VqVaeError::ShapeMismatch {
                name: name.clone(),
                expected: expected.clone(),
                got: tensor.dims().to_vec(),
            });
        }
    }
    let known: HashSet<&str> = specs.iter().map(|(name, _)| name.as_str()).collect();
    let mut extra: Vec<&String> = tensors
        .keys()
        .filter(|k| k.starts_with("encoder.") || k.starts_with("decoder."))
        .filter(|k| !known.contains(k.as_str()))
        .collect();
    extra.sort();
    extra.first().map_or(Ok(()), |name| {
        Err(VqVaeError::UnexpectedTensor {
            name: name.to_string(),
        })
    })
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::model::vqvae::testing::{human_config, load_fixture, max_abs_diff, Fixture, TOL};
    use crate::model::vqvae::VqVae;
    use crate::test_support::fixtures_dir;

    fn human_checkpoint_tensors(dir: &Path) -> Result<HashMap<String, Tensor>> {
        Ok(candle_core::safetensors::load(
            dir.join("t2mgpt_vqvae_human_small.safetensors"),
            &Device::Cpu,
        )?)
    }

    fn write_safetensors(tensors: &HashMap<String, Tensor>) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ckpt.safetensors");
        candle_core::safetensors::save(tensors, &path).unwrap();
        (dir, path)
    }

    #[test]
    fn unprefixed_checkpoint_loads_the_same() -> Result<()> {
        let Some(dir) = fixtures_dir() else {
            return Ok(());
        };
        let stripped = strip_prefix(human_checkpoint_tensors(&dir)?);
        let (_tmp, path) = write_safetensors(&stripped);
        let Fixture { io, .. } = load_fixture(&dir, "human", "safetensors")?;
        let model = VqVae::from_checkpoint(&path, &human_config(), &Device::Cpu)?;
        let decoded = model.decode(&io["decode_codes"].unsqueeze(0)?)?;
        assert!(max_abs_diff(&decoded, &io["decode_output"])? < TOL);
        Ok(())
    }

    #[test]
    fn checkpoint_problems_name_the_tensor() -> Result<()> {
        let Some(dir) = fixtures_dir() else {
            return Ok(());
        };
        let pth = dir.join("t2mgpt_vqvae_human_small.pth");
        let robot = VqVaeConfig::from_arch_json(dir.join("t2mgpt_vqvae_robot_small.arch.json"))?;
        match VqVae::from_checkpoint(&pth, &robot, &Device::Cpu) {
            Err(VqVaeError::ShapeMismatch {
                name,
                expected,
                got,
            }) => {
                assert_eq!(name, "encoder.model.0.weight");
                assert_eq!((expected, got), (vec![24, 3, 3], vec![24, 263, 3]));
            }
            other => panic!("expected a shape mismatch, got {other:?}"),
        }

        let shallow = VqVaeConfig {
            depth: 2,
            ..human_config()
        };
        match VqVae::from_checkpoint(&pth, &shallow, &Device::Cpu) {
            Err(VqVaeError::UnexpectedTensor { name }) => {
                assert_eq!(name, "decoder.model.2.0.model.2.conv1.bias")
            }
            other => panic!("expected an unexpected tensor, got {other:?}"),
        }

        let mut tensors = human_checkpoint_tensors(&dir)?;
        tensors.remove("vqvae.decoder.model.3.2.weight");
        let (_tmp, path) = write_safetensors(&tensors);
        match VqVae::from_checkpoint(&path, &human_config(), &Device::Cpu) {
            Err(VqVaeError::MissingTensor { name }) => assert_eq!(name, "decoder.model.3.2.weight"),
            other => panic!("expected a missing tensor, got {other:?}"),
        }

        assert!(matches!(
            VqVae::from_checkpoint(dir.join("README.md"), &human_config(), &Device::Cpu),
            Err(VqVaeError::UnsupportedCheckpoint(_))
        ));
        Ok(())
    }
}
