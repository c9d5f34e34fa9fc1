//! Distractor words for the text-to-motion prompts of the corpus.
//!
//! A from-scratch model of a synthetic grammar learns that every word of a command matters,
//! so a politeness formula or a filler it never saw ("would you kindly ...") pulls its motion
//! off course. Extra copies of some training prompts with a word or two of the *other*
//! embodiment's texts inserted (a robot command with "hands" or "person" in it, a human
//! caption with "quadruped" or "degrees") teach it that words outside the command's own
//! vocabulary carry no motion. Only words that the other domain never uses are drawn, and none
//! that shares its first letters with a word of the prompt's own domain ("walks" is not
//! inserted into robot commands, which say "walking"), so a copy never says something its
//! motion does not do. Everything is drawn from the train split; test-only words never enter.

use std::collections::BTreeSet;

use motionglot_core::model::synonyms::words;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Letters two words may share at their start before one counts as a form of the other.
const STEM_LETTERS: usize = 4;

/// The two pools and how often a prompt gets a distracted copy.
#[derive(Debug, Clone, PartialEq)]
pub struct Distractors {
    /// Words for robot prompts (from the human texts only).
    pub for_robot: Vec<String>,
    /// Words for human prompts (from the robot texts only).
    pub for_human: Vec<String>,
    /// Share of the prompts that get one extra, distracted copy.
    pub share: f64,
}

fn lowercase_words(texts: &[String]) -> BTreeSet<String> {
    texts
        .iter()
        .flat_map(|t| words(t).map(move |(a, b)| t[a..b].to_lowercase()))
        .collect()
}

fn stem(word: &str) -> String {
    word.chars().take(STEM_LETTERS).collect()
}

/// Words of `source` that are no word of `own` and share no stem with one.
fn foreign_words(source: &BTreeSet<String>, own: &BTreeSet<String>) -> Vec<String> {
    let own_stems: BTreeSet<String> = own.iter().map(|w| stem(w)).collect();
    source
        .iter()
        .filter(|w| w.chars().count() >= 3 && w.chars().all(|c| c.is_ascii_alphabetic()))
        .filter(|w| !own.contains(*w) && !own_stems.contains(&stem(w)))
        .cloned()
        .collect()
}

impl Distractors {
    /// Pools from the training texts of each domain (robot captions; human captions and
    /// questions).
    pub fn from_texts(robot_texts: &[String], human_texts: &[String], share: f64) -> Self {
        let (robot, human) = (lowercase_words(robot_texts), lowercase_words(human_texts));
        Self {
            for_robot: foreign_words(&human, &robot),
            for_human: foreign_words(&robot, &human),
            share,
        }
    }

    /// A copy of `text` with one or two words of `pool` inserted between its words, or None
    /// for the prompts that get no copy (or when the pool is empty).
    pub fn distract(&self, text: &str, pool: &[String], rng: &mut ChaCha8Rng) -> Option<String> {
        if pool.is_empty() || rng.random::<f64>() >= self.share {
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
                (gap, pool[rng.random_range(0..pool.len())].as_str())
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
    fn pools_hold_only_words_the_other_domain_never_uses() {
        let robot = texts(&[
            "the robot dog is walking forward 2 meters and turns around",
            "turn left slowly",
        ]);
        let human = texts(&[
            "a person walks forward and waves the left hand",
            "turn around",
        ]);
        let d = Distractors::from_texts(&robot, &human, 0.5);
        // "walks" shares "walk" with "walking"; "left", "forward", "turn" are in both.
        assert_eq!(d.for_robot, ["hand", "person", "waves"]);
        assert_eq!(d.for_human, ["dog", "meters", "robot", "slowly"]);
    }

    #[test]
    fn a_copy_keeps_every_word_of_the_prompt_in_order() {
        let d = Distractors {
            for_robot: texts(&["person", "hands"]),
            for_human: Vec::new(),
            share: 1.0,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let prompt = "walk forward, then turn left";
        for _ in 0..50 {
            let copy = d.distract(prompt, &d.for_robot, &mut rng).unwrap();
            let kept: Vec<&str> = copy
                .split_whitespace()
                .filter(|w| !["person", "hands"].contains(w))
                .collect();
            assert_eq!(kept.join(" "), prompt, "{copy}");
            let added = copy.split_whitespace().count() - prompt.split_whitespace().count();
            assert!((1..=2).contains(&added), "{copy}");
            assert!(!copy.contains("  ") && !copy.starts_with(' '), "{copy:?}");
        }
        assert_eq!(d.distract(prompt, &d.for_human, &mut rng), None);
    }

    #[test]
    fn the_share_sets_how_many_prompts_get_a_copy() {
        let d = Distractors {
            for_robot: texts(&["person"]),
            for_human: Vec::new(),
            share: 0.25,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let copies = (0..4000)
            .filter(|_| d.distract("walk forward", &d.for_robot, &mut rng).is_some())
            .count();
        assert!((900..1100).contains(&copies), "{copies}");
    }
}
