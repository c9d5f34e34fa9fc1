//! Incremental decoding of a code sequence while it is still being generated, and the batched
//! decode of the windows of many such sequences.

use std::collections::BTreeMap;
use std::sync::Arc;

use candle_core::Tensor;

use super::{Result, VqVae, VqVaeError};

/// Incremental decoding of one code sequence, for streaming motion out while codes are still
/// being generated. Each release decodes only a window around the newly final frames (with the
/// full receptive field on both sides), so the concatenated output equals a one-shot
/// [`VqVae::decode_codes`] of all codes, while costs stay proportional to the new codes.
///
/// [`Self::push`] and [`Self::finish`] decode at once. A server with many streams instead
/// [`Self::append`]s, collects the [`DecodeWindow`]s that are due, decodes the windows of all
/// streams together ([`decode_windows`]) and hands each decode back to [`Self::accept`].
#[derive(Debug)]
pub struct StreamingDecoder {
    model: Arc<VqVae>,
    /// Codes from absolute index `first_code` on; older ones can no longer reach any frame
    /// that is still to be emitted.
    codes: Vec<u32>,
    first_code: usize,
    frames_emitted: usize,
}

/// The decode that releases frames `start..end` of a stream: the codes that determine them,
/// and where those frames sit in the decoded window.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecodeWindow {
    codes: Vec<u32>,
    /// Decoded frames before `start`.
    offset: usize,
    start: usize,
    end: usize,
}

impl DecodeWindow {
    pub fn codes(&self) -> &[u32] {
        &self.codes
    }

    /// The frames this window releases.
    pub fn frames(&self) -> usize {
        self.end - self.start
    }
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
        self.append(new_codes)?;
        let window = self.due_window();
        self.decode_and_accept(window)
    }

    /// Ends the sequence and returns all frames not yet emitted.
    pub fn finish(mut self) -> Result<Tensor> {
        let window = self.closing_window(None);
        self.decode_and_accept(window)
    }

    /// Appends codes without decoding; on an out-of-range code nothing is appended.
    pub fn append(&mut self, new_codes: &[u32]) -> Result<()> {
        self.model.check_codes(new_codes)?;
        self.codes.extend_from_slice(new_codes);
        Ok(())
    }

    /// The window that releases the frames no later code can change, if any are not emitted yet.
    pub fn due_window(&self) -> Option<DecodeWindow> {
        let ready = self.model.reach().frames_final_after(self.codes_pushed());
        self.window(self.frames_emitted, ready)
    }

    /// The window that releases every frame left once the sequence has ended, after `due` (a
    /// window not accepted yet) if there is one.
    pub fn closing_window(&self, due: Option<&DecodeWindow>) -> Option<DecodeWindow> {
        let start = due.map_or(self.frames_emitted, |w| w.end);
        let total = self.codes_pushed() * self.model.frames_per_token();
        self.window(start, total)
    }

    /// Takes the decode `[window codes * frames_per_token, input_dim]` of a window this
    /// decoder planned (windows are accepted in the order they were planned) and returns the
    /// frames it releases.
    pub fn accept(&mut self, window: &DecodeWindow, decoded: &Tensor) -> Result<Tensor> {
        if window.start != self.frames_emitted {
            return Err(VqVaeError::WindowOutOfOrder {
                start: window.start,
                emitted: self.frames_emitted,
            });
        }
        let frames = decoded.narrow(0, window.offset, window.frames())?;
        self.frames_emitted = window.end;
        let reach = self.model.reach();
        self.forget_codes_before(*reach.tokens_for_frame(window.end).start());
        Ok(frames)
    }

    pub fn codes_pushed(&self) -> usize {
        self.first_code + self.codes.len()
    }

    pub fn frames_emitted(&self) -> usize {
        self.frames_emitted
    }

    /// The smallest window of codes that determines frames `start..end`.
    fn window(&self, start: usize, end: usize) -> Option<DecodeWindow> {
        if end <= start {
            return None;
        }
        let reach = self.model.reach();
        let first = *reach.tokens_for_frame(start).start();
        let last = (*reach.tokens_for_frame(end - 1).end()).min(self.codes_pushed() - 1);
        Some(DecodeWindow {
            codes: self.codes[first - self.first_code..=last - self.first_code].to_vec(),
            offset: start - first * self.model.frames_per_token(),
            start,
            end,
        })
    }

    fn decode_and_accept(&mut self, window: Option<DecodeWindow>) -> Result<Tensor> {
        match window {
            Some(window) => {
                let decoded = self.model.decode_codes(&window.codes)?;
                self.accept(&window, &decoded)
            }
            None => {
                let width = self.model.config().input_dim;
                let dtype = self.model.codebook.dtype();
                Ok(Tensor::zeros((0, width), dtype, self.model.device())?)
            }
        }
    }

    fn forget_codes_before(&mut self, token: usize) {
        let drop = token.saturating_sub(self.first_code).min(self.codes.len());
        self.codes.drain(..drop);
        self.first_code += drop;
    }
}

