#!/usr/bin/env python3
"""Derives the lexicon tables of the synthetic dataset from WordNet 3.0 and VADER.

    python3 scripts/lexicon/derive.py WORDNET_DIR VADER_LEXICON GRAMMAR_WORDS OUT_DIR

WORDNET_DIR holds WordNet's index.* and data.* files (Debian/Ubuntu: `apt-get install
wordnet-base`, /usr/share/wordnet). VADER_LEXICON is vader_lexicon.txt of the vaderSentiment
package (`pip install vaderSentiment`). GRAMMAR_WORDS lists the words the dataset's grammar
writes, one per line (`scripts/lexicon/grammar_words.py`). OUT_DIR receives words.tsv, sentiment.tsv and
thesaurus.tsv (see crates/lab/data/lexicon/README.md). The output depends only on the inputs: rerunning it on
the same releases gives the same bytes.

Words are taken from hand-chosen seed synsets (named like NLTK: lemma.pos.NN = the NN-th
sense of lemma in WordNet's index), never from a lemma's every sense, so that junk senses
(`strafe` = attack from the air, `sidestep` = evade) stay out. A few words a robot operator
says but WordNet does not have in the fitting sense are added by hand and marked `manual`.
"""

import hashlib
import re
import sys
from pathlib import Path

POS_FILES = {"v": "verb", "r": "adv", "a": "adj", "n": "noun"}

# group -> (seed synsets, words dropped from them, words added by hand)
WORD_GROUPS = {
    # Locomotion verbs usable with any direction word ("walk backward", "move sideways").
    "verb.move": (["walk.v.01", "move.v.01", "step.v.01"], ["locomote"], []),
    # Verbs that already say "onward" and only take forward directions.
    "verb.advance": (
        ["advance.v.01", "proceed.v.02", "head.v.01", "stride.v.01", "march.v.03"],
        ["progress", "pass_on", "move_on", "march_on", "go_on", "go_forward"],
        [],
    ),
    # Fast locomotion: the verb itself says the pace is fast. Gait verbs (trot, gallop) are
    # left out: the gait token follows sentiment words, as in the paper.
    "verb.run": (
        ["run.v.01", "jog.v.03", "sprint.v.01", "dash.v.01", "hurry.v.02", "rush.v.01"],
        ["scoot", "scud", "flash", "shoot", "look_sharp", "festinate", "hotfoot", "hie",
         "speed", "pelt_along", "rush_along", "cannonball_along", "bucket_along",
         "belt_along", "step_on_it"],
        [],
    ),
    # Slow locomotion: the verb itself says the pace is slow.
    "verb.slow": (
        ["stroll.v.01", "amble.v.01", "inch.v.01", "tiptoe.v.01"],
        ["mosey", "edge", "tip", "tippytoe"],
        [],
    ),
    # Moving backward without a direction word ("back up", "retreat").
    "verb.retreat": (
        ["back_up.v.02", "retreat.v.01"],
        ["back_down", "pull_away", "recede", "retire"],
        ["reverse"],
    ),
    # Moving sideways without a direction word; WordNet's senses of these are others.
    "verb.sidestep": (["shift.v.02", "slide.v.03"], ["dislodge", "reposition"],
                      ["sidestep", "side-step", "strafe"]),
    "verb.turn": (
        ["turn.v.01", "rotate.v.01", "pivot.v.01", "wheel.v.01", "swing.v.03"],
        ["revolve", "go_around"],
        [],
    ),
    "verb.spin": (["spin.v.01", "twirl.v.01", "pirouette.v.01"],
                  ["reel", "gyrate", "swirl", "twiddle"], []),
    "verb.arc": (["swerve.v.01", "curve.v.04"], ["sheer", "trend", "slue", "slew", "cut",
                                                  "crook"], []),
    "verb.circle": (["circle.v.02", "loop.v.01"], ["circulate"], []),
    "verb.stop": (
        ["stop.v.01", "freeze.v.01", "pause.v.02", "wait.v.01", "stay.v.02"],
        ["intermit", "break", "stick", "stick_around", "stay"],
        ["stand still", "hold still"],
    ),
    # Human actions.
    "verb.jump": (["jump.v.01", "hop.v.01"], ["hop-skip"], []),
    "verb.squat": (["squat.v.01", "duck.v.01"], ["scrunch", "scrunch_up", "hunker"], []),
    "verb.raise": (["raise.v.02"], ["elevate", "get_up", "bring_up"], []),
    "verb.kick": (["kick.v.04"], [], []),
    "verb.clap": (["clap.v.03", "clap.v.04"], ["spat", "acclaim"], []),
    "verb.bow": (["bow.v.01", "bow.v.03"], [], []),
    "verb.stretch": (["stretch.v.02"], [], []),
    "verb.sit": (["sit.v.03"], [], []),
    # Manner and degree adverbs.
    "adv.slow": (["slowly.r.01", "gently.r.01", "leisurely.r.01", "cautiously.r.01"],
                 ["easy", "tardily", "at_leisure", "slow"], []),
    "adv.fast": (["quickly.r.01", "fast.r.01", "briskly.r.01", "swiftly.r.01",
                  "hurriedly.r.01"],
                 ["chop-chop", "apace", "fleetly", "in_haste"], []),
    # Degree adverbs of small turns ("turn slightly left"); "a little" and "a bit" are amount
    # phrases of the grammar instead.
    "adv.slight": (["slightly.r.01"], ["more_or_less"], []),
    # Directions.
    "dir.forward": (["forward.r.01", "forward.r.04"],
                    ["frontward", "frontwards", "forrad", "forrard", "forrader"], []),
    "dir.backward": (["backward.r.01"], [], []),
    "dir.sideways": (["sideways.r.03"], ["sideway"], []),
    "dir.clockwise": (["clockwise.r.01"], [], []),
    "dir.counterclockwise": (["counterclockwise.r.01"], [], ["counter-clockwise"]),
}

