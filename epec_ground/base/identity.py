"""People's names as the two-person rule compares them (SPEC §5: "two people for every
command"; issue 26 item 5).

A name typed with a zero-width space (``alice\\u200b``), in full-width letters
(``ａｌｉｃｅ``), with a non-breaking space or another case is the same person to a reader,
and must be to the tool. :func:`identity_name` is what every command records
(``prepared_by``, a reviewer, ``--by``); :func:`identity_key` is what they compare; both go
through :func:`_normalised` (NFKC, format characters such as zero-width spaces and
direction marks removed, white space collapsed), so a name is recorded in the form it is
compared in.
"""

from __future__ import annotations

import unicodedata

from epec_ground.base.errors import InputError


def _normalised(name: str) -> str:
    """NFKC; format characters (category Cf: zero-width spaces and joiners, direction
    marks, the BOM) removed; every run of white space one ASCII space; trimmed."""
    text = unicodedata.normalize("NFKC", str(name))
    text = "".join(ch for ch in text if unicodedata.category(ch) != "Cf")
    return " ".join(text.split())


def identity_name(name: str, *, what: str = "name") -> str:
    """The name as recorded: :func:`_normalised`. Raises ``InputError`` when nothing is left
    or a control character (a newline...) remains: a name is one line of visible text."""
    if any(unicodedata.category(ch) == "Cc" for ch in str(name)):
        raise InputError(f"{what} {str(name)!r} holds a control character (a newline, a "
                         "tab...); give one line of text")
    text = _normalised(name)
    if not text:
        raise InputError(f"{what} is empty (only spaces or invisible characters)")
    if not text.isprintable():
        raise InputError(f"{what} {text!r} holds a character that cannot be shown")
    return text


def identity_key(name: str) -> str:
    """What two names are compared by: :func:`_normalised`, case-folded, without any
    space (``"A. Reviewer"``, ``"a.reviewer"`` and ``"ａ．ｒｅｖｉｅｗｅｒ"`` are one
    person)."""
    folded = unicodedata.normalize("NFKC", _normalised(name).casefold())
    return "".join(folded.split())


def same_person(a: str, b: str) -> bool:
    """Whether two names name one person (:func:`identity_key`)."""
    return identity_key(a) == identity_key(b)


__all__ = ["identity_key", "identity_name", "same_person"]
