//! The decoder's exact receptive field: which tokens each decoded frame depends on, as
//! streaming needs it to know when frames are final.

use std::ops::RangeInclusive;

use super::{Result, VqVaeConfig};

/// A closed interval of positions at some layer of the decoder.
#[derive(Debug, Clone, Copy)]
struct Span {
    lo: i64,
    hi: i64,
}

impl Span {
    /// Inputs read by a stride-1 conv (kernel 3, padding = dilation) over this span.
    fn through_conv(self, dilation: i64) -> Self {
        Self {
            lo: self.lo - dilation,
            hi: self.hi + dilation,
        }
    }

    /// A residual block reads its input directly and through conv1 (dilated) then conv2
    /// (kernel 1); the union is the dilated span.
    fn through_res_stack(self, dilations: &[usize]) -> Self {
        dilations
            .iter()
            .fold(self, |span, &d| span.through_conv(d as i64))
    }

    /// Output position `t` of a nearest x2 upsampling reads input `floor(t / 2)`.
    fn through_upsample2(self) -> Self {
        Self {
            lo: self.lo.div_euclid(2),
            hi: self.hi.div_euclid(2),
        }
    }
}

/// The decoder's receptive field in tokens.
///
/// In a decoded sequence the `frames_per_token` output frames of token `j` depend on exactly
/// the tokens `j - left ..= j + right`: no other token can change any of them, and each of
/// those tokens is connected to at least one of them (a particular input can still hide a
/// dependence when every ReLU on the connecting paths happens to be off). Per frame the
/// window is narrower and is given by [`DecoderReach::tokens_for_frame`]. Near the ends of a
/// sequence the window is clipped, and the decoder's zero padding stands in for the missing
/// tokens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecoderReach {
    pub left: usize,
    pub right: usize,
    frames_per_token: usize,
    /// For frame `fpt * j + r`, the window is `j - behind[r] ..= j + ahead[r]`.
    behind: Vec<usize>,
    ahead: Vec<usize>,
}

impl DecoderReach {
    /// Propagates each output frame's dependency interval back through the decoder layers.
    pub fn new(cfg: &VqVaeConfig) -> Result<Self> {
        cfg.validate()?;
        let fpt = cfg.frames_per_token();
        let dilations = cfg.dilations();
        let spans: Vec<Span> = (0..fpt)
            .map(|r| decoder_input_span(r as i64, cfg.down_t, &dilations))
            .collect();
        // Frames r < fpt belong to token 0, so the offsets are relative to it; the direct path
        // through every layer keeps token 0 inside the window, hence lo <= 0 <= hi.
        let behind: Vec<usize> = spans.iter().map(|s| (-s.lo).max(0) as usize).collect();
        let ahead: Vec<usize> = spans.iter().map(|s| s.hi.max(0) as usize).collect();
        Ok(Self {
            left: behind.iter().copied().max().unwrap_or(0),
            right: ahead.iter().copied().max().unwrap_or(0),
            frames_per_token: fpt,
            behind,
            ahead,
        })
    }

    pub fn frames_per_token(&self) -> usize {
        self.frames_per_token
    }

    /// Tokens that output frame `frame` depends on (the start clipped at token 0; the end is
    /// not clipped, as the sequence length is not known here).
    pub fn tokens_for_frame(&self, frame: usize) -> RangeInclusive<usize> {
        let (token, phase) = (frame / self.frames_per_token, frame % self.frames_per_token);
        token.saturating_sub(self.behind[phase])..=token.saturating_add(self.ahead[phase])
    }

    /// Number of leading frames that no later code can change once `n_codes` codes are known.
    /// Both window ends grow monotonically with the frame index, so the final frames always
    /// form a prefix.
    pub fn frames_final_after(&self, n_codes: usize) -> usize {
        self.ahead.iter().map(|&a| n_codes.saturating_sub(a)).sum()
    }
}

