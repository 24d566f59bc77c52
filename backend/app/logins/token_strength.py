"""How hard a control token set by hand is to guess, and the refusal of one that is too easy.

The estimate is deliberately simple: the token's length times log2 of the alphabet that its character classes
span (lower case, upper case, digits, anything else), as if each character were drawn at random from it. A
token that repeats itself (`abcabcabc`) counts its repeating unit only, and one with few distinct characters
is refused whatever its length: the estimate over-rates such patterns most. Words are still over-rated. A
generated token (`secrets.token_urlsafe(18)`: 144 random bits) always passes.
"""

from __future__ import annotations

import math
import string

from backend.errors import WeakTokenError

MIN_TOKEN_BITS = 80  # beyond any online guessing, even unthrottled, for the life of a robot
MIN_DISTINCT_CHARACTERS = 8
MAKE_ONE = 'python -c "import secrets; print(secrets.token_urlsafe(18))"'
# Character classes and their sizes; every other character counts as one of the symbols.
CLASSES = (frozenset(string.ascii_lowercase), frozenset(string.ascii_uppercase), frozenset(string.digits))
SYMBOLS = len(string.punctuation) + 1  # and the space


def token_bits(token: str) -> float:
    """The estimated strength of a token, in bits."""
    if not token:
        return 0.0
    present = set(token)
    alphabet = sum(len(members) for members in CLASSES if present & members)
    if present - frozenset().union(*CLASSES):
        alphabet += SYMBOLS
    return _period(token) * math.log2(alphabet)


def _period(token: str) -> int:
    """The length of the unit that the token repeats (`abcab`: 3), its own length if none."""
    return next(p for p in range(1, len(token) + 1) if all(token[i] == token[i - p] for i in range(p, len(token))))


def require_strong_token(token: str, source: str) -> None:
    """A WeakTokenError, naming `source` (where the token was set), unless the token is strong enough."""
    bits = token_bits(token)
    distinct = len(set(token))
    if bits >= MIN_TOKEN_BITS and distinct >= MIN_DISTINCT_CHARACTERS:
        return
    if bits < MIN_TOKEN_BITS:
        why = f"about {bits:.0f} bits, at least {MIN_TOKEN_BITS} needed"
    else:
        why = f"{distinct} distinct characters, at least {MIN_DISTINCT_CHARACTERS} needed"
    raise WeakTokenError(
        f"the control token from {source} is too easy to guess: {why}. Make one with {MAKE_ONE}, "
        "or leave it unset to get one generated for each run"
    )
