//! Incremental decoding of a code sequence while it is still being generated.

use std::sync::Arc;

use candle_core::Tensor;

use super::{Result, VqVae};

/// Incremental decoding of one code sequence, for streaming motion out while codes are still
/// being generated. Each call decodes only a window around the newly final frames (with the
/// full receptive field on both sides), so the concatenated output equals a one-shot
/// [`VqVae::decode_codes`] of all codes, while costs stay proportional to the new codes.
#[derive(Debug)]
pub struct StreamingDecoder {
    model: Arc<VqVae>,
    /// Codes from absolute index `first_code` on; older ones can no longer reach any frame
    /// that is still to be emitted.
    codes: Vec<u32>,
    first_code: usize,
    frames_emitted: usize,
}

impl StreamingDecoder {
    pub fn new(model: Arc<VqVae>) -> Self {
        Self {
            model,
            codes: Vec::new(),
            first_code: 0,
            frames_emitted: 0,
        }
    }

    /// Appends codes and returns the frames `[F, input_dim]` that became final, possibly none
    /// (`F` = 0). On an out-of-range code nothing is appended.
    pub fn push(&mut self, new_codes: &[u32]) -> Result<Tensor> {
        self.model.check_codes(new_codes)?;
        self.codes.extend_from_slice(new_codes);
        let ready = self.model.reach().frames_final_after(self.codes_pushed());
        self.release(ready)
    }

    /// Ends the sequence and returns all frames not yet emitted.
    pub fn finish(mut self) -> Result<Tensor> {
        let total = self.codes_pushed() * self.model.frames_per_token();
        self.release(total)
    }

    pub fn codes_pushed(&self) -> usize {
        self.first_code + self.codes.len()
    }

    pub fn frames_emitted(&self) -> usize {
        self.frames_emitted
    }

    /// Decodes frames `frames_emitted..end` from the smallest window of codes that determines
    /// them, then forgets the codes no remaining frame depends on.
    fn release(&mut self, end: usize) -> Result<Tensor> {
        let start = self.frames_emitted;
        if end <= start {
            let width = self.model.config().input_dim;
            let dtype = self.model.codebook.dtype();
            return Ok(Tensor::zeros((0, width), dtype, self.model.device())?);
        }
        let reach = self.model.reach();
        let first = *reach.tokens_for_frame(start).start();
        let last = (*reach.tokens_for_frame(end - 1).end()).min(self.codes_pushed() - 1);
        let window = &self.codes[first - self.first_code..=last - self.first_code];
        let fpt = self.model.frames_per_token();
        let frames =
            self.model
                .decode_codes(window)?
                .narrow(0, start - first * fpt, end - start)?;
        self.frames_emitted = end;
        self.forget_codes_before(*reach.tokens_for_frame(end).start());
        Ok(frames)
    }

    fn forget_codes_before(&mut self, token: usize) {
        let drop = token.saturating_sub(self.first_code).min(self.codes.len());
        self.codes.drain(..drop);
        self.first_code += drop;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::vqvae::testing::{
        human_config, load_fixture, max_abs_diff, pseudo_random_codes, random_model,
    };
    use crate::test_support::fixtures_dir;

    fn rows(t: &Tensor) -> Result<Vec<Vec<f32>>> {
        Ok(t.to_vec2::<f32>()?)
    }

    fn stream_in_chunks(
        model: &Arc<VqVae>,
        codes: &[u32],
        chunks: &[usize],
    ) -> Result<Vec<Vec<f32>>> {
        let mut stream = StreamingDecoder::new(model.clone());
        let mut out = Vec::new();
        let mut rest = codes;
        for &size in chunks.iter().cycle() {
            if rest.is_empty() {
                break;
            }
            let (chunk, tail) = rest.split_at(size.min(rest.len()));
            rest = tail;
            out.extend(rows(&stream.push(chunk)?)?);
            let expected = model.reach().frames_final_after(stream.codes_pushed());
            assert_eq!(out.len(), expected);
            assert_eq!(stream.frames_emitted(), expected);
        }
        out.extend(rows(&stream.finish()?)?);
        Ok(out)
    }

    #[test]
    fn streaming_equals_one_shot_decode() -> Result<()> {
        let Some(dir) = fixtures_dir() else {
            return Ok(());
        };
        for name in ["human", "robot"] {
            let model = Arc::new(load_fixture(&dir, name, "safetensors")?.model);
            let codes = pseudo_random_codes(61, model.config().nb_code);
            let one_shot = rows(&model.decode_codes(&codes)?)?;
            for chunks in [&[1][..], &[3, 1, 7, 2, 11], &[codes.len()], &[30, 0, 25]] {
                let streamed = stream_in_chunks(&model, &codes, chunks)?;
                assert_eq!(streamed.len(), one_shot.len());
                for (a, b) in streamed.iter().flatten().zip(one_shot.iter().flatten()) {
                    assert!((a - b).abs() < 1e-5, "{name} {chunks:?}: {a} vs {b}");
                }
            }
        }
        Ok(())
    }

    #[test]
    fn streaming_short_sequences() -> Result<()> {
        let (_varmap, model) = random_model(&human_config())?;
        let model = Arc::new(model);
        let mut stream = StreamingDecoder::new(model.clone());
        assert_eq!(stream.push(&[5, 6])?.dims(), &[0, 263]);
        let rest = stream.finish()?;
        assert!(max_abs_diff(&rest, &model.decode_codes(&[5, 6])?)? < 1e-5);
        assert_eq!(StreamingDecoder::new(model).finish()?.dims(), &[0, 263]);
        Ok(())
    }
}
