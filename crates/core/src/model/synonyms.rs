//! Words the model never read, replaced by synonyms it did read.
//!
//! A model trained on a small corpus knows only that corpus's words: to it a synonym it never
//! saw ("rearward" for "backward") is a string of sub-word pieces without meaning. A bundle may
//! carry `synonyms.tsv`, one `word<TAB>replacement` line per word or phrase outside its
//! training texts whose meaning a word of them has (built from a thesaurus by the lab's `train
//! synonyms`); text prompts are rewritten with it before they are tokenised. Words and phrases
//! match whole and case-insensitively; a replacement keeps the first letter's case.
//!
//! A bundle may also carry `known_words.txt`, the words of its training texts. A word of a
//! prompt that is neither one of them (nor a form of one: "curved" for "curve") nor replaced
//! is left out: its sub-word pieces would otherwise be read for what they mean in the words the
//! model did see ("helps" ends like "hops" and "leaps", and read as a jump).

use std::collections::{BTreeSet, HashMap, HashSet};
use std::path::Path;

/// The replacements of one bundle (empty when it has no `synonyms.tsv`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Synonyms {
    replacements: HashMap<String, String>,
    /// Words in the longest phrase of the table.
    longest_phrase: usize,
    /// The words the model read in training; when known, other words without a replacement
    /// are left out of prompts.
    known: Option<KnownWords>,
}

/// A replaced word or phrase of a prompt; `read_as` is empty for a word left out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Replacement {
    pub word: String,
    pub read_as: String,
}

/// The words of a model's training texts, and their stems (a form of a known word is known:
/// its pieces mean what the word's do).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct KnownWords {
    words: BTreeSet<String>,
    stems: HashSet<String>,
}

impl KnownWords {
    /// The words of `texts` (see [`words`]), lower-cased.
    pub fn from_texts<'a>(texts: impl IntoIterator<Item = &'a str>) -> Self {
        let mut words = BTreeSet::new();
        for text in texts {
            words.extend(self::words(text).map(|(s, e)| text[s..e].to_lowercase()));
        }
        Self::from_words(words)
    }

    fn from_words(words: BTreeSet<String>) -> Self {
        let stems = words.iter().map(|w| stem(w)).collect();
        Self { words, stems }
    }

    /// One word per line, as `to_text` writes them.
    pub fn parse(text: &str) -> Result<Self, SynonymsError> {
        let mut words = BTreeSet::new();
        for (i, line) in text.lines().enumerate() {
            let word = line.trim();
            if word.is_empty() {
                continue;
            }
            let mut spans = self::words(word);
            if spans.next() != Some((0, word.len())) || spans.next().is_some() {
                return Err(SynonymsError::Line {
                    line: i + 1,
                    problem: format!("{word:?} is not one word"),
                });
            }
            words.insert(word.to_lowercase());
        }
        Ok(Self::from_words(words))
    }

    pub fn read(path: &Path) -> Result<Self, SynonymsError> {
        Self::parse(&std::fs::read_to_string(path)?)
    }

    pub fn to_text(&self) -> String {
        self.words.iter().map(|w| format!("{w}\n")).collect()
    }

    pub fn len(&self) -> usize {
        self.words.len()
    }

    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }

    /// `word` or a form of it is a known word (case-insensitive).
    pub fn knows(&self, word: &str) -> bool {
        let word = word.to_lowercase();
        self.words.contains(&word) || self.stems.contains(&stem(&word))
    }
}

/// A crude English stem: one inflectional suffix off ("-ies" as "-y"), a final doubled
/// consonant single, then a final "e", so that "curved", "curves" and "curve" meet, and
/// "hopping" and "hops"; at least three letters stay.
fn stem(word: &str) -> String {
    let mut stem: Vec<char> = word.chars().collect();
    for (suffix, replacement) in [("ies", "y"), ("ing", ""), ("ed", ""), ("es", ""), ("s", "")] {
        if let Some(base) = word.strip_suffix(suffix) {
            if base.chars().count() >= 3 {
                stem = base.chars().chain(replacement.chars()).collect();
                break;
            }
        }
    }
    let n = stem.len();
    if n > 3 && stem[n - 1] == stem[n - 2] && !"aeiou".contains(stem[n - 1]) {
        stem.pop();
    }
    if stem.len() > 3 && stem.last() == Some(&'e') {
        stem.pop();
    }
    stem.into_iter().collect()
}