# Sentiment classes: seed synsets whose words (and, for adjectives, the satellites similar to
# them; for adverbs, those derived from such adjectives) are candidates, the VADER mean
# valence a candidate needs (None: any, calm words are mildly positive in VADER), and the
# candidates dropped by hand (another sense dominates: "bright", "dead", "cool").
SENTIMENT_CLASSES = {
    # Selects the bounding (gallop) gait.
    "excited": (
        ["happy.a.01", "joyful.a.01", "joyous.a.01", "cheerful.a.01", "excited.a.01",
         "elated.a.01", "enthusiastic.a.01", "merry.a.01", "glad.a.01", "playful.a.01",
         "energetic.a.01", "lively.a.01",
         "happily.r.01", "joyfully.r.01", "cheerfully.r.01", "excitedly.r.01",
         "enthusiastically.r.01", "eagerly.r.01", "playfully.r.01", "energetically.r.01",
         "exuberantly.r.01", "ecstatically.r.01", "jubilantly.r.01", "gleefully.r.01"],
        1.5,
        ["prosperous", "bright", "sunny", "blessed", "alive", "beatific", "ardent",
         "smartly"],
    ),
    # Moods that keep the trot gait.
    "negative": (
        ["sad.a.01", "unhappy.a.01", "sorrowful.a.01", "angry.a.01", "afraid.a.01",
         "tired.a.01", "bored.a.01", "depressed.a.01", "gloomy.a.01",
         "sadly.r.01", "sorrowfully.r.01", "angrily.r.01", "wearily.r.01", "gloomily.r.01",
         "miserably.r.01", "fearfully.r.01", "glumly.r.01", "dejectedly.r.01"],
        -1.0,
        ["dead", "low", "sore", "worn", "ill", "tragic", "tragical", "heartbreaking",
         "grievous", "suffering", "tortured", "numb", "tragically"],
    ),
    "calm": (
        ["calm.a.01", "relaxed.a.01", "peaceful.a.01", "placid.a.01", "composed.a.01",
         "calmly.r.01", "peacefully.r.01", "quietly.r.03", "serenely.r.01", "patiently.r.01",
         "placidly.r.01", "tranquilly.r.01"],
        None,
        ["cool"],
    ),
}

