#!/usr/bin/env python3
"""Derives distractors.tsv, the words `train gpt --distractor-share` inserts into prompts.

    python3 scripts/lexicon/distractors.py WORDNET_DIR OUT_DIR

WORDNET_DIR holds WordNet 3.0's index.* and data.* files (Debian/Ubuntu: `apt-get install
wordnet-base`, /usr/share/wordnet). The words are nouns of things: every sense of the lemma is
a WordNet noun of an artifact, animal, food, plant or substance, and the lemma is no verb,
adjective or adverb, so no reading of it can say how to move, which way, how far, how fast
or in what mood ("banana", "lamp", "railway"; not "door", "park", "floor", "back" or "minute",
which have other senses). Only lemmas seen at least once in WordNet's sense-tagged corpus
(tagged sense count > 0) are kept, most tagged first. The output depends only on WordNet:
rerunning it gives the same bytes.
"""

import sys
from pathlib import Path

# WordNet lexicographer files (data.noun's lex_filenum) of things that do not move by
# themselves on command: noun.animal, noun.artifact, noun.food, noun.plant, noun.substance.
THING_FILES = {"05": "animal", "06": "artifact", "13": "food", "20": "plant", "27": "substance"}
LETTERS = range(3, 11)


def index_entries(path):
    """lemma -> (tagged sense count, synset offsets) of one index file."""
    entries = {}
    for line in Path(path).read_text().splitlines():
        if line.startswith(" "):
            continue
        fields = line.split()
        pointers = int(fields[3])
        tagged = int(fields[4 + pointers + 1])
        entries[fields[0]] = (tagged, fields[4 + pointers + 2:])
    return entries


def lex_file(data, offset):
    start = int(offset)
    return data[start:data.index(b"\n", start)].split()[1].decode()


def main():
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    root, out = Path(sys.argv[1]), Path(sys.argv[2])
    nouns = index_entries(root / "index.noun")
    other = set()
    for name in ("verb", "adj", "adv"):
        other.update(index_entries(root / f"index.{name}"))
    data = (root / "data.noun").read_bytes()
    rows = []
    for lemma, (tagged, offsets) in nouns.items():
        if not (lemma.isascii() and lemma.isalpha() and len(lemma) in LETTERS):
            continue
        if lemma in other or tagged == 0:
            continue
        files = {lex_file(data, o) for o in offsets}
        if files <= THING_FILES.keys():
            rows.append((-tagged, lemma, "+".join(sorted(THING_FILES[f] for f in files))))
    rows.sort()
    lines = ["word\tkind\ttagged_senses"]
    lines += [f"{lemma}\t{kind}\t{-count}" for count, lemma, kind in rows]
    out.mkdir(parents=True, exist_ok=True)
    (out / "distractors.tsv").write_text("\n".join(lines) + "\n")
    print(f"{len(rows)} thing nouns", file=sys.stderr)


if __name__ == "__main__":
    main()