/// A prompt after replacement.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rewritten {
    pub text: String,
    pub replacements: Vec<Replacement>,
}

#[derive(Debug, thiserror::Error)]
pub enum SynonymsError {
    #[error("line {line}: {problem}")]
    Line { line: usize, problem: String },
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

impl Synonyms {
    /// A table from `(word or phrase, replacement)` pairs; both are normalised to lower-case
    /// words separated by single spaces.
    pub fn new<'a>(pairs: impl IntoIterator<Item = (&'a str, &'a str)>) -> Self {
        let mut table = Self::default();
        for (word, read_as) in pairs {
            let word = normalise(word);
            table.longest_phrase = table.longest_phrase.max(word.split(' ').count());
            table.replacements.insert(word, normalise(read_as));
        }
        table
    }

    pub fn parse(text: &str) -> Result<Self, SynonymsError> {
        let mut pairs = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let problem = |problem: &str| SynonymsError::Line {
                line: i + 1,
                problem: problem.to_string(),
            };
            let (word, read_as) = line
                .split_once('\t')
                .ok_or_else(|| problem("expected `word<TAB>replacement`"))?;
            for field in [word, read_as] {
                if !is_phrase(field) {
                    return Err(problem(&format!(
                        "{field:?} is not words of letters, hyphens and apostrophes"
                    )));
                }
            }
            pairs.push((word, read_as));
        }
        Ok(Self::new(pairs))
    }

    pub fn read(path: &Path) -> Result<Self, SynonymsError> {
        Self::parse(&std::fs::read_to_string(path)?)
    }

    /// The same table, leaving out of prompts the words outside `known` that it has no
    /// replacement for.
    pub fn with_known_words(self, known: KnownWords) -> Self {
        Self {
            known: Some(known),
            ..self
        }
    }

    /// Words of the known-word list (0: none, every word is read).
    pub fn known_word_count(&self) -> usize {
        self.known.as_ref().map_or(0, KnownWords::len)
    }

    /// The table as `synonyms.tsv`, sorted.
    pub fn to_tsv(&self) -> String {
        let mut lines: Vec<String> = self
            .replacements
            .iter()
            .map(|(word, read_as)| format!("{word}\t{read_as}\n"))
            .collect();
        lines.sort();
        lines.concat()
    }

    pub fn len(&self) -> usize {
        self.replacements.len()
    }

    pub fn is_empty(&self) -> bool {
        self.replacements.is_empty()
    }

    pub fn get(&self, word: &str) -> Option<&str> {
        self.replacements.get(&normalise(word)).map(String::as_str)
    }

    /// `text` with every word or phrase of the table replaced, longest phrase first, and the
    /// words outside the known words left out (unless none of its words is known: a text in
    /// words the model never read is read as written).
    pub fn rewrite(&self, text: &str) -> Rewritten {
        let spans: Vec<(usize, usize)> = words(text).collect();
        // Per word: whether it may be left out (known words given, and it is not one of them).
        let unknown: Vec<bool> = match &self.known {
            Some(known) => spans
                .iter()
                .map(|&(s, e)| !known.knows(&text[s..e]))
                .collect(),
            None => vec![false; spans.len()],
        };
        let any_read = spans.iter().zip(&unknown).any(|(&(s, e), &unknown)| {
            !unknown || self.replacements.contains_key(&normalise(&text[s..e]))
        });
        let leave_out = |i: usize| any_read && unknown[i];
        let mut out = String::with_capacity(text.len());
        let mut replacements = Vec::new();
        let mut copied = 0;
        let mut i = 0;
        while i < spans.len() {
            let found = (1..=self.longest_phrase.min(spans.len() - i))
                .rev()
                .filter(|&n| joined_by_spaces(text, &spans[i..i + n]))
                .find_map(|n| {
                    let (start, end) = (spans[i].0, spans[i + n - 1].1);
                    let key = normalise(&text[start..end]);
                    self.replacements.get(&key).map(|r| (n, start, end, r))
                });
            let Some((n, start, end, read_as)) = found else {
                let (start, end) = spans[i];
                let word = &text[start..end];
                if leave_out(i) {
                    out.push_str(&text[copied..start]);
                    // One space goes with the word: before it, or else after it.
                    copied = if out.ends_with(' ') {
                        out.pop();
                        end
                    } else {
                        end + usize::from(text[end..].starts_with(' '))
                    };
                    replacements.push(Replacement {
                        word: word.to_string(),
                        read_as: String::new(),
                    });
                }
                i += 1;
                continue;
            };
            out.push_str(&text[copied..start]);
            let word = &text[start..end];
            if i > 0 && joined_by_spaces(text, &spans[i - 1..=i]) {
                let (a, b) = spans[i - 1];
                agree_article(&mut out, b - a, word, read_as);
            }
            out.push_str(&with_case_of(word, read_as));
            replacements.push(Replacement {
                word: word.to_string(),
                read_as: read_as.clone(),
            });
            copied = end;
            i += n;
        }
        out.push_str(&text[copied..]);
        Rewritten {
            text: out,
            replacements,
        }
    }
}

