//! The synonyms a bundle carries (see `motionglot_core::model::synonyms`), built from
//! `data/lexicon/thesaurus.tsv` (WordNet 3.0 synonyms, similar adjectives and derived adverbs of
//! the lexicon's words and the grammar's verbs and adverbs, the inflected forms of verbs and
//! nouns, and VADER's strongly negative words; `scripts/lexicon/derive.py`) and
//! the texts a model was trained on: every word or phrase of the thesaurus that the texts never
//! use gets the first of its candidates that they do use, and a compound the texts write closed
//! or hyphenated is read in their spelling, however the user writes it (closed, hyphenated or
//! as two words).

use std::collections::{HashMap, HashSet};

use motionglot_core::model::synonyms::{phrases, Synonyms};

/// The least letters of each half of a compound that is also read when written as two words.
const OPEN_PART_LETTERS: usize = 3;

const THESAURUS_TSV: &str = include_str!("../../data/lexicon/thesaurus.tsv");

/// The thesaurus: word or phrase -> candidate words, most fitting first.
fn thesaurus() -> Vec<(&'static str, Vec<&'static str>)> {
    THESAURUS_TSV
        .lines()
        .skip(1)
        .filter_map(|line| line.split_once('\t'))
        .map(|(word, candidates)| (word, candidates.split(',').collect()))
        .collect()
}

/// The synonyms for a model trained on `texts`. A candidate of a word that the texts do not use
/// either is followed one step further (its own candidates), so that an adverb whose only
/// WordNet link is its adjective ("cheerfully" -> "cheerful") still finds a word of the texts.
/// A phrase is read through its own candidates only: they are inflected verbs ("took a leap"
/// -> "leaped", "leapt"), whose rows mix parts of speech ("fell" is also "cruel").
pub fn synonyms_for(texts: &[String]) -> Synonyms {
    let entries = thesaurus();
    let longest = entries
        .iter()
        .map(|(word, _)| word.split(' ').count())
        .max()
        .unwrap_or(1);
    let known: HashSet<String> = texts.iter().flat_map(|t| phrases(t, longest)).collect();
    let by_word: HashMap<&str, &[&str]> = entries.iter().map(|(w, c)| (*w, c.as_slice())).collect();
    let choice = |word: &str| -> Option<&str> {
        let direct = by_word.get(word)?;
        let second = direct
            .iter()
            .filter(|_| !word.contains(' '))
            .filter_map(|c| by_word.get(c))
            .flat_map(|c| c.iter());
        direct
            .iter()
            .chain(second)
            .copied()
            .find(|c| *c != word && known.contains(*c))
    };
    let spellings = spelling_variants(&known);
    Synonyms::new(
        entries
            .iter()
            .filter(|(word, _)| !known.contains(*word))
            .filter_map(|(word, _)| Some((*word, choice(word)?)))
            .chain(
                spellings
                    .iter()
                    // A two-word phrase of the thesaurus keeps its meaning ("run away" is
                    // "run", not "runaway").
                    .filter(|(w, _)| !(w.contains(' ') && by_word.contains_key(w.as_str())))
                    .map(|(w, r)| (w.as_str(), r.as_str())),
            ),
    )
}

