#!/usr/bin/env python3
"""Lists every word the synthetic dataset's grammar writes, for derive.py's thesaurus.

    python3 scripts/lexicon/grammar_words.py DATASET_DIR OUT_FILE

DATASET_DIR is a dataset written by `motionglot dataset build` (robot/, human/, questions/,
goal/ with train, val and test .jsonl files). Every split is read, so that the list depends on
the grammar, not on which of its words a split holds out: the thesaurus only offers these words
as candidates, and a bundle's synonyms keep the ones its training texts use.
"""

import json
import re
import sys
from pathlib import Path

WORD = re.compile(r"[a-z]+(?:['-][a-z]+)*")


def texts(record):
    for caption in record.get("captions", []):
        yield caption["text"]
    if "question" in record:
        yield record["question"]
    for answer in record.get("answer", []) if isinstance(record.get("answer"), list) else []:
        yield answer["text"]


def main():
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    words = set()
    for path in sorted(Path(sys.argv[1]).glob("*/*.jsonl")):
        for line in path.read_text().splitlines():
            for text in texts(json.loads(line)):
                words.update(WORD.findall(text.lower()))
    Path(sys.argv[2]).write_text("\n".join(sorted(words)) + "\n")
    print(f"{len(words)} words", file=sys.stderr)


if __name__ == "__main__":
    main()
