//! Clause by clause generation. A small model trained on synthetic programs does one-step
//! commands far better than the compositions it never saw ("turn left, then walk back two
//! metres, and afterwards spin"): each further step multiplies the chance of a wrong one, and a
//! held-out transition is a context it has no answer for. So a text that chains clauses with
//! sequence words ("then", "after that", "followed by", ...) can be answered one clause at a
//! time: the sequence restarts from each clause's own prompt when the model ends the one
//! before, and the codes of all clauses make one answer, which the VQ-VAE decodes as a whole
//! (its decoder blends the seams). A text-to-robot answer chooses its gait on the whole text
//! first, so a mood word anywhere in it sets the gait of every clause.

use std::collections::VecDeque;

/// At most this many clauses; the rest of a longer chain stays in the last one, so that a
/// text of many sequence words cannot make a request cost a prefill per word.
pub const MAX_CLAUSES: usize = 8;

/// Sequence words that join two clauses, matched case-insensitively with their spaces (so
/// that words containing them do not split), the longest match first. ", after ", ", and
/// after " and " and after " are how the bundle's synonyms read "subsequently", "later",
/// "afterwards".
const JOINERS: [&str; 27] = [
    ", after ",
    ", after that ",
    ", after which ",
    ", afterward ",
    ", afterwards ",
    ", and after ",
    ", and after that ",
    ", and afterwards ",
    ", and finally ",
    ", and then ",
    ", finally ",
    ", followed by ",
    ", next ",
    ", subsequently ",
    ", then ",
    " after that ",
    " after which ",
    " afterwards ",
    " and after ",
    " and after that ",
    " and afterwards ",
    " and finally ",
    " and then ",
    " before ",
    " followed by ",
    " then ",
    "; ",
];

/// Words that open a clause with its own subject (no subject is carried over to it).
const SUBJECT_OPENERS: [&str; 9] = [
    "a", "an", "the", "someone", "somebody", "he", "she", "they", "it",
];

/// Sequence words that may open a clause and mean nothing in a clause alone ("first walk
/// forward", "Then stop").
const SEQUENCE_OPENERS: [&str; 9] = [
    "after that",
    "afterwards",
    "and then",
    "finally",
    "firstly",
    "first",
    "lastly",
    "next",
    "then",
];

/// The clauses of `text` in the order they are to be performed, or the whole text as its only
/// clause. Every clause ends with the text's closing punctuation, a clause without a subject
/// after a first clause with one ("the robot walks forward, then turns left") is given it
/// ("the robot turns left"; not to gerunds: "before turning left" stays "turning left"), and
/// sequence words that open a clause ("first", "then") are dropped from a chain.
pub fn split_clauses(text: &str) -> Vec<String> {
    let trimmed = text.trim();
    let body = trimmed.trim_end_matches(['.', '!', '?']);
    let closing = &trimmed[body.len()..];
    let pieces = clause_spans(body);
    if pieces.len() < 2 {
        return vec![text.to_owned()];
    }
    let pieces: Vec<&str> = pieces.into_iter().map(drop_sequence_opener).collect();
    let subject = subject_of(pieces[0]);
    let mut clauses = vec![format!("{}{closing}", pieces[0])];
    for piece in &pieces[1..] {
        let carried = subject
            .filter(|_| needs_subject(piece))
            .map(|s| format!("{s} {piece}"));
        clauses.push(format!("{}{closing}", carried.as_deref().unwrap_or(piece)));
    }
    clauses
}