# A quarter of the lemmas are test-only: those whose SHA-1 begins with a byte divisible by 4.
# The rule depends on the word alone, so a test-only word is test-only in every group and
# in the robot and human captions alike. The first word of every group (its head: walk,
# turn, forward, ...) and the first word of its first seed always stay in training.
HELD_OUT_MODULUS = 4


def held_out(word, heads):
    return word not in heads and hashlib.sha1(word.encode()).digest()[0] % HELD_OUT_MODULUS == 0


class WordNet:
    def __init__(self, root):
        self.root = Path(root)
        self.index = {pos: self._index(name) for pos, name in POS_FILES.items()}
        self.data = {pos: (self.root / f"data.{name}").read_bytes()
                     for pos, name in POS_FILES.items()}

    def _index(self, name):
        senses = {}
        for line in (self.root / f"index.{name}").read_text().splitlines():
            if line.startswith(" "):
                continue
            fields = line.split()
            pointer_count = int(fields[3])
            offsets = fields[4 + pointer_count + 2:]
            senses[fields[0]] = offsets
        return senses

    def synset(self, pos, offset):
        words, pointers, gloss = self._parse(pos, offset)
        return words, [(symbol, target, part) for symbol, target, part, _ in pointers], gloss

    def _parse(self, pos, offset):
        """The synset's words, its pointers (symbol, target synset, target part of speech,
        source/target word numbers as 4 hex digits) and its gloss."""
        data = self.data[pos]
        start = int(offset)
        line = data[start:data.index(b"\n", start)].decode()
        head, gloss = line.split(" | ", 1)
        fields = head.split()
        word_count = int(fields[3], 16)
        words = [re.sub(r"\(.*\)$", "", fields[4 + 2 * i]) for i in range(word_count)]
        at = 4 + 2 * word_count
        pointers = []
        for i in range(int(fields[at])):
            symbol, target, target_pos, ends = fields[at + 1 + 4 * i: at + 5 + 4 * i]
            pointers.append((symbol, target, "a" if target_pos == "s" else target_pos, ends))
        return words, pointers, gloss

    def lexicographer_file(self, pos, offset):
        data = self.data[pos]
        start = int(offset)
        return int(data[start:start + 16].split()[1])

    def derivations(self, pos, offset):
        """The synset's derivational pointers ("+"), word to word: (source word, target synset,
        target part of speech, target word), the words spelled as in the synsets."""
        words, pointers, _ = self._parse(pos, offset)
        found = []
        for symbol, target, target_pos, ends in pointers:
            if symbol == "+":
                source, target_word = int(ends[:2], 16), int(ends[2:], 16)
                target_words = self.synset(target_pos, target)[0]
                found.append((words[source - 1], target, target_pos, target_words[target_word - 1]))
        return found

    def seed(self, name):
        lemma, pos, sense = name.rsplit(".", 2)
        offsets = self.index[pos].get(lemma, [])
        if int(sense) > len(offsets):
            raise SystemExit(f"no sense {name}")
        return pos, offsets[int(sense) - 1]


def phrase(word):
    return word.replace("_", " ")


def word_groups(wordnet):
    rows = []
    for group, (seeds, dropped, manual) in WORD_GROUPS.items():
        # Hand-added words first: where a group has them, WordNet lacks its usual word.
        seen = [(word, "manual") for word in manual]
        for name in seeds:
            pos, offset = wordnet.seed(name)
            words, _, gloss = wordnet.synset(pos, offset)
            print(f"{group:18} {name:22} {words} | {gloss[:60]}", file=sys.stderr)
            for word in words:
                if word not in dropped and word not in [w for w, _ in seen]:
                    seen.append((word, name))
        rows.extend((group, phrase(word), source) for word, source in seen)
    return rows


