"""How well a text read off an object matches the text an operator asked for ("the box that says Ibuprofen").

OCR of a label seen from 0.4-0.8 m gets case and accents wrong, drops letters at a box's curved edge, and
swaps look-alike glyphs (0/O, 1/l/I, 5/S, rn/m). So both texts are folded first (accents stripped, case
folded, only letters and digits kept, each look-alike group written as one letter), and the wanted text is
then looked for *inside* the read one: the fewest edits that turn it into some stretch of the read text,
against its length. "IBUPROFEN 400 mg" holds "ibuprofen" with no edit; "lBUPR0FEN" with none after folding;
"IBUPRFEN" with one (0.89); "PARACETAMOL" with seven (0.22).
"""

from __future__ import annotations

import unicodedata
from collections.abc import Iterable

# Glyphs OCR takes for one another on printed labels, each group written as its first member. Pairs before
# single letters: "rn" is read for "m" (and "m" for "rn") as often as "0" for "o".
_CONFUSED_PAIRS = (("rn", "m"), ("vv", "w"), ("cl", "d"))
_CONFUSED_LETTERS = str.maketrans({"0": "o", "1": "l", "i": "l", "5": "s", "8": "b"})
MAX_TEXT_CHARS = 100  # an asked-for text, or a read one, is cut here: bounds the work of one comparison


def fold(text: str) -> str:
    """The text as it is compared: no accents, case folded, letters and digits only, look-alikes merged."""
    decomposed = unicodedata.normalize("NFKD", text[: 4 * MAX_TEXT_CHARS])
    plain = "".join(c for c in decomposed if not unicodedata.combining(c)).casefold()
    kept = "".join(c for c in plain if c.isalnum())
    for pair, single in _CONFUSED_PAIRS:
        kept = kept.replace(pair, single)
    return kept.translate(_CONFUSED_LETTERS)[:MAX_TEXT_CHARS]


def edits_to_fit(wanted: str, read: str) -> int:
    """The fewest insertions, deletions and substitutions that make `wanted` equal some stretch of `read`
    (Sellers' approximate substring match: a free start and end in `read`)."""
    previous = [0] * (len(read) + 1)  # an empty wanted text fits anywhere, free
    for i, w in enumerate(wanted, start=1):
        current = [i] + [0] * len(read)
        for j, r in enumerate(read, start=1):
            current[j] = min(previous[j - 1] + (w != r), previous[j] + 1, current[j - 1] + 1)
        previous = current
    return min(previous)


def text_similarity(wanted: str, read: str) -> float:
    """1.0 when the read text holds the wanted one exactly (once folded), down to 0.0; 0.0 for nothing asked."""
    want, got = fold(wanted), fold(read)
    if not want:
        return 0.0
    return max(0.0, 1.0 - edits_to_fit(want, got) / len(want))


def best_similarity(wanted: str, reads: Iterable[str]) -> float:
    """The best match among the texts read on one object, also across neighbouring lines read as one text
    (a name printed on two lines, or split by OCR)."""
    reads = [r for r in reads if r]
    candidates = [*reads, "".join(reads)]
    return max((text_similarity(wanted, r) for r in candidates), default=0.0)