/// Dependency span, in tokens, of output frame `frame`, walking the decoder backwards.
fn decoder_input_span(frame: i64, down_t: usize, dilations: &[usize]) -> Span {
    let mut span = Span {
        lo: frame,
        hi: frame,
    };
    // Output conv, then the conv before the last ReLU.
    span = span.through_conv(1).through_conv(1);
    for _ in 0..down_t {
        span = span
            .through_conv(1)
            .through_upsample2()
            .through_res_stack(dilations);
    }
    span.through_conv(1)
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;
    use crate::model::vqvae::testing::{
        human_config, load_fixture, pseudo_random_codes, random_model,
    };
    use crate::model::vqvae::VqVae;
    use crate::test_support::fixtures_dir;

    #[test]
    fn reach_numbers() -> Result<()> {
        for cfg in [human_config(), VqVaeConfig::t2m_gpt_humanml3d()] {
            let reach = DecoderReach::new(&cfg)?;
            assert_eq!((reach.left, reach.right), (22, 22));
            assert_eq!(reach.behind, vec![22, 22, 22, 21]);
            assert_eq!(reach.ahead, vec![21, 22, 22, 22]);
            assert_eq!(reach.frames_final_after(21), 0);
            assert_eq!(reach.frames_final_after(22), 1);
            assert_eq!(reach.frames_final_after(30), 4 * 30 - 87);
        }
        let shallow = VqVaeConfig {
            depth: 1,
            down_t: 1,
            ..human_config()
        };
        let reach = DecoderReach::new(&shallow)?;
        assert_eq!((reach.left, reach.right), (4, 4));
        Ok(())
    }

    /// Changes each listed code in turn. No frame outside a window may move (bit for bit),
    /// and every (phase, token offset) pair of every window must move in at least one trial:
    /// a single trial can miss one when all ReLUs on the only path happen to be off.
    fn assert_reach_is_exact(model: &VqVae, codes: &[u32], perturbed: &[usize]) -> Result<()> {
        let (reach, fpt) = (model.reach(), model.frames_per_token());
        let nb_code = model.config().nb_code as u32;
        let base = model.decode_codes(codes)?;
        let mut witnessed = HashSet::new();
        for &j in perturbed {
            let mut changed = codes.to_vec();
            changed[j] = (codes[j] + 1) % nb_code;
            let diff = (model.decode_codes(&changed)? - &base)?
                .abs()?
                .max(1)?
                .to_vec1::<f32>()?;
            for (frame, _) in diff.iter().enumerate().filter(|(_, d)| **d > 0.0) {
                let window = reach.tokens_for_frame(frame);
                assert!(
                    window.contains(&j),
                    "code {j} moved frame {frame}, window {window:?}"
                );
                witnessed.insert((frame % fpt, j as i64 - (frame / fpt) as i64));
            }
        }
        for phase in 0..fpt {
            let (behind, ahead) = (reach.behind[phase] as i64, reach.ahead[phase] as i64);
            for offset in -behind..=ahead {
                assert!(
                    witnessed.contains(&(phase, offset)),
                    "no trial showed phase {phase} depending on token offset {offset}"
                );
            }
        }
        Ok(())
    }

    #[test]
    fn reach_is_exact_for_fixture_models() -> Result<()> {
        let Some(dir) = fixtures_dir() else {
            return Ok(());
        };
        for name in ["human", "robot"] {
            let model = load_fixture(&dir, name, "safetensors")?.model;
            let codes = pseudo_random_codes(50, model.config().nb_code);
            let all: Vec<usize> = (0..codes.len()).collect();
            assert_reach_is_exact(&model, &codes, &all)?;
        }
        Ok(())
    }

    #[test]
    fn reach_is_exact_for_official_shapes() -> Result<()> {
        let cfg = VqVaeConfig::t2m_gpt_humanml3d();
        let (_varmap, model) = random_model(&cfg)?;
        let codes = pseudo_random_codes(48, cfg.nb_code);
        assert_reach_is_exact(&model, &codes, &[0, 23, 47])
    }
}
