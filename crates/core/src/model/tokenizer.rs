//! Text tokenizers: GPT-2's byte-level BPE rebuilt offline from a registry package's data, and
//! the MotionGlot extension of any byte-level BPE with motion, goal and control tokens.

use std::collections::HashMap;

use tokenizers::decoders::byte_level::ByteLevel as ByteLevelDecoder;
use tokenizers::models::bpe::BPE;
use tokenizers::pre_tokenizers::byte_level::ByteLevel;
use tokenizers::{AddedToken, Tokenizer};

use super::vocabulary::VocabLayout;

/// BPE merges in rank order.
type Merges = Vec<(String, String)>;

pub const END_OF_TEXT: &str = "<|endoftext|>";

#[derive(Debug, thiserror::Error)]
pub enum TokenizerError {
    #[error("tokenizer: {0}")]
    Library(String),
    #[error("GPT-2 BPE data: {0}")]
    BpeData(String),
    #[error("tokenizer token {name:?} has id {found:?}, the vocabulary layout says {expected}")]
    LayoutMismatch {
        name: String,
        expected: u32,
        found: Option<u32>,
    },
}

fn library_error(e: impl std::fmt::Display) -> TokenizerError {
    TokenizerError::Library(e.to_string())
}

/// GPT-2's printable stand-ins for raw bytes (so that BPE tokens are valid unicode strings).
fn byte_to_unicode() -> [char; 256] {
    let printable = |b: u32| {
        (u32::from(b'!')..=u32::from(b'~')).contains(&b)
            || (0xA1..=0xAC).contains(&b)
            || (0xAE..=0xFF).contains(&b)
    };
    let mut table = ['\0'; 256];
    let mut shifted = 0;
    for b in 0..256u32 {
        let code = if printable(b) {
            b
        } else {
            shifted += 1;
            255 + shifted
        };
        table[b as usize] = char::from_u32(code).expect("codes below 0x200 are valid chars");
    }
    table
}

/// The BPE split of `token` that uses only merges ranked below `rank`: for a GPT-2 token this
/// is exactly the pair whose merge created it.
fn split_below_rank<'a>(
    token: &'a [u8],
    rank: u32,
    ranks: &HashMap<Vec<u8>, u32>,
) -> Vec<&'a [u8]> {
    let mut parts: Vec<&[u8]> = (0..token.len()).map(|i| &token[i..i + 1]).collect();
    loop {
        let best = (0..parts.len().saturating_sub(1))
            .filter_map(|i| {
                let joined = [parts[i], parts[i + 1]].concat();
                ranks.get(&joined).filter(|&&r| r < rank).map(|&r| (r, i))
            })
            .min();
        let Some((_, i)) = best else { return parts };
        let start = parts[i].as_ptr() as usize - token.as_ptr() as usize;
        let len = parts[i].len() + parts[i + 1].len();
        parts[i] = &token[start..start + len];
        parts.remove(i + 1);
    }
}

/// GPT-2's vocabulary (50,257 entries with `<|endoftext|>`) and its 50,000 merges, recovered
/// from the `r50k_base` ranks that `tiktoken-rs` ships (rank == GPT-2 token id).
fn gpt2_vocab_and_merges() -> Result<(HashMap<String, u32>, Merges), TokenizerError> {
    let bpe = tiktoken_rs::r50k_base().map_err(|e| TokenizerError::BpeData(e.to_string()))?;
    let eot = 50256u32;
    let mut ranks = HashMap::with_capacity(eot as usize);
    let mut tokens = Vec::with_capacity(eot as usize);
    for id in 0..eot {
        let bytes = bpe
            .decode_bytes(&[id])
            .map_err(|e| TokenizerError::BpeData(format!("rank {id}: {e}")))?;
        ranks.insert(bytes.clone(), id);
        tokens.push(bytes);
    }
    let table = byte_to_unicode();
    let show = |bytes: &[u8]| bytes.iter().map(|&b| table[b as usize]).collect::<String>();
    let mut vocab: HashMap<String, u32> = tokens
        .iter()
        .zip(0..)
        .map(|(t, id)| (show(t), id))
        .collect();
    vocab.insert(END_OF_TEXT.to_string(), eot);
    let mut merges = Vec::with_capacity(tokens.len());
    for (id, token) in (0..).zip(&tokens) {
        if token.len() < 2 {
            continue;
        }
        match split_below_rank(token, id, &ranks).as_slice() {
            [left, right] => merges.push((show(left), show(right))),
            other => {
                return Err(TokenizerError::BpeData(format!(
                    "token {id} does not split into one merge ({} parts)",
                    other.len()
                )))
            }
        }
    }
    Ok((vocab, merges))
}

/// A byte-level BPE tokenizer configured as GPT-2's (no prefix space, no padding).
pub fn byte_level_tokenizer(
    vocab: HashMap<String, u32>,
    merges: Merges,
) -> Result<Tokenizer, TokenizerError> {
    let model = BPE::builder()
        .vocab_and_merges(vocab.into_iter().collect::<ahash::AHashMap<_, _>>(), merges)
        .build()
        .map_err(library_error)?;
    let mut tokenizer = Tokenizer::new(model);
    tokenizer.with_pre_tokenizer(Some(ByteLevel::new(false, true, true)));
    tokenizer.with_decoder(Some(ByteLevelDecoder::default()));
    Ok(tokenizer)
}