/// Byte spans of the words of `text`: runs of letters, with hyphens and apostrophes inside.
pub fn words(text: &str) -> impl Iterator<Item = (usize, usize)> + '_ {
    let mut chars = text.char_indices().peekable();
    std::iter::from_fn(move || {
        let (start, first) = chars.find(|(_, c)| c.is_alphabetic())?;
        let mut end = start + first.len_utf8();
        while let Some(&(i, c)) = chars.peek() {
            let joins = (c == '-' || c == '\'')
                && text[i + c.len_utf8()..]
                    .chars()
                    .next()
                    .is_some_and(char::is_alphabetic);
            if !(c.is_alphabetic() || joins) {
                break;
            }
            end = i + c.len_utf8();
            chars.next();
        }
        Some((start, end))
    })
}

/// Words separated by single spaces, nothing else.
fn is_phrase(field: &str) -> bool {
    field.split(' ').all(|piece| {
        let mut spans = words(piece);
        spans.next() == Some((0, piece.len())) && spans.next().is_none()
    })
}

/// Every phrase of at most `longest` words of `text` (words joined by spaces only), normalised
/// as the table's keys are: what a text offers for a table built from a corpus to leave alone.
pub fn phrases(text: &str, longest: usize) -> Vec<String> {
    let spans: Vec<(usize, usize)> = words(text).collect();
    let mut found = Vec::new();
    for i in 0..spans.len() {
        for n in 1..=longest.min(spans.len() - i) {
            if !joined_by_spaces(text, &spans[i..i + n]) {
                break;
            }
            found.push(normalise(&text[spans[i].0..spans[i + n - 1].1]));
        }
    }
    found
}

fn joined_by_spaces(text: &str, spans: &[(usize, usize)]) -> bool {
    spans
        .windows(2)
        .all(|w| text[w[0].1..w[1].0].chars().all(|c| c == ' '))
}

fn normalise(phrase: &str) -> String {
    phrase
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
        .to_lowercase()
}

/// The indefinite article by the spelling rule: "an" before a vowel letter.
fn article_for(word: &str) -> &'static str {
    match word.chars().next().map(|c| c.to_ascii_lowercase()) {
        Some('a' | 'e' | 'i' | 'o' | 'u') => "an",
        _ => "a",
    }
}

/// When `out` ends with an "a" / "an" of `article_len` bytes (then spaces) that agreed with
/// `word`, makes it agree with `replacement` ("an elated mood" -> "a happy mood"); an article
/// that did not follow the spelling rule ("an hour") is left as written.
fn agree_article(out: &mut String, article_len: usize, word: &str, replacement: &str) {
    let body = out.trim_end_matches(' ');
    let Some(start) = body.len().checked_sub(article_len) else {
        return;
    };
    let article = &body[start..];
    let wanted = article_for(replacement);
    if !article.eq_ignore_ascii_case(article_for(word)) || article.eq_ignore_ascii_case(wanted) {
        return;
    }
    let spaces = out[body.len()..].to_string();
    let replaced = with_case_of(article, wanted);
    out.truncate(start);
    out.push_str(&replaced);
    out.push_str(&spaces);
}

