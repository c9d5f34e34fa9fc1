//! Phrase tables shared by the caption writers: each entry has a stable id (recorded in every
//! caption that uses it) and a flag saying whether only the test split may use it.

use super::rng::{below, SampleRng};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Variant {
    pub id: &'static str,
    pub text: &'static str,
    pub held_out: bool,
}

pub(crate) const fn seen(id: &'static str, text: &'static str) -> Variant {
    Variant {
        id,
        text,
        held_out: false,
    }
}

pub(crate) const fn held(id: &'static str, text: &'static str) -> Variant {
    Variant {
        id,
        text,
        held_out: true,
    }
}

/// Which variants a slot may draw from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Slot {
    /// Only variants that training may see.
    Seen,
    /// Any variant (test captions).
    Any,
    /// Only test-only variants (the slot that makes a test caption novel).
    HeldOut,
}

/// An index into `table` allowed by `slot`; a table without such variants yields index 0,
/// which the tables are laid out to make a seen variant.
pub(crate) fn choose(rng: &mut SampleRng, table: &[Variant], slot: Slot) -> usize {
    let allowed: Vec<usize> = (0..table.len())
        .filter(|&i| match slot {
            Slot::Seen => !table[i].held_out,
            Slot::Any => true,
            Slot::HeldOut => table[i].held_out,
        })
        .collect();
    allowed.get(below(rng, allowed.len())).copied().unwrap_or(0)
}

/// The entry at `index`, or the first one for an index from another table; `None` only for
/// an empty table.
pub(crate) fn entry(table: &[Variant], index: usize) -> Option<&Variant> {
    table.get(index).or_else(|| table.first())
}

pub(crate) fn held_out_ids(tables: &[&[Variant]]) -> Vec<&'static str> {
    tables
        .iter()
        .flat_map(|table| table.iter())
        .filter(|v| v.held_out)
        .map(|v| v.id)
        .collect()
}

/// Third person singular of a verb phrase's first word ("go straight" -> "goes straight").
pub(crate) fn third_person(phrase: &str) -> String {
    let (verb, rest) = phrase.split_once(' ').unwrap_or((phrase, ""));
    let consonant_y = verb.ends_with('y')
        && !verb
            .chars()
            .rev()
            .nth(1)
            .is_some_and(|c| "aeiou".contains(c));
    let conjugated = if ["s", "sh", "ch", "x", "z", "o"]
        .iter()
        .any(|end| verb.ends_with(end))
    {
        format!("{verb}es")
    } else if consonant_y {
        format!("{}ies", &verb[..verb.len() - 1])
    } else {
        format!("{verb}s")
    };
    if rest.is_empty() {
        conjugated
    } else {
        format!("{conjugated} {rest}")
    }
}

/// "2", "1.5": whole numbers without a decimal point.
pub(crate) fn number(value: f32) -> String {
    if (value - value.round()).abs() < 0.05 {
        format!("{:.0}", value.round())
    } else {
        format!("{value:.1}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verbs_conjugate() {
        assert_eq!(third_person("go straight"), "goes straight");
        assert_eq!(third_person("walk forward"), "walks forward");
        assert_eq!(third_person("do a pirouette"), "does a pirouette");
        assert_eq!(third_person("back up"), "backs up");
        assert_eq!(third_person("pause"), "pauses");
        assert_eq!(third_person("stay"), "stays");
        assert_eq!(third_person("hurry"), "hurries");
        assert_eq!(third_person("reach"), "reaches");
    }

    #[test]
    fn numbers_drop_needless_decimals() {
        assert_eq!(number(2.0), "2");
        assert_eq!(number(1.5), "1.5");
        assert_eq!(number(2.98), "3");
        assert_eq!(number(2.4), "2.4");
    }
}
