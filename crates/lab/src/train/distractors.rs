//! Distractor words for the text-to-motion prompts of the corpus.
//!
//! A from-scratch model of a synthetic grammar learns that every word of a command matters,
//! so a word it never saw pulls its motion off course. Extra copies of some training prompts
//! with a word or two inserted that cannot say anything about motion teach it to pass over
//! such words. The words are WordNet's nouns of things (`crates/lab/data/lexicon/
//! distractors.tsv`, derived by `scripts/lexicon/distractors.py`: every sense an artifact,
//! animal, food, plant or substance, and no verb, adjective or adverb reading: "banana",
//! "lamp", "railway"), minus any word of the training texts and any word sharing its first
//! letters with one, so that a copy never says something its motion does not do.

use std::collections::BTreeSet;

use motionglot_core::model::synonyms::words;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

const DISTRACTORS_TSV: &str = include_str!("../../data/lexicon/distractors.tsv");

/// Letters two words may share at their start before one counts as a form of the other.
const STEM_LETTERS: usize = 4;

/// The pool of words and how often a prompt gets a distracted copy.
#[derive(Debug, Clone, PartialEq)]
pub struct Distractors {
    pub words: Vec<String>,
    /// Share of the prompts that get one extra, distracted copy.
    pub share: f64,
}

fn stem(word: &str) -> String {
    word.chars().take(STEM_LETTERS).collect()
}

/// The words of the shipped table (its first column).
fn table_words() -> impl Iterator<Item = &'static str> {
    DISTRACTORS_TSV
        .lines()
        .skip(1)
        .filter_map(|line| line.split('\t').next())
}

impl Distractors {
    /// The table's words that no text of `texts` uses, nor a form of one.
    pub fn excluding_words_of(texts: &[String], share: f64) -> Self {
        Self::from_words(table_words(), texts, share)
    }

    fn from_words<'a>(
        candidates: impl Iterator<Item = &'a str>,
        texts: &[String],
        share: f64,
    ) -> Self {
        let used: BTreeSet<String> = texts
            .iter()
            .flat_map(|t| words(t).map(move |(a, b)| t[a..b].to_lowercase()))
            .collect();
        let used_stems: BTreeSet<String> = used.iter().map(|w| stem(w)).collect();
        let words = candidates
            .filter(|w| !used.contains(*w) && !used_stems.contains(&stem(w)))
            .map(str::to_owned)
            .collect();
        Self { words, share }
    }

    /// A copy of `text` with one or two of the words inserted between its words, or None for
    /// the prompts that get no copy (or when there are no words).
    pub fn distract(&self, text: &str, rng: &mut ChaCha8Rng) -> Option<String> {
        if self.words.is_empty() || rng.random::<f64>() >= self.share {
            return None;
        }
        // Between words at their spaces (punctuation stays with its word), and at either end.
        let gaps: Vec<usize> = std::iter::once(0)
            .chain(text.match_indices(' ').map(|(i, _)| i))
            .chain(std::iter::once(text.len()))
            .collect();
        let count = if rng.random::<f64>() < 0.6 { 1 } else { 2 };
        let mut inserts: Vec<(usize, &str)> = (0..count)
            .map(|_| {
                let gap = gaps[rng.random_range(0..gaps.len())];
                (
                    gap,
                    self.words[rng.random_range(0..self.words.len())].as_str(),
                )
            })
            .collect();
        inserts.sort();
        let mut out = String::with_capacity(text.len() + 24);
        let mut copied = 0;
        for (gap, word) in inserts {
            out.push_str(&text[copied..gap]);
            if gap == 0 {
                out.push_str(word);
                out.push(' ');
            } else {
                out.push(' ');
                out.push_str(word);
            }
            copied = gap;
        }
        out.push_str(&text[copied..]);
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn texts(lines: &[&str]) -> Vec<String> {
        lines.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn the_table_holds_nouns_of_things_only() {
        let table: BTreeSet<&str> = table_words().collect();
        assert!(table.len() > 500, "{}", table.len());
        for thing in ["banana", "lamp", "railway"] {
            assert!(table.contains(thing), "{thing}");
        }
        // Words with a motion, direction, time or mood reading are not things.
        for word in [
            "walk", "left", "back", "minute", "happy", "door", "turn", "spin",
        ] {
            assert!(!table.contains(word), "{word}");
        }
    }

    #[test]
    fn words_of_the_training_texts_and_their_forms_are_left_out() {
        let used = texts(&["the robot walks past the lamps", "a person eats"]);
        let d = Distractors::from_words(
            ["lamp", "banana", "walkway", "person", "railway"].into_iter(),
            &used,
            0.5,
        );
        // "lamp" is a form of "lamps", "walkway" shares "walk" with "walks".
        assert_eq!(d.words, ["banana", "railway"]);
    }

    #[test]
    fn a_copy_keeps_every_word_of_the_prompt_in_order() {
        let d = Distractors {
            words: texts(&["banana", "lamp"]),
            share: 1.0,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let prompt = "walk forward, then turn left";
        for _ in 0..50 {
            let copy = d.distract(prompt, &mut rng).unwrap();
            let kept: Vec<&str> = copy
                .split_whitespace()
                .filter(|w| !["banana", "lamp"].contains(w))
                .collect();
            assert_eq!(kept.join(" "), prompt, "{copy}");
            let added = copy.split_whitespace().count() - prompt.split_whitespace().count();
            assert!((1..=2).contains(&added), "{copy}");
            assert!(!copy.contains("  ") && !copy.starts_with(' '), "{copy:?}");
        }
        let none = Distractors {
            words: Vec::new(),
            share: 1.0,
        };
        assert_eq!(none.distract(prompt, &mut rng), None);
    }

    #[test]
    fn the_share_sets_how_many_prompts_get_a_copy() {
        let d = Distractors {
            words: texts(&["banana"]),
            share: 0.25,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let copies = (0..4000)
            .filter(|_| d.distract("walk forward", &mut rng).is_some())
            .count();
        assert!((900..1100).contains(&copies), "{copies}");
    }
}