def sentiment_words(wordnet, vader):
    rows = []
    taken = set()
    for mood, (seeds, least, dropped) in SENTIMENT_CLASSES.items():
        adjective_synsets, adverbs = set(), set()
        for name in seeds:
            pos, offset = wordnet.seed(name)
            words, pointers, _ = wordnet.synset(pos, offset)
            if pos == "r":
                adverbs.update(words)
                continue
            adjective_synsets.add(offset)
            adjective_synsets.update(
                target for symbol, target, target_pos in pointers
                if symbol == "&" and target_pos == "a"
            )
        adjectives = {w for offset in adjective_synsets for w in wordnet.synset("a", offset)[0]}
        adverbs.update(derived_adverbs(wordnet, adjective_synsets))
        for part, words in (("adj", adjectives), ("adv", adverbs)):
            for word in sorted(words):
                score = vader.get(word)
                # VADER's lexicon doubles as a list of common words: rarer ones stay out.
                if score is None or word in dropped or word in taken:
                    continue
                if not re.fullmatch(r"[a-z]+", word) or not valence_fits(score, least):
                    continue
                taken.add(word)
                rows.append((word, part, mood, f"{score:.1f}"))
    return rows


def valence_fits(score, least):
    if least is None:
        return True
    return score >= least if least > 0 else score <= least


def derived_adverbs(wordnet, adjective_synsets):
    """Adverbs WordNet derives (pertainym pointer) from one of the given adjective synsets."""
    found = set()
    for line in wordnet.data["r"].decode().splitlines():
        if line.startswith(" "):
            continue
        words, pointers, _ = wordnet.synset("r", line.split(" ", 1)[0])
        if any(symbol == "\\" and target_pos == "a" and target in adjective_synsets
               for symbol, target, target_pos in pointers):
            found.update(words)
    return found


# A lemma's synonyms are looked for among its most frequent senses only (WordNet orders a
# lemma's senses by frequency): rarer senses ("operate" = "run") would map common words astray.
THESAURUS_SENSES = 3
# Negative mood words a word of VADER valence this low or lower may stand for (nearest valence
# first). Positive valence is no guide to the gait: calm words ("relaxed", "gently") score as
# high as excited ones, so positive words get synonyms from WordNet alone.
THESAURUS_NEGATIVE_VALENCE = -1.0
THESAURUS_MOOD_CANDIDATES = 6


# Grammar words that stand for no meaning a synonym could carry: WordNet's senses of them
# ("then" = that time, "one" = ace, "have" = own) would turn users' words into them.
FUNCTION_WORDS = {
    "about-face", "and", "are", "been", "being", "can", "could", "did", "does", "for", "from",
    "had", "has", "have", "her", "him", "his", "how", "into", "its", "just", "may", "might",
    "more", "most", "must", "not", "onto", "our", "over", "shall", "she", "should", "some",
    "than", "that", "the", "their", "them", "then", "these", "they", "this", "those", "very",
    "was", "were", "what", "when", "where", "which", "who", "why", "will", "with", "would",
    "you", "your", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine",
    "ten", "eleven", "twelve", "twenty", "thirty", "forty", "fifty", "sixty", "ninety",
    "hundred", "half", "quarter", "third",
    # The grammar's sides: WordNet's other senses of them ("remaining", "correct") would turn
    # a user's words into a direction.
    "left", "right",
}
# Verbs whose inflections are kept out: their forms are grammar words of their own.
AUXILIARY_VERBS = {"be", "have", "do"}
# Parts of speech in which a grammar word outside the tables stands for another word: those of
# a command's actions, their manner and their order ("subsequently" -> "after"). The grammar's
# nouns and adjectives name things and amounts, and a synonym there turns a user's word into
# one of them ("in total" into "in full", "halting" into "game").
GRAMMAR_PARTS = {"v", "r"}


