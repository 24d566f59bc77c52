"""Operators' names as people read them: one spelling per name, and look-alikes counted as the same name.

A name is normalised with NFKC (fullwidth `Ｃａｒｏｌ` is `Carol`, the ligature `ﬁ` is `fi`) and its runs of
spaces are made one. Two names are the same name when their confusable skeletons (Unicode TR39, with
casefolding) are equal: `Cаrol` with a Cyrillic а is `carol`, `rn` is `m`, `0lga` is `Olga`. A name that mixes
scripts beyond TR39's highly restrictive level (one script, or Latin with Han and the Japanese kana, Hangul or
Bopomofo) is one that could pass for another's. The confusables and each character's script are Unicode's own
data, as the confusable_homoglyphs package ships them.
"""

from __future__ import annotations

import functools
import unicodedata

# Characters of every script: spaces, digits, punctuation (Common), combining marks (Inherited).
ANY_SCRIPT = frozenset({"COMMON", "INHERITED"})
# TR39's highly restrictive level: a name's scripts lie within one of these, or are one script.
SCRIPT_MIXES = (
    frozenset({"LATIN", "HAN", "HIRAGANA", "KATAKANA"}),
    frozenset({"LATIN", "HAN", "BOPOMOFO"}),
    frozenset({"LATIN", "HAN", "HANGUL"}),
)
_LRM = "\u200e"  # the package wraps right-to-left characters in these marks: not part of the data


def normalise_name(name: str) -> str:
    """NFKC, and runs of white space made one space; empty if nothing is left."""
    return " ".join(unicodedata.normalize("NFKC", name).split())


def name_skeleton(name: str) -> str:
    """The key names are compared by: TR39's skeleton of the normalised name, casefolded, and the skeleton of
    that (a prototype may be a capital: `0` is `O`), so that `PauI` with a capital I is `paul` too."""
    return _skeleton(_skeleton(normalise_name(name)).casefold())


def _skeleton(text: str) -> str:
    prototypes = _prototypes()
    return unicodedata.normalize("NFD", "".join(prototypes.get(c, c) for c in unicodedata.normalize("NFD", text)))


def mixed_scripts(name: str) -> list[str]:
    """The scripts of a name that mixes them beyond the highly restrictive level, else an empty list."""
    scripts = {_script(c) for c in normalise_name(name)} - ANY_SCRIPT
    if len(scripts) <= 1 or any(scripts <= allowed for allowed in SCRIPT_MIXES):
        return []
    return sorted(s.title().replace("_", " ") for s in scripts)


def _script(character: str) -> str:
    from confusable_homoglyphs.categories import aliases_categories

    return aliases_categories(character)[0]


@functools.cache
def _prototypes() -> dict[str, str]:
    """Each confusable character's prototype (TR39's mapping), for the characters that have one.

    The package keeps each mapping both ways (prototype to its look-alikes and back), so a prototype is told
    apart by its neighbours: it is the character (or string) with several look-alikes, or the string of several
    characters; in a pair of single characters that only look like each other, the lower code point.
    """
    from confusable_homoglyphs.confusables import confusables_data

    neighbours = {
        key.replace(_LRM, ""): {entry["c"].replace(_LRM, "") for entry in entries}
        for key, entries in confusables_data.items()
    }
    prototypes: dict[str, str] = {}
    for character, others in neighbours.items():
        if len(character) != 1 or len(others) != 1:
            continue  # a prototype: a string of several characters, or the centre of several look-alikes
        (other,) = others
        is_prototype = len(other) == 1 and len(neighbours.get(other, ())) == 1 and character < other
        if not is_prototype:
            prototypes[character] = other
    return prototypes
