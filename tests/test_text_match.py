"""Matching the text an operator asks for against the text read off an object (backend/perception/text_match.py)."""

from __future__ import annotations

import pytest

from backend.perception.text_match import MAX_TEXT_CHARS, best_similarity, edits_to_fit, fold, text_similarity


@pytest.mark.parametrize(
    ("wanted", "read"),
    [
        ("Ibuprofen", "IBUPROFEN"),  # case
        ("Paracétamol", "PARACETAMOL"),  # accents, either side
        ("paracetamol", "Paracétamol Biogaran"),
        ("Ibuprofen", "IBUPROFEN 400 mg"),  # the name inside a longer line
        ("Ibuprofen", "lBUPR0FEN"),  # OCR's look-alikes: l for I, 0 for O
        ("Amoxicillin", "AMOXICILLlN"),
        ("Omeprazole", "0meprazo1e"),
        ("Metformin", "Metforrnin"),  # rn read for m
        ("Co-codamol", "cocodamol"),  # punctuation and spaces do not count
    ],
)
def test_the_same_name_matches_fully_whatever_ocr_did_to_its_glyphs(wanted, read):
    assert text_similarity(wanted, read) == 1.0


def test_a_dropped_or_wrong_letter_costs_its_share_of_the_name():
    assert text_similarity("Ibuprofen", "IBUPRFEN") == pytest.approx(1 - 1 / 9)
    assert text_similarity("Ibuprofen", "IBUPROFEM") == pytest.approx(1 - 1 / 9)
    assert text_similarity("Ibuprofen", "IBUPRO") == pytest.approx(1 - 3 / 9)  # a read cut at the box's edge


def test_another_drug_matches_poorly_and_nothing_asked_matches_nothing():
    assert text_similarity("Ibuprofen", "PARACETAMOL") < 0.3
    assert text_similarity("Aspirin", "Ibuprofen 400") < 0.5
    assert text_similarity("", "IBUPROFEN") == 0.0
    assert text_similarity("...", "IBUPROFEN") == 0.0  # no letter or digit: nothing to look for
    assert text_similarity("Ibuprofen", "") == 0.0


def test_a_name_split_over_two_reads_is_found_across_them():
    assert best_similarity("Ibuprofen", ["IBU", "PROFEN"]) == 1.0
    assert best_similarity("Ibuprofen", ["400 mg", "IBUPROFEN"]) == 1.0
    assert best_similarity("Ibuprofen", []) == 0.0


def test_the_wanted_text_may_start_and_end_anywhere_in_the_read_one():
    assert edits_to_fit("abc", "xxabcxx") == 0
    assert edits_to_fit("abc", "xxabxx") == 1
    assert edits_to_fit("abc", "") == 3


def test_folding_is_bounded_and_keeps_letters_and_digits_only():
    assert fold("  Ibuprofène 400 mg! ") == fold("IBUPROFENE400MG")
    assert len(fold("a" * 10_000)) == MAX_TEXT_CHARS
    assert fold("<script>alert(1)</script>") == fold("scriptalert1script")