/// `text` cut at every joiner (and sentence end: ". ", "! ", "? "), the pieces trimmed and
/// empty ones dropped; at most [`MAX_CLAUSES`], the overflow staying in the last, which then
/// reads as the model would read the tail of the text.
fn clause_spans(text: &str) -> Vec<&str> {
    let lower = text.to_ascii_lowercase();
    let mut spans = Vec::new();
    let (mut start, mut at) = (0, 0);
    while at < lower.len() {
        let rest = &lower[at..];
        let joiner = JOINERS
            .iter()
            .copied()
            .chain([". ", "! ", "? "])
            .filter(|j| rest.starts_with(j))
            .max_by_key(|j| j.len());
        match joiner {
            Some(j) => {
                spans.push(start..at);
                at += j.len();
                start = at;
            }
            None => at += rest.chars().next().map_or(1, char::len_utf8),
        }
    }
    spans.push(start..text.len());
    spans.retain(|span| !trim_piece(&text[span.clone()]).is_empty());
    if spans.len() > MAX_CLAUSES {
        let tail = spans[MAX_CLAUSES - 1].start..text.len();
        spans.truncate(MAX_CLAUSES - 1);
        spans.push(tail);
    }
    spans
        .into_iter()
        .map(|span| trim_piece(&text[span]))
        .collect()
}

fn trim_piece(piece: &str) -> &str {
    piece
        .trim()
        .trim_end_matches([',', '.', '!', '?', ';'])
        .trim()
}

fn drop_sequence_opener(clause: &str) -> &str {
    let lower = clause.to_ascii_lowercase();
    SEQUENCE_OPENERS
        .iter()
        .find_map(|opener| {
            let rest = lower.strip_prefix(opener)?;
            let gap = rest.len() - rest.trim_start_matches([',', ' ']).len();
            (gap > 0 && gap < rest.len()).then(|| &clause[opener.len() + gap..])
        })
        .unwrap_or(clause)
}

/// The subject a first clause opens with: a determiner and its noun ("the robot", "a
/// person") or a pronoun.
fn subject_of(clause: &str) -> Option<&str> {
    let mut words = clause.split_whitespace();
    let first = words.next()?;
    let lower = first.to_ascii_lowercase();
    if !SUBJECT_OPENERS.contains(&lower.as_str()) {
        return None;
    }
    let end = if matches!(lower.as_str(), "a" | "an" | "the") {
        let noun = words.next()?;
        noun.as_ptr() as usize - clause.as_ptr() as usize + noun.len()
    } else {
        first.len()
    };
    Some(&clause[..end])
}

/// Whether a later clause reads as a verb phrase without a subject: not one that opens with
/// its own, not a gerund.
fn needs_subject(clause: &str) -> bool {
    let first = clause
        .split_whitespace()
        .next()
        .unwrap_or_default()
        .to_ascii_lowercase();
    !SUBJECT_OPENERS.contains(&first.as_str()) && !first.ends_with("ing")
}

/// The clauses still to come of one sequence (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct ClausePlan {
    /// Prompts of the clauses after the current one, in order.
    upcoming: VecDeque<Vec<u32>>,
    /// Every clause's prompt ends with the gait token the answer opened with (a text-to-robot
    /// answer whose gait the model chose on the whole text; a forced gait is in the prompts).
    append_gait: bool,
    /// Answer tokens when the current clause began: it may not end before it has content.
    pub clause_start: usize,
}

impl ClausePlan {
    /// A plan whose clauses still to come have the prompts `upcoming`: all of them when
    /// `append_gait` (the sequence starts on the whole text, where the model picks the gait),
    /// else those after the first clause, whose prompt the sequence starts on.
    pub fn new(upcoming: Vec<Vec<u32>>, append_gait: bool) -> Self {
        Self {
            upcoming: upcoming.into(),
            append_gait,
            clause_start: 0,
        }
    }

    /// The prompt of the next clause for an answer whose tokens are `generated` (its first
    /// being the gait where the prompts take it), or None after the last clause.
    pub fn next_prompt(&mut self, generated: &[u32]) -> Option<Vec<u32>> {
        let mut prompt = self.upcoming.pop_front()?;
        if self.append_gait {
            prompt.extend(generated.first());
        }
        self.clause_start = generated.len();
        Some(prompt)
    }