fn with_case_of(original: &str, replacement: &str) -> String {
    let mut chars = replacement.chars();
    match (original.chars().next(), chars.next()) {
        (Some(o), Some(first)) if o.is_uppercase() => first.to_uppercase().chain(chars).collect(),
        _ => replacement.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> Synonyms {
        Synonyms::new([
            ("rearward", "backward"),
            ("move back", "retreat"),
            ("anticlockwise", "counterclockwise"),
        ])
    }

    #[test]
    fn replaces_whole_words_and_phrases_keeping_the_rest() {
        let r = table().rewrite("Move back 2 m, then turn anticlockwise; walk rearward!");
        assert_eq!(
            r.text,
            "Retreat 2 m, then turn counterclockwise; walk backward!"
        );
        let pairs: Vec<(&str, &str)> = r
            .replacements
            .iter()
            .map(|r| (r.word.as_str(), r.read_as.as_str()))
            .collect();
        assert_eq!(
            pairs,
            [
                ("Move back", "retreat"),
                ("anticlockwise", "counterclockwise"),
                ("rearward", "backward")
            ]
        );
    }

    #[test]
    fn an_article_follows_its_replaced_word() {
        let t = Synonyms::new([
            ("elated", "happy"),
            ("gleeful", "excited"),
            ("hour", "minute"),
        ]);
        assert_eq!(t.rewrite("in an elated mood").text, "in a happy mood");
        assert_eq!(t.rewrite("An elated dog").text, "A happy dog");
        assert_eq!(t.rewrite("a gleeful trot").text, "an excited trot");
        // Articles that did not follow the spelling rule, and other words, stay as written.
        assert_eq!(t.rewrite("for an hour").text, "for an minute");
        assert_eq!(t.rewrite("banana elated").text, "banana happy");
        assert_eq!(t.rewrite("an, elated").text, "an, happy");
    }

    #[test]
    fn leaves_parts_of_words_and_split_phrases_alone() {
        let t = table();
        for text in [
            "walk rearwardly",
            "move, back up",
            "unrearward",
            "move\nback",
            "",
        ] {
            let r = t.rewrite(text);
            assert_eq!(r.text, text);
            assert!(r.replacements.is_empty());
        }
    }

    #[test]
    fn words_the_model_never_read_are_left_out() {
        let known = KnownWords::from_texts(["a person hops, then walks along a curve."]);
        let t = table().with_known_words(known);
        let r = t.rewrite("Which person helps, then walks rearward along a curved path?");
        assert_eq!(r.text, "person, then walks backward along a curved?");
        let left_out: Vec<&str> = r
            .replacements
            .iter()
            .filter(|r| r.read_as.is_empty())
            .map(|r| r.word.as_str())
            .collect();
        assert_eq!(left_out, ["Which", "helps", "path"]);
        // Forms of known words are known; a text with no known word is read as written.
        assert_eq!(t.rewrite("hopping a person").text, "hopping a person");
        assert_eq!(t.rewrite("bonjour, ça va").text, "bonjour, ça va");
        assert_eq!(t.rewrite("3 m").text, "3 m");
    }

    #[test]
    fn stems_join_the_forms_of_a_word() {
        for (a, b) in [
            ("curved", "curve"),
            ("hops", "hopping"),
            ("hurries", "hurry"),
            ("stopped", "stops"),
        ] {
            assert_eq!(stem(a), stem(b), "{a} {b}");
        }
        assert_ne!(stem("helps"), stem("hops"));
        assert_eq!(stem("bees"), "bee");
    }

    #[test]
    fn known_words_parse_what_they_write() {
        let known = KnownWords::from_texts(["Walk back, then side-step!"]);
        assert_eq!(known.to_text(), "back\nside-step\nthen\nwalk\n");
        assert_eq!(KnownWords::parse(&known.to_text()).unwrap(), known);
        assert!(KnownWords::parse("walk\ntwo words\n").is_err());
    }

    #[test]
    fn phrases_stop_at_punctuation() {
        assert_eq!(
            phrases("Walk  back, now", 2),
            ["walk", "walk back", "back", "now"]
        );
    }

    #[test]
    fn words_are_letters_with_inner_hyphens_and_apostrophes() {
        let text = "side-step, don't -go- 3x é";
        let found: Vec<&str> = words(text).map(|(s, e)| &text[s..e]).collect();
        assert_eq!(found, ["side-step", "don't", "go", "x", "é"]);
    }

    #[test]
    fn parses_what_it_writes_and_rejects_malformed_lines() {
        let t = table();
        assert_eq!(Synonyms::parse(&t.to_tsv()).unwrap(), t);
        assert_eq!(t.get("Move  Back"), Some("retreat"));
        for bad in [
            "rearward backward",
            "rear ward\t",
            "3 m\tthree meters",
            "a\tb,c",
        ] {
            assert!(Synonyms::parse(bad).is_err(), "{bad:?} parsed");
        }
    }
}