def thesaurus(wordnet, vader, words, moods, grammar):
    """For every WordNet lemma with a word of the grammar among its synonyms, those words,
    most likely first: its own synsets; for adjectives, the synsets they are similar to; for
    adverbs, the adjective they derive from, then adjectives similar to it and their adverbs;
    then, for adjectives and adverbs of strongly negative VADER valence, the tables' negative
    mood words of that part of speech. A synonym counts only in a sense that is frequent for
    both words (among the first THESAURUS_SENSES of each) and, for the mood words, in the part
    of speech the table uses them in: "fairly" is "jolly" only in a sense no one means by
    "jolly". Verbs and nouns also get rows for their inflected forms ("halting" -> "stopping",
    "stoping"): every spelling a candidate may have, for the bundle's synonyms to keep the one
    its training texts use."""
    forms = Inflections(wordnet)
    allowed = {}
    for word in grammar:
        if len(word) >= 3 and word not in FUNCTION_WORDS:
            bases = forms.lemmas(word)
            # "advancing" makes "advance" a candidate, whose forms the inflected rows offer;
            # "waiting" itself is a verb form of the grammar, not the adjective ("ready").
            for base in bases:
                allowed[base] = set(GRAMMAR_PARTS)
            allowed.setdefault(word, set() if bases else set(GRAMMAR_PARTS))
    # The tables' words count in their table's part of speech only: "backward" is no synonym
    # of "retarded".
    parts = {"verb": {"v"}, "adv": {"r"}, "dir": {"r"}}
    for group, word, _ in words:
        allowed[word] = set()
    for group, word, _ in words:
        allowed[word] |= parts[group.split(".")[0]]
    for word, part, _, _ in moods:
        allowed[word] = {"r" if part == "adv" else "a"}
    adverbs_of = adverbs_by_adjective(wordnet)
    dropped = {phrase(w) for _, cut, _ in WORD_GROUPS.values() for w in cut}
    dropped |= {w for _, _, cut in SENTIMENT_CLASSES.values() for w in cut}

    def senses(pos, offset):
        return [(w, pos, offset) for w in wordnet.synset(pos, offset)[0]]

    rows = {}
    for pos in ("v", "r", "a", "n"):
        for lemma, offsets in wordnet.index[pos].items():
            word = phrase(lemma)
            found = rows.setdefault(word, {}).setdefault(pos, [])
            # A word the tables dropped by hand has another sense that dominates ("speed": "at
            # full speed").
            if word in dropped or word in FUNCTION_WORDS:
                continue
            for offset in offsets[:THESAURUS_SENSES]:
                found.extend(senses(pos, offset))
                pointers = wordnet.synset(pos, offset)[1]
                if pos == "a":
                    found.extend(w for t in targets(pointers, "&", "a") for w in senses("a", t))
                if pos == "r":
                    # The adjective an adverb derives from says what the adverb says; similar
                    # adjectives and their adverbs say something near it ("briskly" for
                    # "energetically"), so they come after it.
                    for adjective in targets(pointers, "\\", "a"):
                        similar = targets(wordnet.synset("a", adjective)[1], "&", "a")
                        found.extend(adverbs_of.get(adjective, []))
                        found.extend(senses("a", adjective))
                        found.extend(w for t in similar for w in senses("a", t))
                        found.extend(w for t in similar for w in adverbs_of.get(t, []))
            score = vader.get(word)
            if pos in ("r", "a") and score is not None and score <= THESAURUS_NEGATIVE_VALENCE:
                part = "adv" if pos == "r" else "adj"
                same = sorted((abs(float(s) - score), w) for w, p, m, s in moods
                              if p == part and m == "negative")
                found.extend((w, None, None) for _, w in same[:THESAURUS_MOOD_CANDIDATES])

    def fits(candidate, pos, offset):
        if pos is None:
            return True
        frequent = wordnet.index[pos].get(candidate.replace(" ", "_"), [])[:THESAURUS_SENSES]
        return pos in allowed[candidate] and offset in frequent

    table_words = {w for _, w, _ in words} | {w for w, _, _, _ in moods}

    def candidates(word, found):
        chosen = []
        for w, pos, offset in found:
            candidate = phrase(w).lower()
            if candidate in allowed and candidate != word and candidate not in chosen \
                    and fits(candidate, pos, offset):
                chosen.append(candidate)
        # The tables' words first: a mood word stays a mood ("placid" is "tranquil" before
        # it is "still").
        return sorted(chosen, key=lambda c: c not in table_words)

    table = {}
    for word in sorted(rows):
        table.setdefault(word, []).extend(
            candidates(word, [f for pos in ("v", "r", "a", "n") for f in rows[word].get(pos, [])]))
    for word in sorted(rows):
        if word.split(" ")[0] in AUXILIARY_VERBS:
            continue
        for pos in ("v", "n"):
            bases = candidates(word, rows[word].get(pos, []))
            for form in forms.FORMS[pos]:
                spelled = [s for base in bases for s in forms.spellings(base, pos, form)]
                for key in forms.spellings(word, pos, form):
                    table.setdefault(key, []).extend(s for s in spelled if s != key)

    for phrase_to, directions in directions_as_places(wordnet, words).items():
        table.setdefault(phrase_to, []).extend(directions)
    for light_phrase, verbs in acts_with_light_verbs(wordnet, forms).items():
        # Only verbs a grammar word can stand for: the rows are for the bundle's synonyms.
        reachable = [v for v in verbs if v in allowed or table.get(v)]
        if reachable:
            table.setdefault(light_phrase, []).extend(reachable)

    lines = ["word\tcandidates"]
    for word in sorted(table):
        if not re.fullmatch(r"[a-z]+([ '-][a-z]+)*", word):
            continue
        unique = list(dict.fromkeys(table[word]))
        if unique:
            lines.append(f"{word}\t{','.join(unique)}")
    return lines