/// Other spellings of one compound: "side-step" and "side step" for a corpus that writes
/// "sidestep" (both halves being words of it, the open form only where each half has at least
/// three letters, so that "in to" is not read as "into"), "counterclockwise" and "counter
/// clockwise" for one that writes "counter-clockwise". A spelling the corpus uses itself is
/// never replaced.
fn spelling_variants(known: &HashSet<String>) -> Vec<(String, String)> {
    let words: Vec<&String> = known.iter().filter(|w| !w.contains(' ')).collect();
    let mut variants = Vec::new();
    for word in words {
        if word.contains('-') {
            variants.push((word.replace('-', ""), word.clone()));
            let open = word.replace('-', " ");
            if word.split('-').all(|part| part.len() >= OPEN_PART_LETTERS) {
                variants.push((open, word.clone()));
            }
            continue;
        }
        let splits = word.char_indices().map(|(i, _)| i).filter(|&i| i >= 2);
        for i in splits.filter(|&i| word.len() - i >= 2) {
            let (left, right) = word.split_at(i);
            if known.contains(left) && known.contains(right) {
                variants.push((format!("{left}-{right}"), word.clone()));
                if left.len() >= OPEN_PART_LETTERS && right.len() >= OPEN_PART_LETTERS {
                    variants.push((format!("{left} {right}"), word.clone()));
                }
            }
        }
    }
    variants.retain(|(variant, _)| !known.contains(variant));
    variants.sort();
    variants
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texts(lines: &[&str]) -> Vec<String> {
        lines.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn unknown_words_get_a_known_synonym_and_known_words_stay() {
        let synonyms = synonyms_for(&texts(&["walk backward 2 meters", "turn counterclockwise"]));
        assert_eq!(synonyms.get("rearward"), Some("backward"));
        assert_eq!(synonyms.get("anticlockwise"), Some("counterclockwise"));
        assert_eq!(synonyms.get("backward"), None);
        assert_eq!(synonyms.get("walk"), None);
    }

    #[test]
    fn a_candidate_nobody_used_is_followed_one_step() {
        // "cheerfully" has only "cheerful" in the thesaurus; "cheerful" has "cheery".
        let synonyms = synonyms_for(&texts(&["walk forward, cheery"]));
        assert_eq!(synonyms.get("cheerfully"), Some("cheery"));
        let synonyms = synonyms_for(&texts(&["walk forward"]));
        assert_eq!(synonyms.get("cheerfully"), None);
    }

    #[test]
    fn inflected_words_read_as_the_form_the_texts_use() {
        let synonyms = synonyms_for(&texts(&[
            "the robot is stopping, then it stops",
            "pivoting to the left",
        ]));
        // "halting": the adjective ("lame") first, then "stopping" and the spelling nobody
        // writes ("stoping"); the texts' spelling is the one kept.
        assert_eq!(synonyms.get("halting"), Some("stopping"));
        assert_eq!(synonyms.get("halts"), Some("stops"));
        assert_eq!(synonyms.get("swiveling"), Some("pivoting"));
        assert_eq!(synonyms.get("swivelling"), Some("pivoting"));
        assert_eq!(synonyms.get("stopping"), None);
    }

    #[test]
    fn words_of_the_grammar_outside_the_tables_are_candidates_too() {
        let synonyms = synonyms_for(&texts(&["turn left, after that walk forward"]));
        assert_eq!(synonyms.get("subsequently"), Some("after"));
        // The grammar's sides are never a synonym: "remaining" is not "left".
        assert_eq!(synonyms.get("remaining"), None);
    }

    #[test]
    fn a_direction_is_the_place_a_phrase_goes_to() {
        let synonyms = synonyms_for(&texts(&["step back, then raise the arms"]));
        assert_eq!(synonyms.get("to the rear"), Some("back"));
        // The noun alone carries no direction, nor into the words of the verb "rear".
        assert_eq!(synonyms.get("rear"), None);
        assert_eq!(synonyms.get("nurture"), None);
        let read = synonyms.rewrite("go to the rear 2 m");
        assert_eq!(read.text, "go back 2 m");
    }

    #[test]
    fn a_light_verb_with_the_noun_of_an_act_is_read_as_its_verb() {
        let synonyms = synonyms_for(&texts(&[
            "a person leaps forward, then waves with the left hand",
            "someone takes a bow",
        ]));
        assert_eq!(synonyms.get("takes a leap"), Some("leaps"));
        assert_eq!(synonyms.get("gives a wave"), Some("waves"));
        // A phrase of the texts stays as written.
        assert_eq!(synonyms.get("takes a bow"), None);
        let read = synonyms.rewrite("a man takes a leap on the spot");
        assert_eq!(read.text, "a man leaps on the spot");
    }

    #[test]
    fn a_phrase_is_read_through_its_own_candidates_only() {
        // "close down" has the candidate "close", whose own (as an adjective) is "cautiously":
        // one step further would read "close down the engine" as "cautiously the engine".
        let synonyms = synonyms_for(&texts(&["walk forward cautiously"]));
        assert_eq!(synonyms.get("close down"), None);
        // A word still follows an unused candidate one step.
        assert_eq!(synonyms.get("close"), Some("cautiously"));
    }

    #[test]
    fn compounds_are_read_in_the_corpus_spelling() {
        let synonyms = synonyms_for(&texts(&[
            "sidestep to the side, then step back",
            "turn counter-clockwise",
        ]));
        assert_eq!(synonyms.get("side-step"), Some("sidestep"));
        assert_eq!(synonyms.get("side step"), Some("sidestep"));
        assert_eq!(synonyms.get("counterclockwise"), Some("counter-clockwise"));
        assert_eq!(synonyms.get("counter clockwise"), Some("counter-clockwise"));
        assert_eq!(synonyms.get("sidestep"), None);
        // Short halves stay two words, and a spelling the texts use is never replaced.
        let synonyms = synonyms_for(&texts(&["walk into the room", "walk in to the left"]));
        assert_eq!(synonyms.get("in to"), None);
        let synonyms = synonyms_for(&texts(&["sidestep left", "side step right"]));
        assert_eq!(synonyms.get("side step"), None);
        // A thesaurus phrase keeps its thesaurus reading.
        let synonyms = synonyms_for(&texts(&["run forward", "a runaway", "away"]));
        assert_eq!(synonyms.get("run away"), Some("run"));
    }

    #[test]
    fn every_thesaurus_row_is_well_formed() {
        let entries = thesaurus();
        assert!(entries.len() > 1000, "{} rows", entries.len());
        let table = Synonyms::new(
            entries
                .iter()
                .flat_map(|(w, c)| c.iter().map(move |c| (*w, *c))),
        );
        assert!(Synonyms::parse(&table.to_tsv()).is_ok());
        assert!(entries.iter().all(|(_, c)| !c.is_empty()));
    }
}
