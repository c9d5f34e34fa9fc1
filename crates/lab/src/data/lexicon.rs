//! Word tables derived from WordNet 3.0 (verbs, adverbs, directions) and VADER (sentiment
//! words with their valence), kept as data under `crates/lab/data/lexicon/` (licences and
//! provenance there; `scripts/lexicon/derive.py` regenerates them) and compiled into the
//! binary. Each word is a [`Variant`] whose id names its group and lemma; words marked
//! `test` in the tables are test-only everywhere they are used (see [`super::splits`]).

use std::collections::BTreeMap;
use std::sync::LazyLock;

use super::text::Variant;

const WORDS_TSV: &str = include_str!("../../data/lexicon/words.tsv");
const SENTIMENT_TSV: &str = include_str!("../../data/lexicon/sentiment.tsv");

/// What a sentiment word does to the gait.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Mood {
    /// Joy and excitement: selects the bounding (gallop) gait.
    Excited,
    /// Sadness, anger, fear, tiredness: the trot stays.
    Negative,
    /// Calm and peace: the trot stays.
    Calm,
}

/// Whether a word is an adjective ("happy") or an adverb ("happily"): they go into
/// different frames of a sentence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum PartOfSpeech {
    Adjective,
    Adverb,
}

pub(crate) struct Lexicon {
    groups: BTreeMap<&'static str, Vec<Variant>>,
    moods: BTreeMap<(Mood, PartOfSpeech), Vec<Variant>>,
}

static LEXICON: LazyLock<Lexicon> = LazyLock::new(|| Lexicon::parse(WORDS_TSV, SENTIMENT_TSV));

/// The words of a group of `words.tsv` (`verb.turn`, `dir.forward`, ...), in table order;
/// empty for an unknown group (the tests check that every group used exists).
pub(crate) fn words(group: &str) -> &'static [Variant] {
    LEXICON.groups.get(group).map_or(&[], Vec::as_slice)
}

/// The sentiment words of one mood and part of speech.
pub(crate) fn mood_words(mood: Mood, part: PartOfSpeech) -> &'static [Variant] {
    LEXICON.moods.get(&(mood, part)).map_or(&[], Vec::as_slice)
}

/// Every test-only word id of both tables.
pub(crate) fn held_out_ids() -> Vec<&'static str> {
    let groups = LEXICON.groups.values().flatten();
    let moods = LEXICON.moods.values().flatten();
    groups
        .chain(moods)
        .filter(|v| v.held_out)
        .map(|v| v.id)
        .collect()
}

impl Lexicon {
    /// Parses the two tables; a malformed row is a build defect caught by the tests, so it
    /// is skipped here rather than failing generation.
    fn parse(words_tsv: &'static str, sentiment_tsv: &'static str) -> Self {
        let mut groups: BTreeMap<&'static str, Vec<Variant>> = BTreeMap::new();
        for fields in rows(words_tsv) {
            if let [id, group, word, split, _source] = fields[..] {
                groups
                    .entry(group)
                    .or_default()
                    .push(variant(id, word, split));
            }
        }
        let mut moods: BTreeMap<(Mood, PartOfSpeech), Vec<Variant>> = BTreeMap::new();
        for fields in rows(sentiment_tsv) {
            if let [id, word, part, mood, _vader, split] = fields[..] {
                let (Some(part), Some(mood)) = (parse_part(part), parse_mood(mood)) else {
                    continue;
                };
                moods
                    .entry((mood, part))
                    .or_default()
                    .push(variant(id, word, split));
            }
        }
        Self { groups, moods }
    }
}

fn rows(tsv: &'static str) -> impl Iterator<Item = Vec<&'static str>> {
    tsv.lines()
        .skip(1)
        .filter(|line| !line.trim().is_empty())
        .map(|line| line.split('\t').collect())
}

fn variant(id: &'static str, text: &'static str, split: &str) -> Variant {
    Variant {
        id,
        text,
        held_out: split == "test",
    }
}

fn parse_part(name: &str) -> Option<PartOfSpeech> {
    match name {
        "adj" => Some(PartOfSpeech::Adjective),
        "adv" => Some(PartOfSpeech::Adverb),
        _ => None,
    }
}

fn parse_mood(name: &str) -> Option<Mood> {
    match name {
        "excited" => Some(Mood::Excited),
        "negative" => Some(Mood::Negative),
        "calm" => Some(Mood::Calm),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_row_of_both_tables_parses() {
        let parsed: usize = LEXICON.groups.values().map(Vec::len).sum::<usize>()
            + LEXICON.moods.values().map(Vec::len).sum::<usize>();
        let lines = |tsv: &str| tsv.lines().skip(1).filter(|l| !l.is_empty()).count();
        assert_eq!(parsed, lines(WORDS_TSV) + lines(SENTIMENT_TSV));
    }

    #[test]
    fn groups_keep_their_head_word_in_training_and_hold_some_out() {
        for (group, words) in &LEXICON.groups {
            assert!(!words[0].held_out, "{group}");
        }
        assert_eq!(words("verb.turn")[0].text, "turn");
        assert!(words("no.such.group").is_empty());
        let held = held_out_ids();
        assert!(held.len() > 40, "{}", held.len());
        for mood in [Mood::Excited, Mood::Negative, Mood::Calm] {
            let parts = [PartOfSpeech::Adjective, PartOfSpeech::Adverb];
            for part in parts {
                let table = mood_words(mood, part);
                assert!(table.iter().filter(|v| !v.held_out).count() >= 3);
            }
            let held = parts.iter().flat_map(|&p| mood_words(mood, p));
            assert!(held.filter(|v| v.held_out).count() >= 1, "{mood:?}");
        }
    }

    #[test]
    fn a_word_is_held_out_in_every_group_or_in_none() {
        let mut split_of: BTreeMap<&str, bool> = BTreeMap::new();
        for word in LEXICON.groups.values().flatten() {
            let held = *split_of.entry(word.text).or_insert(word.held_out);
            assert_eq!(held, word.held_out, "{}", word.text);
        }
    }
}
