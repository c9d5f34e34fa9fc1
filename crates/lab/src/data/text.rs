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

/// Present participle of a verb phrase's first word ("run forward" -> "running forward",
/// "move back" -> "moving back", "pivot left" -> "pivoting left").
pub(crate) fn gerund(phrase: &str) -> String {
    let (verb, rest) = phrase.split_once(' ').unwrap_or((phrase, ""));
    let is_vowel = |c: char| "aeiou".contains(c);
    let chars: Vec<char> = verb.chars().collect();
    let vowel_groups = chars
        .iter()
        .enumerate()
        .filter(|&(i, &c)| is_vowel(c) && (i == 0 || !is_vowel(chars[i - 1])))
        .count();
    let ing = if let Some(stem) = verb.strip_suffix("ie") {
        format!("{stem}ying")
    } else if verb.ends_with('e') && !verb.ends_with("ee") && verb.len() > 2 {
        format!("{}ing", &verb[..verb.len() - 1])
    } else if let [.., a, b, c] = chars[..] {
        // One-syllable words ending consonant-vowel-consonant double it (run -> running), as
        // do compounds of "step" (sidestep -> sidestepping).
        let cvc = !is_vowel(a) && is_vowel(b) && !"aeiouwxy".contains(c);
        let doubles = cvc && (vowel_groups == 1 || verb.ends_with("step"));
        if doubles {
            format!("{verb}{c}ing")
        } else {
            format!("{verb}ing")
        }
    } else {
        format!("{verb}ing")
    };
    if rest.is_empty() {
        ing
    } else {
        format!("{ing} {rest}")
    }
}

/// A number in words: whole numbers below 1,000 and halves ("two and a half"); `None`
/// otherwise.
pub(crate) fn number_words(value: f32) -> Option<String> {
    let whole = value.floor();
    let fraction = value - whole;
    if !(0.0..1000.0).contains(&value) {
        return None;
    }
    let half = (fraction - 0.5).abs() < 1e-3;
    if fraction > 1e-3 && !half {
        return None;
    }
    let whole = whole as u32;
    if half {
        return (whole > 0).then(|| format!("{} and a half", whole_words(whole)));
    }
    Some(whole_words(whole))
}

fn whole_words(n: u32) -> String {
    const ONES: [&str; 20] = [
        "zero",
        "one",
        "two",
        "three",
        "four",
        "five",
        "six",
        "seven",
        "eight",
        "nine",
        "ten",
        "eleven",
        "twelve",
        "thirteen",
        "fourteen",
        "fifteen",
        "sixteen",
        "seventeen",
        "eighteen",
        "nineteen",
    ];
    const TENS: [&str; 10] = [
        "", "", "twenty", "thirty", "forty", "fifty", "sixty", "seventy", "eighty", "ninety",
    ];
    match n {
        0..=19 => ONES[n as usize].to_owned(),
        20..=99 => match n % 10 {
            0 => TENS[(n / 10) as usize].to_owned(),
            ones => format!("{}-{}", TENS[(n / 10) as usize], ONES[ones as usize]),
        },
        _ => match n % 100 {
            0 => format!("{} hundred", ONES[(n / 100) as usize]),
            rest => format!(
                "{} hundred and {}",
                ONES[(n / 100) as usize],
                whole_words(rest)
            ),
        },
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
    fn participles_follow_english_spelling() {
        assert_eq!(gerund("run forward"), "running forward");
        assert_eq!(gerund("move back"), "moving back");
        assert_eq!(gerund("pivot left"), "pivoting left");
        assert_eq!(gerund("step"), "stepping");
        assert_eq!(gerund("walk"), "walking");
        assert_eq!(gerund("swivel"), "swiveling");
        assert_eq!(gerund("stay put"), "staying put");
        assert_eq!(gerund("freeze"), "freezing");
        assert_eq!(gerund("flee"), "fleeing");
        assert_eq!(gerund("tie"), "tying");
        assert_eq!(gerund("go"), "going");
        assert_eq!(gerund("sit down"), "sitting down");
        assert_eq!(gerund("side-step"), "side-stepping");
        assert_eq!(gerund("sidestep"), "sidestepping");
    }

    #[test]
    fn numbers_in_words() {
        assert_eq!(number_words(2.0).as_deref(), Some("two"));
        assert_eq!(number_words(1.5).as_deref(), Some("one and a half"));
        assert_eq!(number_words(45.0).as_deref(), Some("forty-five"));
        assert_eq!(number_words(90.0).as_deref(), Some("ninety"));
        assert_eq!(
            number_words(135.0).as_deref(),
            Some("one hundred and thirty-five")
        );
        assert_eq!(
            number_words(270.0).as_deref(),
            Some("two hundred and seventy")
        );
        assert_eq!(number_words(0.5), None);
        assert_eq!(number_words(1.25), None);
    }

    #[test]
    fn numbers_drop_needless_decimals() {
        assert_eq!(number(2.0), "2");
        assert_eq!(number(1.5), "1.5");
        assert_eq!(number(2.98), "3");
        assert_eq!(number(2.4), "2.4");
    }
}