/// Decodes the windows of any number of streams of `model`, windows of one length in one
/// decoder batch (a batch must not mix lengths: the zero padding at the window ends would
/// differ), and returns each window's decode `[codes * frames_per_token, input_dim]`, in order.
/// A window's decode is the same alone and in a batch.
pub fn decode_windows(model: &VqVae, windows: &[&DecodeWindow]) -> Result<Vec<Tensor>> {
    let mut by_length: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (i, window) in windows.iter().enumerate() {
        by_length.entry(window.codes.len()).or_default().push(i);
    }
    let mut decoded: Vec<Option<Tensor>> = windows.iter().map(|_| None).collect();
    for (length, members) in by_length {
        let codes: Vec<u32> = members
            .iter()
            .flat_map(|&i| windows[i].codes.iter().copied())
            .collect();
        let batch = Tensor::from_vec(codes, (members.len(), length), model.device())?;
        // The codes were checked when they were appended.
        let frames = model.decode_unchecked(&batch)?;
        for (row, &i) in members.iter().enumerate() {
            decoded[i] = Some(frames.get(row)?);
        }
    }
    Ok(decoded
        .into_iter()
        .map(|d| d.expect("every window belongs to one length group"))
        .collect())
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

    /// Streams of different lengths and chunkings, stepped side by side: every step decodes
    /// the windows of all streams in one call.
    fn stream_side_by_side(
        model: &Arc<VqVae>,
        codes: &[Vec<u32>],
        chunk: &[usize],
    ) -> Result<Vec<Vec<Vec<f32>>>> {
        let mut streams: Vec<StreamingDecoder> = codes
            .iter()
            .map(|_| StreamingDecoder::new(model.clone()))
            .collect();
        let mut fed = vec![0; codes.len()];
        let mut out = vec![Vec::new(); codes.len()];
        let mut ended = vec![false; codes.len()];
        while ended.iter().any(|e| !e) {
            let mut due: Vec<(usize, DecodeWindow)> = Vec::new();
            for (i, stream) in streams.iter_mut().enumerate() {
                if ended[i] {
                    continue;
                }
                let take = chunk[i].min(codes[i].len() - fed[i]);
                stream.append(&codes[i][fed[i]..fed[i] + take])?;
                fed[i] += take;
                let window = stream.due_window();
                let closing = (fed[i] == codes[i].len())
                    .then(|| stream.closing_window(window.as_ref()))
                    .flatten();
                ended[i] = fed[i] == codes[i].len();
                due.extend(window.into_iter().chain(closing).map(|w| (i, w)));
            }
            let windows: Vec<&DecodeWindow> = due.iter().map(|(_, w)| w).collect();
            for ((i, window), decoded) in due.iter().zip(decode_windows(model, &windows)?) {
                out[*i].extend(rows(&streams[*i].accept(window, &decoded)?)?);
            }
        }
        Ok(out)
    }

    #[test]
    fn windows_decoded_together_equal_windows_decoded_alone() -> Result<()> {
        let (_varmap, model) = random_model(&human_config())?;
        let model = Arc::new(model);
        let nb_code = model.config().nb_code;
        let codes: Vec<Vec<u32>> = [61, 61, 17, 40, 3]
            .iter()
            .enumerate()
            .map(|(i, &n)| {
                let mut c = pseudo_random_codes(n + i, nb_code);
                c.rotate_left(i);
                c.truncate(n);
                c
            })
            .collect();
        let chunk = [4, 4, 4, 1, 7];
        let together = stream_side_by_side(&model, &codes, &chunk)?;
        for (i, seq) in codes.iter().enumerate() {
            let alone = stream_in_chunks(&model, seq, &chunk[i..=i])?;
            // Bit for bit: a stream's frames must not depend on what else shares the batch.
            assert_eq!(together[i], alone, "stream {i}");
            assert_eq!(alone.len(), seq.len() * model.frames_per_token());
        }
        Ok(())
    }

    #[test]
    fn a_window_is_accepted_only_where_its_stream_stands() -> Result<()> {
        let (_varmap, model) = random_model(&human_config())?;
        let model = Arc::new(model);
        let mut stream = StreamingDecoder::new(model.clone());
        stream.append(&pseudo_random_codes(30, model.config().nb_code))?;
        let due = stream.due_window().expect("frames are final");
        let closing = stream.closing_window(Some(&due)).expect("frames remain");
        let decoded = decode_windows(&model, &[&due, &closing])?;
        assert!(matches!(
            stream.accept(&closing, &decoded[1]),
            Err(VqVaeError::WindowOutOfOrder { .. })
        ));
        assert_eq!(stream.accept(&due, &decoded[0])?.dim(0)?, due.frames());
        assert_eq!(
            stream.accept(&closing, &decoded[1])?.dim(0)?,
            closing.frames()
        );
        assert_eq!(stream.frames_emitted(), 30 * model.frames_per_token());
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