    /// Whether the whole text's prompt is still choosing the gait (no clause begun yet).
    pub fn choosing_gait(&self, generated: &[u32]) -> bool {
        self.append_gait && generated.len() == 1 && self.clause_start == 0
    }

    pub fn has_next(&self) -> bool {
        !self.upcoming.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chain_splits_at_its_sequence_words_in_order() {
        assert_eq!(
            split_clauses("walk forward 2 meters, then turn left and then spin twice"),
            ["walk forward 2 meters", "turn left", "spin twice"]
        );
        assert_eq!(
            split_clauses("Walk back, followed by turning right before stopping."),
            ["Walk back.", "turning right.", "stopping."]
        );
        assert_eq!(
            split_clauses("first strafe left; after that turn around. Then stop"),
            ["strafe left", "turn around", "stop"]
        );
        assert_eq!(
            split_clauses("stop, and after that walk on, after turn left, subsequently sit"),
            ["stop", "walk on", "turn left", "sit"]
        );
        assert_eq!(
            split_clauses("someone claps and after walks forward"),
            ["someone claps", "someone walks forward"]
        );
    }

    #[test]
    fn a_single_clause_stays_whole_and_words_containing_joiners_do_not_split() {
        for text in [
            "walk forward",
            "  walk forward slowly.  ",
            "walk to the theatre thence",
            "turn left then",
            "the athenaeum, then",
        ] {
            assert_eq!(split_clauses(text), [text], "{text}");
        }
    }

    #[test]
    fn later_clauses_get_the_first_clauses_subject() {
        assert_eq!(
            split_clauses(
                "the robot happily walks forward, then turns right and then the dog sits"
            ),
            [
                "the robot happily walks forward",
                "the robot turns right",
                "the dog sits"
            ]
        );
        assert_eq!(
            split_clauses("A person waves with their left hand, and afterwards walks forward."),
            [
                "A person waves with their left hand.",
                "A person walks forward."
            ]
        );
        assert_eq!(
            split_clauses("the robot walks forward before turning left"),
            ["the robot walks forward", "turning left"]
        );
    }

    #[test]
    fn a_long_chain_keeps_its_tail_in_the_last_clause() {
        let text = (0..12)
            .map(|i| format!("step {i}"))
            .collect::<Vec<_>>()
            .join(", then ");
        let clauses = split_clauses(&text);
        assert_eq!(clauses.len(), MAX_CLAUSES);
        assert_eq!(clauses[MAX_CLAUSES - 2], "step 6");
        assert_eq!(
            clauses[MAX_CLAUSES - 1],
            "step 7, then step 8, then step 9, then step 10, then step 11"
        );
    }

    #[test]
    fn the_plan_hands_out_prompts_in_order_with_the_answers_gait() {
        let prompts = vec![vec![1, 2], vec![3], vec![4, 5, 6]];
        let mut chosen_gait = ClausePlan::new(prompts.clone(), true);
        assert!(chosen_gait.choosing_gait(&[90]));
        assert_eq!(chosen_gait.next_prompt(&[90]), Some(vec![1, 2, 90]));
        assert!(!chosen_gait.choosing_gait(&[90]));
        assert_eq!(chosen_gait.next_prompt(&[90, 7, 8]), Some(vec![3, 90]));
        assert_eq!(chosen_gait.clause_start, 3);
        assert_eq!(
            chosen_gait.next_prompt(&[90, 7, 8, 9]),
            Some(vec![4, 5, 6, 90])
        );
        assert!(!chosen_gait.has_next());
        assert_eq!(chosen_gait.next_prompt(&[90]), None);

        let mut plain = ClausePlan::new(prompts[1..].to_vec(), false);
        assert!(!plain.choosing_gait(&[7]));
        assert_eq!(plain.next_prompt(&[7]), Some(vec![3]));
        assert_eq!(plain.next_prompt(&[7, 8]), Some(vec![4, 5, 6]));
        assert_eq!(plain.next_prompt(&[7, 8]), None);
    }
}