def directions_as_places(wordnet, words):
    """"to the rear" -> "back": a noun that shares a frequent sense with a direction of the
    tables, as the place a phrase goes to. Only the whole phrase is a row: the noun alone
    would carry the direction into the noun's other words ("rear" is also "nurture")."""
    directions = {w for group, w, _ in words if group.startswith("dir.")}

    def frequent(word):
        return set(wordnet.index["n"].get(word.replace(" ", "_"), [])[:THESAURUS_SENSES])

    places = {}
    for lemma, offsets in wordnet.index["n"].items():
        noun = phrase(lemma)
        if noun in directions or noun in FUNCTION_WORDS:
            continue
        for offset in offsets[:THESAURUS_SENSES]:
            for word in wordnet.synset("n", offset)[0]:
                direction = phrase(word).lower()
                if direction in directions and offset in frequent(direction):
                    places.setdefault(f"to the {noun}", []).append(direction)
    return places


# Verbs that lend their grammar to the noun of an act after them, the meaning being the noun's
# ("takes a leap" is "leaps"), by form, as in the verb inflections below (None: the bare verb).
# WordNet's lexicographer files (lexnames): noun.act; verb.body, verb.contact, verb.motion.
NOUN_ACT = 4
BODILY_VERBS = {29, 35, 38}
LIGHT_VERBS = {
    None: ("do", "give", "have", "make", "take"),
    "s": ("does", "gives", "has", "makes", "takes"),
    "ing": ("doing", "giving", "having", "making", "taking"),
    "ed": ("did", "done", "gave", "given", "had", "made", "took", "taken"),
}


