"""``control_character`` finds exactly the Unicode categories Cc and Cs (one regex, not a lookup
per character): checked against ``unicodedata`` over every code point."""

from __future__ import annotations

import unicodedata

from service.errors import control_character


def test_control_character_matches_unicodedata_categories_cc_and_cs_for_every_code_point() -> None:
    refused = [c for c in range(0x110000) if unicodedata.category(chr(c)) in ("Cc", "Cs")]
    found = [c for c in range(0x110000) if control_character("ok " + chr(c)) is not None]
    assert found == refused
    assert len(refused) == 65 + 2048  # C0 and C1 controls with DEL; the surrogates


def test_control_character_names_the_first_one_as_a_code_point() -> None:
    assert control_character("reef\tname\x00") == "U+0009"
    assert control_character("lone \udc80 surrogate") == "U+DC80"
    assert control_character("récif 珊瑚 ok") is None
    assert control_character("") is None