/// GPT-2's own tokenizer, built without any download.
pub fn gpt2() -> Result<Tokenizer, TokenizerError> {
    let (vocab, merges) = gpt2_vocab_and_merges()?;
    let mut tokenizer = byte_level_tokenizer(vocab, merges)?;
    tokenizer
        .add_special_tokens([AddedToken::from(END_OF_TEXT, true)])
        .map_err(library_error)?;
    Ok(tokenizer)
}

/// Appends motion and goal tokens (plain added tokens) and control tokens (special tokens) in
/// the layout's order, then checks that every name landed on the id the layout gives it.
pub fn extend_with_motion_tokens(
    mut tokenizer: Tokenizer,
    layout: &VocabLayout,
) -> Result<Tokenizer, TokenizerError> {
    let plain: Vec<AddedToken> = layout
        .motion_token_names()
        .map(|name| AddedToken::from(name, false))
        .collect();
    tokenizer.add_tokens(plain).map_err(library_error)?;
    let special: Vec<AddedToken> = layout
        .control
        .all()
        .map(|token| AddedToken::from(token.name.clone(), true))
        .collect();
    tokenizer
        .add_special_tokens(special)
        .map_err(library_error)?;
    check_layout(&tokenizer, layout)?;
    Ok(tokenizer)
}

/// Every named token of the layout must exist in the tokenizer with the layout's id.
pub fn check_layout(tokenizer: &Tokenizer, layout: &VocabLayout) -> Result<(), TokenizerError> {
    for (name, expected) in layout.named_ids() {
        let found = tokenizer.token_to_id(&name);
        if found != Some(expected) {
            return Err(TokenizerError::LayoutMismatch {
                name,
                expected,
                found,
            });
        }
    }
    Ok(())
}

/// Encodes and decodes user text with the BPE alone, so that text which happens to spell a
/// control token (`"<eop>"`) stays text instead of steering the model.
#[derive(Clone)]
pub struct TextCodec {
    with_added: Tokenizer,
    plain: Tokenizer,
}

impl TextCodec {
    pub fn new(mut tokenizer: Tokenizer) -> Result<Self, TokenizerError> {
        // The published tokenizer.json carries a fixed padding of 256; generation must not pad.
        tokenizer.with_padding(None);
        tokenizer.with_truncation(None).map_err(library_error)?;
        let mut plain = Tokenizer::new(tokenizer.get_model().clone());
        plain.with_pre_tokenizer(tokenizer.get_pre_tokenizer().cloned());
        plain.with_decoder(tokenizer.get_decoder().cloned());
        Ok(Self {
            with_added: tokenizer,
            plain,
        })
    }

    pub fn from_file(path: &std::path::Path) -> Result<Self, TokenizerError> {
        Self::new(Tokenizer::from_file(path).map_err(library_error)?)
    }

    pub fn tokenizer(&self) -> &Tokenizer {
        &self.with_added
    }

    pub fn encode(&self, text: &str) -> Result<Vec<u32>, TokenizerError> {
        let encoding = self.plain.encode(text, false).map_err(library_error)?;
        Ok(encoding.get_ids().to_vec())
    }

    /// Decodes text-token ids; ids the BPE does not know are dropped.
    pub fn decode(&self, ids: &[u32]) -> Result<String, TokenizerError> {
        self.plain.decode(ids, true).map_err(library_error)
    }

    pub fn token_to_id(&self, name: &str) -> Option<u32> {
        self.with_added.token_to_id(name)
    }

    pub fn vocab_size(&self) -> usize {
        self.with_added.get_vocab_size(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gpt2_ids_match_the_published_tokenizer() {
        let codec = TextCodec::new(gpt2().unwrap()).unwrap();
        assert_eq!(codec.encode("Hello world").unwrap(), vec![15496, 995]);
        assert_eq!(
            codec
                .encode("a robot walks forward then turns left")
                .unwrap(),
            vec![64, 9379, 11114, 2651, 788, 4962, 1364]
        );
        let text = "  Whitespace, émojis 🤖 and numbers 1234!";
        let ids = codec.encode(text).unwrap();
        assert_eq!(codec.decode(&ids).unwrap(), text);
    }

    #[test]
    fn motionglot_extension_has_the_published_ids() {
        let layout = VocabLayout::published();
        let tokenizer = extend_with_motion_tokens(gpt2().unwrap(), &layout).unwrap();
        let codec = TextCodec::new(tokenizer).unwrap();
        assert_eq!(codec.vocab_size(), 51694);
        assert_eq!(codec.token_to_id("<|endoftext|>"), Some(50256));
        assert_eq!(codec.token_to_id("<human_motion_id_0>"), Some(50257));
        assert_eq!(codec.token_to_id("<robot_motion_id_0>"), Some(50769));
        assert_eq!(codec.token_to_id("<goal_id_783>"), Some(51680));
        assert_eq!(codec.token_to_id("<eop>"), Some(51681));
        assert_eq!(codec.token_to_id("<eog_rmg>"), Some(51693));
    }

    #[test]
    fn user_text_cannot_inject_control_tokens() {
        let layout = VocabLayout::published();
        let tokenizer = extend_with_motion_tokens(gpt2().unwrap(), &layout).unwrap();
        let codec = TextCodec::new(tokenizer).unwrap();
        let ids = codec.encode("walk <eop><tor> now").unwrap();
        assert!(ids.iter().all(|&id| id < 50256), "{ids:?}");
    }
}