def acts_with_light_verbs(wordnet, forms):
    """"takes a leap" -> "leaps": a light verb and a noun of an act (WordNet's noun.act) that
    is spelled as the verb of bodily motion it derives from (verb.motion, verb.body or
    verb.contact; WordNet's derivational pointer, word to word, in a sense frequent for both)
    is a row for that verb in the light verb's form. Only the whole phrase is a row: the noun
    alone is a thing as often as an act ("a wave" of the sea)."""

    def frequent(pos, word):
        return set(wordnet.index[pos].get(word.replace(" ", "_"), [])[:THESAURUS_SENSES])

    acts = set()
    for lemma, offsets in wordnet.index["n"].items():
        noun = phrase(lemma)
        if " " in noun or noun in FUNCTION_WORDS:
            continue
        for offset in offsets[:THESAURUS_SENSES]:
            if wordnet.lexicographer_file("n", offset) != NOUN_ACT:
                continue
            for source, verb_offset, pos, verb in wordnet.derivations("n", offset):
                if pos == "v" and phrase(source).lower() == noun \
                        and phrase(verb).lower() == noun and verb_offset in frequent("v", noun) \
                        and wordnet.lexicographer_file("v", verb_offset) in BODILY_VERBS:
                    acts.add(noun)
    rows = {}
    for form, lights in LIGHT_VERBS.items():
        for noun in sorted(acts):
            said = [noun] if form is None else forms.spellings(noun, "v", form)
            for light in lights:
                for article in articles(noun):
                    rows.setdefault(f"{light} {article} {noun}", []).extend(said)
    return rows


def articles(noun):
    """The indefinite articles written before a noun: by its first letter, both before a "u"
    ("a u-turn", "an upswing")."""
    if noun[0] == "u":
        return ("a", "an")
    return ("an",) if noun[0] in "aeio" else ("a",)


class Inflections:
    """English inflections of WordNet's verbs and nouns: WordNet's exception lists (irregular
    forms and doubled consonants: "ran", "stopping") and the regular suffix rules."""

    FORMS = {"v": ("s", "ing", "ed"), "n": ("s",)}
    # WordNet's detachment rules (morphy): inflected ending -> base ending.
    DETACH = {
        "v": [("s", ""), ("ies", "y"), ("es", "e"), ("es", ""), ("ed", "e"), ("ed", ""),
              ("ing", "e"), ("ing", "")],
        "n": [("s", ""), ("ses", "s"), ("xes", "x"), ("zes", "z"), ("ches", "ch"),
              ("shes", "sh"), ("men", "man"), ("ies", "y")],
    }

    def __init__(self, wordnet):
        self.wordnet = wordnet
        self.irregular = {}  # (base, pos, form) -> spellings
        self.base_of = {}  # (inflected, pos) -> bases
        for pos, name in (("v", "verb"), ("n", "noun")):
            for line in (wordnet.root / f"{name}.exc").read_text().splitlines():
                inflected, *bases = line.split()
                for base in bases:
                    form = self.form_of(inflected, pos)
                    self.irregular.setdefault((phrase(base), pos, form), []).append(
                        phrase(inflected))
                    self.base_of.setdefault((phrase(inflected), pos), set()).add(phrase(base))

    @staticmethod
    def form_of(inflected, pos):
        if pos == "n":
            return "s"
        head = inflected.split("_")[0]
        return "ing" if head.endswith("ing") else "s" if head.endswith("s") else "ed"

    def lemmas(self, word):
        """The verb and noun lemmas an inflected word may be a form of."""
        found = set()
        for pos in ("v", "n"):
            found |= self.base_of.get((word, pos), set())
            for ending, base in self.DETACH[pos]:
                if word.endswith(ending):
                    stem = word[: len(word) - len(ending)] + base
                    if stem and stem in self.wordnet.index[pos]:
                        found.add(stem)
        found.discard(word)
        return found

    def spellings(self, word, pos, form):
        """Every spelling of `word`'s `form`: a verb phrase inflects its first word ("standing
        still"), a noun phrase its last ("u-turns")."""
        parts = word.split(" ")
        at = 0 if pos == "v" else len(parts) - 1
        head = parts[at]
        heads = self.irregular.get((head, pos, form), []) + regular(head, form)
        spelled = self.irregular.get((word, pos, form), []) + [
            " ".join(parts[:at] + [s] + parts[at + 1:]) for s in heads]
        return list(dict.fromkeys(spelled))


def regular(word, form):
    """The regular spellings of a form, with the doubled final consonant as an alternative
    where the word ends consonant-vowel-consonant ("travelling" and "traveling")."""
    if form == "s":
        if re.search(r"(s|x|z|ch|sh)$", word):
            return [word + "es"]
        if re.search(r"[^aeiou]y$", word):
            return [word[:-1] + "ies"]
        return [word + "s"]
    suffix = "ing" if form == "ing" else "ed"
    if form == "ing" and word.endswith("ie"):
        return [word[:-2] + "ying"]
    if word.endswith("e") and not (form == "ing" and re.search(r"(ee|ye|oe)$", word)):
        return [word[:-1] + suffix]
    if form == "ed" and re.search(r"[^aeiou]y$", word):
        return [word[:-1] + "ied"]
    spelled = [word + suffix]
    if re.search(r"(^|[^aeiou])[aeiou][^aeiouwxy]$", word):
        spelled.append(word + word[-1] + suffix)
    return spelled


def targets(pointers, symbol, pos):
    return [target for s, target, target_pos in pointers if s == symbol and target_pos == pos]


def adverbs_by_adjective(wordnet):
    """Adjective synset -> (adverb, "r", adverb synset) for the adverbs WordNet derives from it
    (pertainym pointers)."""
    found = {}
    for line in wordnet.data["r"].decode().splitlines():
        if line.startswith(" "):
            continue
        offset = line.split(" ", 1)[0]
        words, pointers, _ = wordnet.synset("r", offset)
        for adjective in targets(pointers, "\\", "a"):
            found.setdefault(adjective, []).extend((w, "r", offset) for w in words)
    return found


def load_vader(path):
    scores = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        fields = line.split("\t")
        if len(fields) >= 2:
            scores[fields[0]] = float(fields[1])
    return scores


def main():
    if len(sys.argv) != 5:
        raise SystemExit(__doc__)
    wordnet = WordNet(sys.argv[1])
    vader = load_vader(sys.argv[2])
    grammar = Path(sys.argv[3]).read_text().split()
    out = Path(sys.argv[4])
    out.mkdir(parents=True, exist_ok=True)
    words = word_groups(wordnet)
    heads = {next(w for g, w, _ in words if g == group) for group in WORD_GROUPS}
    heads.update(phrase(wordnet.synset(*wordnet.seed(seeds[0]))[0][0])
                 for seeds, _, _ in WORD_GROUPS.values())
    lines = ["id\tgroup\tword\tsplit\tsource"]
    for group, word, source in words:
        split = "test" if held_out(word, heads) else "train"
        lines.append(f"{group}.{word.replace(' ', '_')}\t{group}\t{word}\t{split}\t{source}")
    (out / "words.tsv").write_text("\n".join(lines) + "\n")
    moods = sentiment_words(wordnet, vader)
    lines = ["id\tword\tpos\tmood\tvader\tsplit"]
    for word, part, mood, score in moods:
        split = "test" if held_out(word, {"happily", "calmly", "sadly"}) else "train"
        lines.append(f"mood.{mood}.{word}\t{word}\t{part}\t{mood}\t{score}\t{split}")
    (out / "sentiment.tsv").write_text("\n".join(lines) + "\n")
    synonyms = thesaurus(wordnet, vader, words, moods, grammar)
    (out / "thesaurus.tsv").write_text("\n".join(synonyms) + "\n")
    print(f"{len(words)} words, {len(moods)} sentiment words, {len(synonyms) - 1} thesaurus "
          "entries", file=sys.stderr)


if __name__ == "__main__":
    main()
